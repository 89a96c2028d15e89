"""Synthetic takes for the segmentation experiment: a skinned actor rendered in colour over
real photographs (scikit-image's ``skimage.data``), with sensor noise and JPEG, the true
silhouettes, clean plates, and optionally a bystander composited into one view.

The performer walks (CMU 02_01) along a small loop around the origin so that a temporal
background model sees every background pixel at some time, yet never leaves any view.
Cached under ``out/bench/segmentation/`` as npz.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import skimage.data

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from experiments.experiment_common import ASSETS, CALIB, OUT, TEMPLATE, _cli  # noqa: E402
from pipeline.actor.build import load_actor  # noqa: E402
from pipeline.cameras.calibration import load_calibration  # noqa: E402
from pipeline.motion.training_poses import poses_from_motions  # noqa: E402
from pipeline.render.raster import RasterRenderer  # noqa: E402
from pipeline.render.render_dataset import actor_colours, world_vertices  # noqa: E402

CACHE = OUT / "segmentation"
# A floor point all four cameras of the bundled rig see well (found by a grid search for the
# largest margin of a 1.7 m column to every image border).
LOOP_CENTRE = (-0.6, 0.2)

# Backgrounds per take, one photograph per camera. Take "A": rocket (dark blue-grey
# regions close to the shirt and trousers), the stereo motorcycle (clutter), gravel (grey
# texture like the trousers), coffee (browns close to the skin). Take "B": other photos.
# Take "C": a third set, for acceptance only.
TAKES = {
    "A": {
        "backgrounds": ["rocket", "stereo_motorcycle", "gravel", "coffee"],
        "motion": "02_01.amc",
        "frames": "1:300:10",
        "actor": "male",
    },
    "B": {
        "backgrounds": ["astronaut", "chelsea", "brick", "immunohistochemistry"],
        "motion": "02_01.amc",
        "frames": "5:305:10",
        "actor": "female",
    },
    # Held out: photographs not looked at while choosing a method on A and B, so its
    # figures are the acceptance test (camera: a dark coat and tripod; moon: grey craters
    # like the trousers; retina: dark reds; coins: dark grey ground).
    "C": {
        "backgrounds": ["camera", "moon", "retina", "coins"],
        "motion": "02_01.amc",
        "frames": "3:303:10",
        "actor": "male",
    },
    # A second held-out set, measured once after C with the method unchanged (grass: grey
    # blades; clock: grey wall and dark hands; hubble_deep_field: near-black sky; cell: dark
    # grey micrograph).
    "D": {
        "backgrounds": ["grass", "clock", "hubble_deep_field", "cell"],
        "motion": "02_01.amc",
        "frames": "7:307:10",
        "actor": "male",
    },
    # A third held-out set, fixed before the GrabCut guide's difference weight was measured
    # on it (cat: browns and greys; text and page: grey paper with dark strokes;
    # microaneurysms: a dark grey fundus).
    "E": {
        "backgrounds": ["cat", "text", "microaneurysms", "page"],
        "motion": "02_01.amc",
        "frames": "9:309:10",
        "actor": "male",
    },
}


def photo(name: str) -> np.ndarray:
    image = getattr(skimage.data, name)()
    if isinstance(image, tuple):
        image = image[0]
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def fit_photo(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Centre crop to the camera's aspect, then resize (RGB uint8)."""
    h, w = image.shape[:2]
    aspect = width / height
    if w / h > aspect:
        cw = int(round(h * aspect))
        x0 = (w - cw) // 2
        image = image[:, x0 : x0 + cw]
    else:
        ch = int(round(w / aspect))
        y0 = (h - ch) // 2
        image = image[y0 : y0 + ch]
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def degrade(image_rgb: np.ndarray, rng, noise: float = 4.0, quality: int = 80) -> np.ndarray:
    """Sensor noise then JPEG; returns BGR (as OpenCV reads footage)."""
    noisy = np.clip(image_rgb.astype(np.float32) + rng.normal(0, noise, image_rgb.shape), 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(noisy, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def actor_dir(body: str) -> Path:
    path = OUT / "segmentation" / "actors" / body
    if not (path / "weights.npz").is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        _cli(
            "actor",
            "build",
            "--mesh",
            ASSETS / "actors" / f"{body}.obj",
            "--asf",
            TEMPLATE,
            "--out",
            path,
            "--no-blend",
            "--weights",
            "envelope",
        )
    return path


def render_actor(
    body, motion, frames, cameras, scale, backgrounds, path_radius=(0.3, 0.25), phase=0.0, shift=LOOP_CENTRE
):
    """Masks [C](F,H,W) and RGB frames [C](F,H,W,3) of ``body`` walking a small loop."""
    actor = load_actor(actor_dir(body))
    poses = poses_from_motions(actor.skeleton, [ASSETS / "cmu" / motion], frames=frames, placement="centre")
    n = poses.n_frames
    angle = phase + np.linspace(0, 2 * np.pi, n, endpoint=False)
    poses.offsets[:, 0] += path_radius[0] * np.cos(angle) + shift[0]
    poses.offsets[:, 1] += path_radius[1] * np.sin(angle) + shift[1]
    renderer = RasterRenderer(cameras, scale=scale)
    colours = actor_colours(actor)
    verts = world_vertices(actor, poses, np.arange(n))
    masks = [[] for _ in cameras]
    images = [[] for _ in cameras]
    for f in range(n):
        ms, ims = renderer.render_rgb(verts[f], actor.faces, backgrounds, colours)
        for c in range(len(cameras)):
            masks[c].append(ms[c] > 0)
            images[c].append(ims[c])
    return renderer.cameras, [np.stack(m) for m in masks], [np.stack(i) for i in images]


def make_take(name: str, scale: float = 0.25, bystander_camera: int | None = None, seed: int = 0) -> dict:
    """{cameras, frames[C](F,H,W,3) BGR, truth[C](F,H,W) bool, plates[C](H,W,3) BGR}."""
    spec = TAKES[name]
    tag = f"{name}_{scale:g}_{bystander_camera}_{seed}"
    cache = CACHE / f"take_{tag}.npz"
    full = load_calibration(CALIB)
    cams = [c.scaled(scale) for c in full]
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as data:
            c = len(cams)
            return {
                "cameras": cams,
                "frames": [data[f"frames_{i}"] for i in range(c)],
                "truth": [data[f"truth_{i}"] for i in range(c)],
                "plates": [data[f"plate_{i}"] for i in range(c)],
                "bystander": [data[f"bystander_{i}"] for i in range(c)],
            }
    backgrounds = [fit_photo(photo(p), c.width, c.height) for p, c in zip(spec["backgrounds"], cams)]
    _, truth, images = render_actor(spec["actor"], spec["motion"], spec["frames"], full, scale, backgrounds)
    bystander = [np.zeros_like(t) for t in truth]
    if bystander_camera is not None:
        other = "female" if spec["actor"] == "male" else "male"
        c = bystander_camera
        _, bmask, bimg = render_actor(
            other, "charleston1.amc", f"1:{len(truth[0]) * 8}:8", [full[c]], scale, [backgrounds[c]], phase=2.0
        )
        # Put the bystander beside the performer's mean position, at the same size, so she
        # is a plausible person in that camera only (a 2D composite: the other cameras do
        # not see her).
        ys, xs = np.nonzero(truth[c].any(axis=0))
        bys, bxs = np.nonzero(bmask[0].any(axis=0))
        dx = int(round((xs.max() if xs.mean() < cams[c].width / 2 else xs.min()) - bxs.mean()))
        dx += int(0.15 * cams[c].width) * (1 if xs.mean() < cams[c].width / 2 else -1)
        dy = int(round(ys.mean() - bys.mean()))
        m = np.float32([[1, 0, dx], [0, 1, dy]])
        for f in range(len(truth[c])):
            bm = cv2.warpAffine(bmask[0][f].astype(np.uint8), m, (cams[c].width, cams[c].height)) > 0
            bi = cv2.warpAffine(bimg[0][f], m, (cams[c].width, cams[c].height))
            # The bystander stands behind the performer: the performer's pixels stay.
            put = bm & ~truth[c][f]
            images[c][f][put] = bi[put]
            bystander[c][f] = put
    rng = np.random.default_rng(seed)
    frames = [np.stack([degrade(im, rng) for im in per]) for per in images]
    plates = [degrade(bg, rng) for bg in backgrounds]
    CACHE.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i in range(len(cams)):
        arrays[f"frames_{i}"] = frames[i]
        arrays[f"truth_{i}"] = truth[i]
        arrays[f"plate_{i}"] = plates[i]
        arrays[f"bystander_{i}"] = bystander[i]
    np.savez_compressed(cache, **arrays)
    return {"cameras": cams, "frames": frames, "truth": truth, "plates": plates, "bystander": bystander}


if __name__ == "__main__":
    for take in ("A", "B"):
        for by in (None, 1):
            t = make_take(take, bystander_camera=by)
            for c, tr in enumerate(t["truth"]):
                border = tr[:, 0].any(1) | tr[:, -1].any(1) | tr[:, :, 0].any(1) | tr[:, :, -1].any(1)
                print(take, by, c, tr.shape, f"area {tr.mean():.3f}", "border frames", int(border.sum()))
