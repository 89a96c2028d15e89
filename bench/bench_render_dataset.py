"""Silhouettes per second of the whole ``render`` path, and where its time goes.

The bundled 4-camera rig at the training resolution (1/8: 136×240), the bundled male
actor (13,380 vertices, 26,756 triangles) built with ``actor build``, and ~1000 poses
(the walk 02_01 plus synthetic poses): posing + skinning + rasterising + flags +
compressed chunk writing, with --workers 1 and 2.

1. ``python -m pipeline render`` end to end in a child process (start-up, actor loading
   and worker spawning included): wall-clock rate and CPU time per silhouette (the
   child's and its workers'; on a shared machine the wall rate depends on the other
   jobs, the CPU time much less).
2. The same in-process with the per-stage CPU breakdown of the workers.
3. The stages before and after this module's changes: skinning a chunk, compression,
   the rasteriser's steps for one camera.

    .venv/bin/python bench/bench_render_dataset.py [--frames 1000] [--actor ACTOR_DIR]
"""

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.actor.build import load_actor
from pipeline.cameras.calibration import load_calibration
from pipeline.motion.training_poses import concatenate, poses_from_motions, sample_synthetic_poses
from pipeline.render import dataset as ds
from pipeline.render import raster
from pipeline.render.render_dataset import STAGES, render_dataset, view_flags, world_joints, world_vertices

REPO = Path(__file__).resolve().parents[1]

RIG = REPO / "assets" / "calib" / "pose2sim_Calib_scene.toml"
WALK = REPO / "assets" / "cmu" / "02_01.amc"
SCALE = 1 / 8


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def best(fn, repeat=5, number=3):
    """Least CPU milliseconds per call over ``repeat`` runs (other jobs only add time)."""
    times = []
    for _ in range(repeat):
        start = time.process_time()
        for _ in range(number):
            fn()
        times.append((time.process_time() - start) / number * 1e3)
    return min(times)


def build_actor(tmp: Path) -> Path:
    out = tmp / "male"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline",
            "actor",
            "build",
            "--mesh",
            str(REPO / "assets" / "actors" / "male.obj"),
            "--asf",
            str(REPO / "assets" / "cmu" / "02.asf"),
            "--out",
            str(out),
            "--no-blend",
        ],
        cwd=REPO,
        check=True,
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    return out


def pose_set(actor, n_frames):
    walk = poses_from_motions(actor.skeleton, [WALK])
    n_synthetic = max(n_frames - walk.n_frames, 1)
    synthetic = sample_synthetic_poses(actor.skeleton, n_synthetic, bind=actor.bind, first_id=walk.n_frames + 1)
    return concatenate([walk, synthetic]), n_synthetic


def bench_cli(actor_dir, n_synthetic, n_silhouettes, tmp):
    print("1. python -m pipeline render, end to end (child process)")
    for workers in (1, 2):
        out = tmp / f"cli_{workers}"
        cpu0, t0 = children_cpu(), time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline",
                "render",
                "--actor",
                str(actor_dir),
                "--cameras",
                str(RIG),
                "--out",
                str(out),
                "--motion",
                str(WALK),
                "--synthetic",
                str(n_synthetic),
                "--scale",
                str(SCALE),
                "--workers",
                str(workers),
            ],
            cwd=REPO,
            check=True,
            capture_output=True,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        wall, cpu = time.perf_counter() - t0, children_cpu() - cpu0
        print(
            f"   --workers {workers}: {n_silhouettes} silhouettes in {wall:5.1f} s = "
            f"{n_silhouettes / wall:6.1f} silhouettes/s; CPU {cpu / n_silhouettes * 1e3:.2f} ms "
            f"per silhouette (start-up included), i.e. {n_silhouettes / cpu:.0f}/s per free core"
        )
        shutil.rmtree(out)


def bench_in_process(actor_dir, cameras, poses, n_silhouettes, tmp):
    print("2. render_dataset in-process, CPU per silhouette by stage (summed over workers)")
    for workers in (1, 2):
        out = tmp / f"lib_{workers}"
        stats = {}
        t0 = time.perf_counter()
        render_dataset(actor_dir, cameras, poses, out, scale=SCALE, workers=workers, stats=stats, progress=False)
        wall = time.perf_counter() - t0
        total = sum(stats[k] for k in STAGES)
        parts = ", ".join(f"{k} {stats[k] / n_silhouettes * 1e3:.3f}" for k in STAGES)
        print(
            f"   --workers {workers}: {n_silhouettes / wall:6.1f} silhouettes/s wall "
            f"(pool start included); stages {total / n_silhouettes * 1e3:.2f} ms CPU per "
            f"silhouette = {parts} ms"
        )
        shutil.rmtree(out)


