"""Batch rendering of training silhouettes: every pose × every calibrated camera.

Frames are rendered in chunks; a chunk is written whole (temporary file, then rename), so
the same command run again after a kill renders only the chunks that are missing. The
manifest records the settings; re-running with different settings into the same folder is
refused rather than silently mixing two datasets.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
from pathlib import Path

import numpy as np

from . import dataset as ds
from .acclaim import write_amc, write_asf
from .calibration import write_json
from .camera import asf_to_world
from .errors import PipelineError
from .fileio import atomic_write, write_text_atomic
from .kinematics import forward_kinematics
from .progress import Progress
from .training_poses import PoseSet

BACKENDS = ("raster", "bpy")


def make_renderer(backend: str, cameras, scale: float):
    if backend == "raster":
        from .raster import RasterRenderer

        return RasterRenderer(cameras, scale)
    if backend == "bpy":
        from .render_bpy import BpyRenderer

        return BpyRenderer(cameras, scale)
    raise PipelineError(f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")


def load_backgrounds(spec, cameras) -> list[np.ndarray] | None:
    """Per-camera (H, W, 3) uint8 backgrounds at each camera's size, from one image, a
    folder with ``<camera>.png|jpg`` per camera, or a colour (``#RRGGBB`` or ``R,G,B``)."""
    import cv2

    if spec is None:
        return None
    spec = str(spec)
    path = Path(spec)
    out = []
    if path.is_dir():
        for cam in cameras:
            found = [p for p in (path / f"{cam.name}{ext}" for ext in (".png", ".jpg", ".jpeg")) if p.is_file()]
            if not found:
                raise PipelineError(f"--background {path}: no image for camera {cam.name!r} "
                                    f"(expected {cam.name}.png or .jpg)")
            out.append(_read_background(found[0], cam))
        return out
    if path.is_file():
        return [_read_background(path, cam) for cam in cameras]
    colour = _parse_colour(spec)
    return [np.broadcast_to(np.array(colour, np.uint8), (cam.height, cam.width, 3)).copy() for cam in cameras]


def _read_background(path, cam):
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise PipelineError(f"--background {path}: not an image OpenCV can read")
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.shape[:2] != (cam.height, cam.width):
        image = cv2.resize(image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    return image


def _parse_colour(spec: str):
    text = spec.strip()
    try:
        if text.startswith("#") and len(text) == 7:
            return [int(text[i:i + 2], 16) for i in (1, 3, 5)]
        parts = [int(v) for v in text.split(",")]
        if len(parts) == 3 and all(0 <= v <= 255 for v in parts):
            return parts
    except ValueError:
        pass
    raise PipelineError(f"--background {spec!r}: neither an image, a folder of images nor a "
                        "colour like #808080 or 128,128,128")


def world_vertices(actor, pose_set: PoseSet, rows) -> np.ndarray:
    """(n, V, 3) world-space vertices of the posed actor for the given pose rows."""
    motion = pose_set.motion.select(rows)
    verts = actor.pose_vertices(motion)  # ASF axes, metres
    return asf_to_world(verts) + pose_set.offsets[rows][:, None, :]


def world_joints(pose_set: PoseSet, rows=None) -> np.ndarray:
    motion = pose_set.motion if rows is None else pose_set.motion.select(rows)
    offsets = pose_set.offsets if rows is None else pose_set.offsets[rows]
    pose = forward_kinematics(pose_set.skeleton, motion)
    return asf_to_world(pose.ends) + offsets[:, None, :]


def view_flags(cameras, masks, joints) -> np.ndarray:
    """(n, C) flags per frame and camera: joints off the image, border contact, empty."""
    n = joints.shape[0]
    flags = np.zeros((n, len(cameras)), dtype=np.uint8)
    for c, cam in enumerate(cameras):
        pix = cam.project(joints.reshape(-1, 3)).reshape(n, -1, 2)
        depth = cam.to_camera(joints.reshape(-1, 3))[:, 2].reshape(n, -1)
        inside = ((pix[..., 0] >= -0.5) & (pix[..., 0] <= cam.width - 0.5)
                  & (pix[..., 1] >= -0.5) & (pix[..., 1] <= cam.height - 0.5) & (depth > 0))
        flags[~inside.all(axis=1), c] |= ds.FLAG_OUT_OF_VIEW
        m = masks[c] > 0
        border = m[:, 0, :].any(1) | m[:, -1, :].any(1) | m[:, :, 0].any(1) | m[:, :, -1].any(1)
        flags[border, c] |= ds.FLAG_TOUCHES_BORDER
        flags[~m.reshape(n, -1).any(1), c] |= ds.FLAG_EMPTY
    return flags


def _settings_digest(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _prepare(out: Path, actor_dir: Path, cameras, pose_set: PoseSet, settings: dict,
             chunk_size: int, overwrite: bool) -> dict:
    digest = _settings_digest(settings)
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except json.JSONDecodeError:
            old = {}
        if old.get("settings_digest") == digest:
            return old
        if not overwrite:
            raise PipelineError(f"{out} holds a dataset rendered with other settings; "
                                "choose another --out or pass --overwrite")
        shutil.rmtree(out)
    elif out.exists() and any(out.iterdir()) and not overwrite:
        raise PipelineError(f"{out} exists and is not a dataset; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    scaled = [cam.scaled(settings["scale"]) for cam in cameras]
    write_json(out / "cameras.json", scaled)
    write_asf(pose_set.skeleton, out / "actor.asf")
    write_amc(pose_set.motion, pose_set.skeleton, out / "poses.amc")
    world_root = world_joints(pose_set)[:, 0]
    with atomic_write(out / "placements.npz", "wb") as handle:
        np.savez(handle, offsets=pose_set.offsets, world_root=world_root)
    write_text_atomic(out / "sources.json", json.dumps(pose_set.sources) + "\n")
    n = pose_set.n_frames
    manifest = {
        "format": ds.FORMAT_NAME,
        "format_version": ds.FORMAT_VERSION,
        "complete": False,
        "cameras": [cam.name for cam in cameras],
        "image_sizes": [[cam.width, cam.height] for cam in scaled],
        "n_frames": n,
        "chunk_size": chunk_size,
        "n_chunks": (n + chunk_size - 1) // chunk_size,
        "rgb": bool(settings.get("rgb")),
        "actor": str(actor_dir),
        "settings": settings,
        "settings_digest": digest,
    }
    ds.write_manifest(out, manifest)
    return manifest


# Worker state lives at module level so a pool process sets it up once.
_WORKER: dict = {}


def _worker_init(actor_dir, cameras_json, backend, scale, pose_path, rgb, background):
    from .actor import load_actor
    from .calibration import load_calibration
    from .training_poses import PoseSet
    from .acclaim import read_amc, read_asf

    cameras = load_calibration(cameras_json)
    actor = load_actor(actor_dir)
    skel = read_asf(Path(pose_path) / "actor.asf")
    motion = read_amc(Path(pose_path) / "poses.amc", skel)
    with np.load(Path(pose_path) / "placements.npz", allow_pickle=False) as data:
        offsets = data["offsets"]
    scaled = [cam.scaled(scale) for cam in cameras]
    _WORKER.update(actor=actor, cameras=cameras, renderer=make_renderer(backend, cameras, scale),
                   pose_set=PoseSet(skel, motion, offsets, []), out=Path(pose_path), rgb=rgb,
                   backgrounds=load_backgrounds(background, scaled) if rgb else None, scale=scale)


def _render_chunk(index: int) -> int:
    w = _WORKER
    size = w["chunk_size"]
    rows = np.arange(index * size, min((index + 1) * size, w["pose_set"].n_frames))
    render_rows(w, index, rows)
    return len(rows)


def render_rows(w: dict, index: int, rows) -> None:
    actor, renderer, cameras = w["actor"], w["renderer"], w["cameras"]
    verts = world_vertices(actor, w["pose_set"], rows)
    scaled = [cam.scaled(w["scale"]) for cam in cameras]
    per_camera = [[] for _ in cameras]
    per_camera_rgb = [[] for _ in cameras]
    for f in range(len(rows)):
        if w["rgb"]:
            masks, images = renderer.render_rgb(verts[f], actor.faces, w["backgrounds"])
            for c, image in enumerate(images):
                per_camera_rgb[c].append(image)
        else:
            masks = renderer.render(verts[f], actor.faces)
        for c, m in enumerate(masks):
            per_camera[c].append(m)
    masks = [np.stack(m) for m in per_camera]
    flags = view_flags(scaled, masks, world_joints(w["pose_set"], rows))
    rgb = [np.stack(r) for r in per_camera_rgb] if w["rgb"] else None
    ds.write_chunk(w["out"], index, masks, flags, rgb)


def render_dataset(actor_dir, cameras, pose_set: PoseSet, out, scale: float = 0.125,
                   backend: str = "raster", workers: int = 1, chunk_size: int = 64,
                   rgb: bool = False, background=None, overwrite: bool = False) -> Path:
    """Render (or finish rendering) a dataset; returns its path."""
    out = Path(out)
    if scale <= 0:
        raise PipelineError(f"--scale must be positive, got {scale}")
    if backend not in BACKENDS:
        raise PipelineError(f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")
    if rgb and background is None:
        background = "#808080"
    settings = {"scale": float(scale), "backend": backend, "rgb": bool(rgb),
                "background": None if background is None else str(background),
                "poses": hashlib.sha256(ds_bytes(pose_set)).hexdigest()[:16],
                "cameras": [c.name for c in cameras], "actor": str(Path(actor_dir).resolve())}
    if rgb:
        load_backgrounds(background if background is not None else "#808080",
                         [cam.scaled(scale) for cam in cameras])
        background = background if background is not None else "#808080"
    manifest = _prepare(out, Path(actor_dir), cameras, pose_set, settings, chunk_size, overwrite)
    n_chunks, chunk_size = manifest["n_chunks"], manifest["chunk_size"]
    n_cam = len(cameras)

    def rows_in(i):
        return min(chunk_size, pose_set.n_frames - i * chunk_size)

    todo = [i for i in range(n_chunks) if not ds.chunk_is_valid(out, i, n_cam, rows_in(i), rgb)]
    done_frames = pose_set.n_frames - sum(rows_in(i) for i in todo)
    if done_frames:
        print(f"resuming: {n_chunks - len(todo)} of {n_chunks} chunks already rendered", flush=True)
    init_args = (str(actor_dir), str(out / "cameras_full.json"), backend, scale, str(out), rgb, background)
    write_json(out / "cameras_full.json", cameras)
    progress = Progress(pose_set.n_frames * n_cam, label=f"render ({backend})", unit="silhouettes",
                        initial=done_frames * n_cam)
    if workers <= 1 or len(todo) <= 1:
        _worker_init(*init_args)
        _WORKER["chunk_size"] = chunk_size
        for i in todo:
            progress.update(_render_chunk(i) * n_cam)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(workers, initializer=_pool_init, initargs=(init_args, chunk_size)) as pool:
            for n in pool.imap_unordered(_render_chunk, todo):
                progress.update(n * n_cam)
    progress.close()
    manifest["complete"] = True
    ds.write_manifest(out, manifest)
    os.unlink(out / "cameras_full.json")
    return out


def _pool_init(init_args, chunk_size):
    _worker_init(*init_args)
    _WORKER["chunk_size"] = chunk_size


def ds_bytes(pose_set: PoseSet) -> bytes:
    parts = [pose_set.motion.frame_ids.tobytes(), pose_set.offsets.tobytes()]
    parts += [pose_set.motion.channels[k].tobytes() for k in sorted(pose_set.motion.channels)]
    return b"".join(parts)
