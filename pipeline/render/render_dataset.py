"""Batch rendering of training silhouettes: every pose × every calibrated camera.

Frames are rendered in chunks; a chunk is written whole (temporary file, then rename), so
the same command run again after a kill renders only the chunks that are missing or
unreadable. The manifest is written first (marking the folder as a dataset in progress)
and records the settings; re-running with different settings into the same folder is
refused rather than silently mixing two datasets.

Per chunk the work is: forward kinematics of its poses, skinning of all its frames in one
matrix product (:meth:`LinearBlendSkin.deform`), one render per frame (every camera), the view
flags and the compressed chunk file. ``stats`` (a dict) collects the CPU seconds of each
stage, from the worker processes too.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

from ..actor import actor_digest, bone_frames, load_actor
from ..cameras import write_json
from ..core import (
    ASF_TO_WORLD,
    VERB_RENDER,
    PipelineError,
    Progress,
    asf_to_world,
    atomic_write,
    check_output_dir,
    die_with_parent,
    made_by,
    write_marker,
    write_text_atomic,
)
from ..motion import PoseSet, forward_kinematics, read_amc, read_asf, write_amc, write_asf
from . import dataset as ds
from .raster import RasterRenderer

BACKENDS = ("raster", "bpy")
DEFAULT_BACKGROUND = "#808080"
STAGES = ("pose_and_skin", "render", "flags", "write")


def make_renderer(backend: str, cameras, scale: float):
    if backend == "raster":
        return RasterRenderer(cameras, scale)
    if backend == "bpy":
        # deferred: the bpy backend needs bpy, which the raster backend must not
        from .render_bpy import BpyRenderer

        return BpyRenderer(cameras, scale)
    raise PipelineError(f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")


# --------------------------------------------------------------------------- backgrounds


def load_backgrounds(spec, cameras) -> list[np.ndarray] | None:
    """Per-camera (H, W, 3) uint8 backgrounds at each camera's size, from one image, a
    folder with ``<camera>.png|jpg`` per camera, or a colour (``#RRGGBB`` or ``R,G,B``)."""
    if spec is None:
        return None
    spec = str(spec)
    path = Path(spec)
    if path.is_dir():
        out = []
        for cam in cameras:
            found = [p for p in (path / f"{cam.name}{ext}" for ext in (".png", ".jpg", ".jpeg")) if p.is_file()]
            if not found:
                raise PipelineError(
                    f"--background {path}: no image for camera {cam.name!r} (expected {cam.name}.png or .jpg)"
                )
            out.append(_read_background(found[0], cam))
        return out
    if path.is_file():
        return [_read_background(path, cam) for cam in cameras]
    colour = _parse_colour(spec)
    return [np.broadcast_to(np.array(colour, np.uint8), (cam.height, cam.width, 3)).copy() for cam in cameras]


def _read_background(path, cam):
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
            return [int(text[i : i + 2], 16) for i in (1, 3, 5)]
        parts = [int(v) for v in text.split(",")]
        if len(parts) == 3 and all(0 <= v <= 255 for v in parts):
            return parts
    except ValueError:
        pass
    raise PipelineError(
        f"--background {spec!r}: neither an image, a folder of images nor a colour like #808080 or 128,128,128"
    )


# --------------------------------------------------------------------------- the actor

# Clothing regions of the CMU bones (by name, so any actor fitted to a CMU-style template
# gets them): the colour frames should look like a dressed person to the segmenter.
REGION_COLOURS = {"skin": (205, 160, 130), "shirt": (70, 95, 150), "trousers": (60, 60, 72), "shoes": (40, 32, 28)}


def bone_region(bone: str) -> str:
    name = bone.lower()
    if name in ("head", "upperneck", "lowerneck") or any(
        key in name for key in ("hand", "finger", "thumb", "wrist", "radius")
    ):
        return "skin"
    if "foot" in name or "toes" in name:
        return "shoes"
    if name == "root" or any(key in name for key in ("femur", "tibia", "hipjoint")):
        return "trousers"
    return "shirt"


def actor_colours(actor) -> np.ndarray:
    """(V, 3) uint8 colour of every vertex: the clothing region of its main bone, varied a
    little per bone (a stable hash of its name) so that body parts stay distinguishable."""
    colours = []
    for name in actor.bone_names:
        base = np.array(REGION_COLOURS[bone_region(name)], float)
        jitter = (np.frombuffer(zlib.crc32(name.encode()).to_bytes(4, "little"), np.uint8)[:3] / 255.0 - 0.5) * 24
        colours.append(np.clip(base + jitter, 0, 255))
    main = np.argmax(np.asarray(actor.weights), axis=1)
    return np.rint(np.array(colours)[main]).astype(np.uint8)


def world_vertices(actor, pose_set: PoseSet, rows) -> np.ndarray:
    """(n, V, 3) world-space vertices of the posed actor for the given pose rows."""
    motion = pose_set.motion.select(rows)
    _, rotations, origins = bone_frames(actor.skeleton, motion)
    return actor.skin.deform(rotations, origins, transform=ASF_TO_WORLD, offsets=pose_set.offsets[rows])


def world_joints(pose_set: PoseSet, rows=None) -> np.ndarray:
    """(n, J, 3) world positions of the bone end points (the root's first)."""
    motion = pose_set.motion if rows is None else pose_set.motion.select(rows)
    offsets = pose_set.offsets if rows is None else pose_set.offsets[rows]
    pose = forward_kinematics(pose_set.skeleton, motion)
    return asf_to_world(pose.ends) + offsets[:, None, :]


def view_flags(cameras, masks, joints) -> np.ndarray:
    """(n, C) flags per frame and camera: joints off the image, border contact, empty."""
    n = joints.shape[0]
    flags = np.zeros((n, len(cameras)), dtype=np.uint8)
    points = joints.reshape(-1, 3)
    for c, cam in enumerate(cameras):
        p = cam.to_camera(points)
        pix = cam.project_camera_points(p).reshape(n, -1, 2)
        depth = p[:, 2].reshape(n, -1)
        inside = (
            (pix[..., 0] >= -0.5)
            & (pix[..., 0] <= cam.width - 0.5)
            & (pix[..., 1] >= -0.5)
            & (pix[..., 1] <= cam.height - 0.5)
            & (depth > 0)
        )
        flags[~inside.all(axis=1), c] |= ds.FLAG_OUT_OF_VIEW
        m = masks[c]
        border = m[:, 0, :].any(1) | m[:, -1, :].any(1) | m[:, :, 0].any(1) | m[:, :, -1].any(1)
        flags[border, c] |= ds.FLAG_TOUCHES_BORDER
        flags[~m.reshape(n, -1).any(1), c] |= ds.FLAG_EMPTY
    return flags


# --------------------------------------------------------------------------- the dataset


def _settings_digest(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _write_metadata(out: Path, cameras, pose_set: PoseSet, scale: float) -> None:
    """Everything but the chunks; rewritten on every unfinished run (it is deterministic),
    so a kill during it leaves nothing half-made for the next run."""
    write_json(out / "cameras.json", [cam.scaled(scale) for cam in cameras])
    write_asf(pose_set.skeleton, out / "actor.asf")
    write_amc(pose_set.motion, pose_set.skeleton, out / "poses.amc")
    world_root = world_joints(pose_set)[:, 0]
    with atomic_write(out / "placements.npz", "wb") as handle:
        np.savez(handle, offsets=pose_set.offsets, world_root=world_root)
    write_text_atomic(out / "sources.json", json.dumps(pose_set.sources) + "\n")


def _prepare(
    out: Path, actor_dir: Path, cameras, pose_set: PoseSet, settings: dict, chunk_size: int, overwrite: bool
) -> dict:
    digest = _settings_digest(settings)
    manifest_path = out / "manifest.json"
    if out.is_dir() and manifest_path.is_file():
        try:
            old = json.loads(manifest_path.read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
        ours = isinstance(old, dict) and old.get("format") == ds.FORMAT_NAME
        if ours and old.get("settings_digest") == digest:
            # resuming only adds what is missing, so an earlier version's dataset (no marker) resumes too
            if made_by(out) != VERB_RENDER:
                write_marker(out, VERB_RENDER)
            if not old.get("complete"):
                _write_metadata(out, cameras, pose_set, settings["scale"])
            return old
        if ours and not overwrite:
            changed = sorted(k for k in settings if old.get("settings", {}).get(k) != settings[k])
            raise PipelineError(
                f"{out} holds a dataset rendered with other settings "
                f"(changed: {', '.join(changed) or 'format'}); choose another "
                "--out or pass --overwrite"
            )
    # replacing: only a folder that 'render' made, and only with --overwrite
    check_output_dir(out, VERB_RENDER, overwrite)
    if out.exists():
        _clear(out)
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, VERB_RENDER)
    n = pose_set.n_frames
    scaled = [cam.scaled(settings["scale"]) for cam in cameras]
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
    ds.write_manifest(out, manifest)  # first: from now on the folder is this dataset
    _write_metadata(out, cameras, pose_set, settings["scale"])
    return manifest


def _clear(out: Path) -> None:
    for child in out.iterdir():
        if child.is_dir():
            shutil.rmtree(child)
        else:
            child.unlink()


# --------------------------------------------------------------------------- workers

# Worker state lives at module level so a pool process sets it up once.
_WORKER: dict = {}


def _worker_init(actor_dir, cameras, backend, scale, out, rgb, background, chunk_size):
    out = Path(out)
    actor = load_actor(actor_dir)
    # The poses exactly as the dataset stores them, so the masks match poses.amc.
    skeleton = read_asf(out / "actor.asf")
    motion = read_amc(out / "poses.amc", skeleton)
    with np.load(out / "placements.npz", allow_pickle=False) as data:
        offsets = data["offsets"]
    scaled = [cam.scaled(scale) for cam in cameras]
    _WORKER.clear()
    _WORKER.update(
        actor=actor,
        cameras=scaled,
        renderer=make_renderer(backend, cameras, scale),
        pose_set=PoseSet(skeleton, motion, offsets, []),
        out=out,
        rgb=rgb,
        backgrounds=load_backgrounds(background, scaled) if rgb else None,
        colours=actor_colours(actor) if rgb else None,
        chunk_size=chunk_size,
    )


def _render_chunk(index: int):
    w = _WORKER
    size = w["chunk_size"]
    rows = np.arange(index * size, min((index + 1) * size, w["pose_set"].n_frames))
    stats = dict.fromkeys(STAGES, 0.0)
    render_rows(w, index, rows, stats)
    return len(rows), stats


def render_rows(w: dict, index: int, rows, stats: dict | None = None) -> None:
    """Render pose rows ``rows`` and store them as chunk ``index``."""
    clock = time.process_time
    stats = {} if stats is None else stats
    t0 = clock()
    pose_set = w["pose_set"]
    verts = world_vertices(w["actor"], pose_set, rows)
    faces = w["actor"].faces
    t1 = clock()
    n_cam = len(w["cameras"])
    per_camera = [[] for _ in range(n_cam)]
    per_camera_rgb = [[] for _ in range(n_cam)]
    for f in range(len(rows)):
        if w["rgb"]:
            masks, images = w["renderer"].render_rgb(verts[f], faces, w["backgrounds"], w["colours"])
            for c, image in enumerate(images):
                per_camera_rgb[c].append(image)
        else:
            masks = w["renderer"].render(verts[f], faces)
        for c, m in enumerate(masks):
            per_camera[c].append(m)
    masks = [np.stack(m) for m in per_camera]
    t2 = clock()
    flags = view_flags(w["cameras"], masks, world_joints(pose_set, rows))
    t3 = clock()
    rgb = [np.stack(r) for r in per_camera_rgb] if w["rgb"] else None
    ds.write_chunk(w["out"], index, masks, flags, rgb)
    t4 = clock()
    for key, seconds in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
        stats[key] = stats.get(key, 0.0) + seconds


def _pool_init(init_args, parent):
    die_with_parent(parent)  # a render killed outright must not go on writing chunks
    _worker_init(*init_args)


def render_dataset(
    actor_dir,
    cameras,
    pose_set: PoseSet,
    out,
    scale: float = 0.125,
    backend: str = "raster",
    workers: int = 1,
    chunk_size: int = 64,
    rgb: bool = False,
    background=None,
    overwrite: bool = False,
    stats: dict | None = None,
    progress: bool = True,
) -> Path:
    """Render (or finish rendering) a dataset; returns its path.

    ``stats``, when given, receives the CPU seconds per stage (:data:`STAGES`, summed
    over the workers), ``chunks`` rendered and ``resumed`` chunks found already done.
    """
    out = Path(out)
    cameras = list(cameras)
    if not scale > 0:
        raise PipelineError(f"--scale must be positive, got {scale}")
    if backend not in BACKENDS:
        raise PipelineError(f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")
    if workers < 1 or chunk_size < 1:
        raise PipelineError("--workers and --chunk-size must be at least 1")
    if background is not None and not rgb:
        raise PipelineError("--background is for the colour frames; add --rgb")
    if rgb and background is None:
        background = DEFAULT_BACKGROUND
    if rgb:  # fail now on a bad background, not in a worker
        load_backgrounds(background, [cam.scaled(scale) for cam in cameras])
    settings = {
        "scale": float(scale),
        "backend": backend,
        "rgb": bool(rgb),
        "background": None if background is None else str(background),
        "poses": hashlib.sha256(pose_bytes(pose_set)).hexdigest()[:16],
        "cameras": [c.name for c in cameras],
        "calibration": hashlib.sha256(camera_bytes(cameras)).hexdigest()[:16],
        "actor": str(Path(actor_dir).resolve()),
        # the folder's contents too: an actor fitted or built again there renders anew
        "actor_files": actor_digest(actor_dir),
    }
    manifest = _prepare(out, Path(actor_dir), cameras, pose_set, settings, chunk_size, overwrite)
    n_chunks, chunk_size = manifest["n_chunks"], manifest["chunk_size"]
    n_cam = len(cameras)
    n_frames = pose_set.n_frames

    def rows_in(i):
        return min(chunk_size, n_frames - i * chunk_size)

    todo = [
        i for i in range(n_chunks) if not ds.chunk_is_valid(out, i, n_cam, rows_in(i), rgb, manifest["image_sizes"])
    ]
    done_frames = n_frames - sum(rows_in(i) for i in todo)
    if done_frames:
        print(f"resuming: {n_chunks - len(todo)} of {n_chunks} chunks already rendered, {len(todo)} to go", flush=True)
    ds.remove_stale_temporaries(out)
    init_args = (str(actor_dir), cameras, backend, scale, str(out), rgb, background, chunk_size)
    totals = dict.fromkeys(STAGES, 0.0)
    bar = (
        Progress(n_frames * n_cam, label=f"render ({backend})", unit="silhouettes", initial=done_frames * n_cam)
        if progress
        else None
    )
    if workers <= 1 or len(todo) <= 1:
        _worker_init(*init_args)
        results = map(_render_chunk, todo)
        _consume(results, bar, totals, n_cam)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(todo)), initializer=_pool_init, initargs=(init_args, os.getpid())) as pool:
            _consume(pool.imap_unordered(_render_chunk, todo), bar, totals, n_cam)
    if bar is not None:
        bar.close()
    if _WORKER.get("renderer") is not None:  # the in-process renderer (a Blender scene)
        _WORKER["renderer"].close()
        _WORKER.clear()
    manifest["complete"] = True
    ds.write_manifest(out, manifest)
    if stats is not None:
        stats.update(totals, chunks=len(todo), resumed=n_chunks - len(todo))
    return out


def _consume(results, bar, totals, n_cam):
    for n, chunk_stats in results:
        for key, seconds in chunk_stats.items():
            totals[key] += seconds
        if bar is not None:
            bar.update(n * n_cam)


def pose_bytes(pose_set: PoseSet) -> bytes:
    """The poses' identity for the settings digest: frame ids, offsets and channels.

    Values are rounded to 1e-9 first: the same take loaded twice can differ in the last bit
    (BLAS rounding varies with threads and alignment), which must not make a resumed render
    refuse its own settings."""

    def exact(values):
        return (np.round(np.asarray(values, dtype=float), 9) + 0.0).tobytes()  # + 0.0: no −0

    parts = [pose_set.motion.frame_ids.tobytes(), exact(pose_set.offsets)]
    parts += [name.encode() + exact(pose_set.motion.channels[name]) for name in sorted(pose_set.motion.channels)]
    return b"".join(parts)


def camera_bytes(cameras) -> bytes:
    return b"".join(
        c.name.encode()
        + np.asarray(c.size, np.int64).tobytes()
        + c.K.tobytes()
        + c.dist.tobytes()
        + c.R.tobytes()
        + c.t.tobytes()
        for c in cameras
    )