def bench_stages(actor, cameras, poses, tmp):
    print("3. stages of one 64-frame chunk (best of 5, CPU ms)")
    rows = np.arange(64)
    skin_ms = best(lambda: world_vertices(actor, poses, rows))
    print(
        f"   skinning 64 frames x {len(actor.vertices)} vertices (one matrix product, world "
        f"mapping folded in): {skin_ms:.0f} ms"
    )
    verts = world_vertices(actor, poses, rows)
    renderer = raster.RasterRenderer(cameras, SCALE)
    masks = [np.stack(m) for m in zip(*[renderer.render(v, actor.faces) for v in verts])]
    scaled = renderer.cameras
    flags_ms = best(lambda: view_flags(scaled, masks, world_joints(poses, rows)))
    flags = view_flags(scaled, masks, world_joints(poses, rows))
    (tmp / "chunks").mkdir(exist_ok=True)

    def write(level):
        arrays = {"flags": flags}
        for c, m in enumerate(masks):
            arrays[f"mask_{c}"] = np.packbits(m > 0, axis=-1)
        with open(tmp / "chunks" / "x.npz", "wb") as handle:
            if level is None:
                np.savez_compressed(handle, **arrays)
            else:
                ds.savez(handle, arrays, level)
        return (tmp / "chunks" / "x.npz").stat().st_size

    sizes = {level: write(level) for level in (None, 1)}
    old_write, new_write = best(lambda: write(None)), best(lambda: write(1))
    print(
        f"   flags {flags_ms:.1f} ms; chunk file: np.savez_compressed (zlib 6) {old_write:.1f} ms "
        f"{sizes[None] / 1e3:.0f} kB -> zlib level 1 {new_write:.1f} ms {sizes[1] / 1e3:.0f} kB"
    )
    v, f = raster.check_mesh(verts[0], actor.faces)
    box, facing = raster._corners(v), renderer._facing(v, f)
    r = renderer._raster[0]
    cam = r.camera
    xs, ys, _ = renderer._triangles(r, v, f, box)
    total = best(lambda: renderer.render(verts[0], actor.faces), number=5) / len(cameras)
    triangles = best(lambda: renderer._triangles(r, v, f, box), number=5)
    spans_all = best(lambda: raster._spans(xs, ys, cam.size), number=5)
    spans_front = best(lambda: raster._spans(xs, ys, cam.size, facing), number=5)
    rows_, c0, c1, _ = raster._spans(xs, ys, cam.size, facing)
    coverage = best(lambda: raster._span_coverage(rows_, c0, c1, cam.size), number=5)
    print(
        f"   rasteriser, one camera {total:.2f} ms = projection, bounding-box frustum test "
        f"and lens-bend split {triangles:.2f} ms + row runs of the front faces "
        f"{spans_front:.2f} ms (all {xs.shape[1]} triangles: {spans_all:.2f} ms) + "
        f"coverage sum {coverage:.2f} ms + mesh checks"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--actor", help="ACTOR_DIR (default: build the bundled male)")
    args = parser.parse_args()
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other jobs slow the wall-clock figures down)"
    )
    with tempfile.TemporaryDirectory(prefix="bench_render_dataset_") as tmp:
        tmp = Path(tmp)
        actor_dir = Path(args.actor) if args.actor else build_actor(tmp)
        actor = load_actor(actor_dir)
        cameras = load_calibration(RIG)
        poses, n_synthetic = pose_set(actor, args.frames)
        n_silhouettes = poses.n_frames * len(cameras)
        size = cameras[0].scaled(SCALE).size
        print(
            f"{poses.n_frames} poses x {len(cameras)} cameras at {size[0]}x{size[1]}, actor "
            f"{len(actor.vertices)} vertices, {len(raster.triangulate(actor.faces))} triangles"
        )
        bench_cli(actor_dir, n_synthetic, n_silhouettes, tmp)
        bench_in_process(actor_dir, cameras, poses, n_silhouettes, tmp)
        bench_stages(actor, cameras, poses, tmp)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
