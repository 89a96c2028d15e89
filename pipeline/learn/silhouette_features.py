"""Silhouette masks → the concatenated feature vector I of the report's Fig. 3.

Per view: find the silhouette's bounding box, grow it by a margin, crop, resize to
``size × size`` and flatten (row-major); the views are concatenated in calibration order,
so a frame of V views becomes a vector of ``V · size²`` values in [0, 1] (the fraction of
each output cell covered by the silhouette, thanks to area interpolation).

Aspect ratio
    ``aspect="pad"`` (default) grows the box to a square around its centre before
    resizing, so the silhouette keeps its shape: an arm raised sideways widens the box and
    shows up as a thinner body, not as a squashed one. ``aspect="stretch"`` resizes the
    (margined) box itself to the square, which is the report's literal "crop to fully
    enclose, then resize"; it uses every output pixel but throws away the box's aspect
    ratio, which is pose information. Both are kept so the choice can be measured.

Empty views (no foreground pixel) give an all-zero block and are flagged in the
``empty`` array rather than raising: a camera can lose the person for a frame.
A box that touches the image border is flagged ``clipped``: the crop then lacks part of
the person and its features are unreliable.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core import PipelineError

ASPECT_MODES = ("pad", "stretch")


@dataclass
class SilhouetteFeatures:
    """Features of a batch of frames: ``features`` (N, V·size²) float32, flags (N, V) bool."""

    features: np.ndarray
    empty: np.ndarray
    clipped: np.ndarray


def _as_views(masks):
    """Accept (N, V, H, W) or a sequence of V arrays (N, H_v, W_v) (views may differ in size)."""
    if isinstance(masks, np.ndarray):
        if masks.ndim == 3:  # one frame
            masks = masks[None]
        if masks.ndim != 4:
            raise PipelineError(f"silhouette masks must have shape (frames, views, height, width), got {masks.shape}")
        return [masks[:, v] for v in range(masks.shape[1])]
    views = [np.asarray(m) for m in masks]
    if not views:
        raise PipelineError("no camera views given")
    counts = {v.shape[0] if v.ndim == 3 else -1 for v in views}
    if -1 in counts or len(counts) != 1:
        raise PipelineError(
            "every view must be an array (frames, height, width) with the same number of frames; "
            f"got shapes {[v.shape for v in views]}"
        )
    return views


def _foreground_u8(view: np.ndarray) -> np.ndarray:
    """Binary uint8 mask without copying when the input is already bool/uint8."""
    if view.dtype == np.bool_:
        return view.view(np.uint8)
    if view.dtype == np.uint8:
        return view
    if np.issubdtype(view.dtype, np.floating):
        return (view > 0.5).view(np.uint8)
    return (view != 0).view(np.uint8)


def crop_square(x0, y0, w, h, margin, aspect):
    """Source rectangle (x, y, width, height), possibly outside the image, for one box."""
    side = max(w, h)
    grow = margin * side
    if aspect == "pad":
        cx, cy = x0 + w / 2.0, y0 + h / 2.0
        half = side / 2.0 + grow
        bx0, by0 = int(np.floor(cx - half)), int(np.floor(cy - half))
        full = int(np.ceil(2 * half))
        return bx0, by0, max(full, 1), max(full, 1)
    g = int(np.ceil(grow))
    return x0 - g, y0 - g, w + 2 * g, h + 2 * g


def _crop_resize(mask_u8, size, margin, aspect, out):
    """Fill ``out`` (size, size) float32; return (empty, clipped)."""
    x0, y0, w, h = cv2.boundingRect(mask_u8)
    if w == 0 or h == 0:
        out[:] = 0.0
        return True, False
    height, width = mask_u8.shape
    clipped = x0 == 0 or y0 == 0 or x0 + w == width or y0 + h == height
    bx, by, bw, bh = crop_square(x0, y0, w, h, margin, aspect)
    # A large box is first reduced by an integer factor (OpenCV's fast path for area
    # averaging) on a grid anchored at the box corner, so only the part of the box inside
    # the image is touched and the zero padding is added in whole cells afterwards.
    # Without this a full-resolution crop costs several ms per view.
    factor = max(1, min(bw, bh) // (2 * size))
    cw, ch = -(-bw // factor) * factor, -(-bh // factor) * factor
    ix0, iy0 = max(bx, 0), max(by, 0)
    ix1, iy1 = min(bx + bw, width), min(by + bh, height)
    top, left = iy0 - by, ix0 - bx
    pt, pl = top % factor, left % factor
    pb, pr = -(pt + iy1 - iy0) % factor, -(pl + ix1 - ix0) % factor
    region = cv2.compare(mask_u8[iy0:iy1, ix0:ix1], 0, cv2.CMP_NE)
    if pt or pl or pb or pr:
        region = cv2.copyMakeBorder(region, pt, pb, pl, pr, cv2.BORDER_CONSTANT, value=0)
    if factor > 1:
        region = cv2.resize(
            region, (region.shape[1] // factor, region.shape[0] // factor), interpolation=cv2.INTER_AREA
        )
    ct, cl = top // factor, left // factor
    cb, cr = ch // factor - ct - region.shape[0], cw // factor - cl - region.shape[1]
    canvas = cv2.copyMakeBorder(region, ct, cb, cl, cr, cv2.BORDER_CONSTANT, value=0)
    small = canvas.astype(np.float32)
    small *= 1.0 / 255.0
    out[:] = cv2.resize(small, (size, size), interpolation=cv2.INTER_AREA)
    return False, clipped


def extract_features(masks, size: int = 60, margin: float = 0.05, aspect: str = "pad") -> SilhouetteFeatures:
    """Features of every frame; see the module docstring for the layout and flags."""
    if aspect not in ASPECT_MODES:
        raise PipelineError(f"aspect must be one of {ASPECT_MODES}, got {aspect!r}")
    if int(size) < 2:
        raise PipelineError(f"feature size must be at least 2 pixels, got {size}")
    if margin < 0:
        raise PipelineError(f"crop margin must be >= 0, got {margin}")
    size = int(size)
    views = _as_views(masks)
    n_frames, n_views = views[0].shape[0], len(views)
    features = np.empty((n_frames, n_views, size, size), dtype=np.float32)
    empty = np.zeros((n_frames, n_views), dtype=bool)
    clipped = np.zeros((n_frames, n_views), dtype=bool)
    for v, view in enumerate(views):
        fg = _foreground_u8(view)
        for f in range(n_frames):
            empty[f, v], clipped[f, v] = _crop_resize(np.ascontiguousarray(fg[f]), size, margin, aspect, features[f, v])
    return SilhouetteFeatures(features.reshape(n_frames, n_views * size * size), empty, clipped)


class SilhouettePreprocessor:
    """Callable masks → features with fixed parameters, so training and capture match."""

    def __init__(self, size: int = 60, margin: float = 0.05, aspect: str = "pad"):
        self.size = size
        self.margin = margin
        self.aspect = aspect

    def get_params(self) -> dict:
        return {"size": int(self.size), "margin": float(self.margin), "aspect": str(self.aspect)}

    def transform(self, masks) -> SilhouetteFeatures:
        return extract_features(masks, self.size, self.margin, self.aspect)

    def __call__(self, masks) -> np.ndarray:
        return self.transform(masks).features

    def n_features(self, n_views: int) -> int:
        return n_views * int(self.size) ** 2
