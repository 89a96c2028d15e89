"""Silhouettes per second of both renderers, and where their time goes.

The bundled 4-camera rig (1088×1920) at scale 1/8 (136×240) and the bundled male actor
(13,380 vertices, 26,756 triangles), turned a little between frames so that nothing is
cached between renders.

    .venv/bin/python bench/bench_render.py [--seconds 3] [--scale 0.125] [--no-bpy]
"""

import argparse
import multiprocessing
import time
from pathlib import Path

import numpy as np

from pipeline.cameras.calibration import load_calibration
from pipeline.core.axes import asf_to_world
from pipeline.render.raster import RasterRenderer, _fill, check_mesh
from pipeline.scan.pointcloud import read_obj

REPO = Path(__file__).resolve().parents[1]

RIG = REPO / "assets" / "calib" / "pose2sim_Calib_scene.toml"
ACTOR = REPO / "assets" / "actors" / "male.obj"


def actor_frames(n=16):
    """The actor on the floor at the origin, turned by a different angle in each frame."""
    v, f = read_obj(ACTOR)
    world = asf_to_world(v)
    world[:, 2] -= world[:, 2].min()
    frames = []
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False):
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        frames.append(world @ rz.T)
    return frames, f


def rate(renderer, frames, faces, seconds, cpu=None):
    """Silhouettes per second of ``renderer.render`` over ``seconds`` of wall time.

    ``cpu`` (a list) receives this process's CPU milliseconds per silhouette, which other
    jobs on a shared machine disturb much less than wall time.
    """
    renderer.render(frames[0], faces)  # warm-up
    count, start, i = 0, time.perf_counter(), 0
    cpu_start = time.process_time()
    while time.perf_counter() - start < seconds:
        count += len(renderer.render(frames[i % len(frames)], faces))
        i += 1
    if cpu is not None:
        cpu.append((time.process_time() - cpu_start) / count * 1e3)
    return count / (time.perf_counter() - start)


def stage_times(fn, repeat=20):
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat * 1e3


def _raster_worker(args):
    scale, seconds = args
    cams = load_calibration(RIG)
    frames, faces = actor_frames()
    return rate(RasterRenderer(cams, scale), frames, faces, seconds)


def bench_raster(cams, frames, faces, scale, seconds):
    renderer = RasterRenderer(cams, scale)
    cpu = []
    single = rate(renderer, frames, faces, seconds, cpu)
    print(
        f"raster, 1 process : {single:7.1f} silhouettes/s; {cpu[0]:.2f} CPU ms each, "
        f"i.e. {1000 / cpu[0]:.0f}/s per free core"
    )
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        rates = pool.map(_raster_worker, [(scale, seconds)] * 2)
    print(f"raster, 2 processes: {sum(rates):7.1f} silhouettes/s ({' + '.join(f'{r:.1f}' for r in rates)})")
    # Where one camera's time goes.
    raster = renderer._raster[0]
    cam = raster.camera
    vertices, tri = check_mesh(frames[0], faces)
    p = cam.to_camera(vertices)
    uv = cam.project_camera_points(p)
    xs, ys = np.ascontiguousarray(uv[:, 0][tri.T]), np.ascontiguousarray(uv[:, 1][tri.T])
    total = stage_times(lambda: renderer.render_camera(0, frames[0], faces))
    project = stage_times(lambda: cam.project_camera_points(cam.to_camera(vertices)))
    fill = stage_times(lambda: _fill(xs, ys, cam.size))
    print(
        f"  one camera {total:.2f} ms = projection (cv2-exact, {len(vertices)} vertices) "
        f"{project:.2f} ms + coverage test of {tri.shape[0]} triangles {fill:.2f} ms "
        f"+ checks, gathers, lens-bend test {total - project - fill:.2f} ms"
    )
    return single


def bench_bpy(cams, frames, faces, scale, seconds):
    import bpy

    from pipeline.render.render_bpy import BpyRenderer, _quiet_stdout

    with BpyRenderer(cams, scale) as renderer:
        cpu = []
        speed = rate(renderer, frames, faces, seconds, cpu)
        print(
            f"bpy Workbench      : {speed:7.1f} silhouettes/s; {cpu[0]:.1f} CPU ms each "
            f"(Blender's threads included), oversample chosen in the last frame: "
            f"{renderer.last_oversample}"
        )
        renderer.set_mesh(frames[0], faces)
        total = stage_times(lambda: renderer.render_camera(0, frames[0], faces), 10)
        set_mesh = stage_times(lambda: renderer.set_mesh(frames[0], faces), 10)
        scene = renderer.scene

        def bare_render(write):
            with _quiet_stdout():
                bpy.ops.render.render(write_still=write, scene=scene.name)

        with_write = stage_times(lambda: bare_render(True), 10)
        no_write = stage_times(lambda: bare_render(False), 10)
        renderer.mesh_object.hide_render = True
        empty = stage_times(lambda: bare_render(False), 10)
        renderer.mesh_object.hide_render = False
        res = (scene.render.resolution_x, scene.render.resolution_y)
        print(
            f"  one camera {total:.1f} ms: set_mesh (foreach_set + update) {set_mesh:.1f} ms; "
            f"bpy.ops.render.render of the {res[0]}x{res[1]} region {no_write:.1f} ms, "
            f"+{with_write - no_write:.1f} ms to write the PNG (an empty scene renders in "
            f"{empty:.1f} ms); box, fit, PNG read and remap "
            f"{total - set_mesh - with_write:.1f} ms"
        )
        print(
            "  bottleneck: the render call itself. Each bpy.ops.render.render builds a "
            "fresh evaluated depsgraph and GPU batches for the 27k-triangle mesh and runs "
            "Workbench on a software OpenGL context (no GPU here); the image is small, the "
            "per-call cost is not."
        )
    return speed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--scale", type=float, default=1 / 8)
    parser.add_argument("--no-bpy", action="store_true")
    args = parser.parse_args()
    cams = load_calibration(RIG)
    frames, faces = actor_frames()
    size = cams[0].scaled(args.scale).size
    print(
        f"{len(cams)} cameras at scale {args.scale:g} ({size[0]}x{size[1]}), actor "
        f"{len(frames[0])} vertices, {len(faces)} triangles"
    )
    raster = bench_raster(cams, frames, faces, args.scale, args.seconds)
    if not args.no_bpy:
        bpy_rate = bench_bpy(cams, frames, faces, args.scale, args.seconds)
        print(f"raster / bpy speed: {raster / bpy_rate:.1f}x")
    print("Timings are wall clock on a shared 2-core machine; other jobs slow them down.")


if __name__ == "__main__":
    main()
