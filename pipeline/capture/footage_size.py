"""How a camera's footage maps onto its calibrated image, decided from evidence.

A frame of the calibrated size is used as it is (``exact``). A frame that is an exact
uniform scale of it (both sides scale by one factor, up to rounding to whole pixels: a
544x960 proxy of 1088x1920) is resized (``scaled``). Anything else is only accepted when a
registration against a *reference* (footage of the same camera at the calibrated size, in
the same static room, e.g. another take) finds one clear placement (``placed``). Two
hypotheses are tried, each over every whole-pixel offset:

- the frame matches the calibration in one side and lacks (or has extra) columns or rows
  in the other: a crop or a pad; the real pixels go to their offset without resampling and
  the missing ones are zeros outside :attr:`SizeDecision.valid`;
- the frame, scaled uniformly to match the calibration in one side, has a few rows or
  columns more or fewer in the other: a rescaled export with another crop (the bundled
  Pose2Sim example's 1080-wide videos are 1088-wide ones scaled by 1080/1088, with 7 rows
  more at the top and the bottom).

Both compare gradient images (robust to exposure changes between takes) by normalised
cross-correlation over the part of the image every candidate covers, using the median of
several frames of each side so a moving person counts little. The best candidate must
score at least :data:`MIN_SCORE` and beat the other hypothesis and any second peak of
its own by :data:`MIN_MARGIN`; otherwise, or when the difference
is more than :data:`MAX_MISMATCH` of a side, the footage is refused with a
:class:`FileFormatError` that names the camera, the file, both sizes and what to do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..core import FileFormatError

# A crop or pad is "a few" columns or rows: at most this fraction of the calibrated side
# (encoders pad 1080 to 1088, 0.7 %).
MAX_MISMATCH = 0.02
# The registration's best candidate needs this correlation of the gradient images …
MIN_SCORE = 0.3
# … and this lead over every other explanation: the best of the other hypothesis and any
# second peak of its own (the offsets next to a peak correlate almost as well: shoulders
# of one peak, not rivals).
MIN_MARGIN = 0.1
# Frames whose median stands for a video (or a folder) in the registration.
REGISTRATION_FRAMES = 9
_EDGE = 3  # pixels left out next to every border: the gradient there is invented


@dataclass
class SizeDecision:
    """How one camera's frames of ``size`` become images of the ``calibrated`` size.

    Calibrated pixel-edge coordinates are ``X = scale * x + offset[0]`` (likewise Y) for
    the frame's edge coordinates x; ``valid`` = (x0, y0, x1, y1) is the part of the
    calibrated image the frame covers (x1, y1 exclusive, calibrated pixels).
    """

    camera: str
    file: str
    size: tuple
    calibrated: tuple
    decision: str  # exact, scaled or placed
    scale: float = 1.0
    offset: tuple = (0.0, 0.0)
    reference: str | None = None
    score: float | None = None
    runner_up: float | None = None
    candidates: list = field(default_factory=list)

    @property
    def resamples(self) -> bool:
        return self.scale != 1.0 or any(o != int(o) for o in self.offset)

    @property
    def valid(self) -> tuple:
        W, H = self.calibrated
        w, h = self.size
        x0 = max(0.0, self.offset[0])
        y0 = max(0.0, self.offset[1])
        x1 = min(float(W), self.offset[0] + self.scale * w)
        y1 = min(float(H), self.offset[1] + self.scale * h)
        return (x0, y0, x1, y1)

    def valid_at(self, size) -> tuple[int, int, int, int]:
        """The valid region in whole pixels of an image of ``size`` (the calibrated image
        resampled), shrunk to the pixels made only of real ones."""
        W, H = self.calibrated
        sx, sy = size[0] / W, size[1] / H
        x0, y0, x1, y1 = self.valid
        eps = 1e-6
        return (
            int(math.ceil(x0 * sx - eps)),
            int(math.ceil(y0 * sy - eps)),
            int(math.floor(x1 * sx + eps)),
            int(math.floor(y1 * sy + eps)),
        )

    def apply(self, image):
        """The frame at the calibrated size (zeros where it has no pixels)."""
        W, H = self.calibrated
        if self.decision == "exact":
            return image
        if self.decision == "scaled":
            return image  # resized to the working size by the caller, once
        if not self.resamples:
            ox, oy = int(self.offset[0]), int(self.offset[1])
            out = np.zeros((H, W) + image.shape[2:], image.dtype)
            x0, y0 = max(0, ox), max(0, oy)
            x1, y1 = min(W, ox + image.shape[1]), min(H, oy + image.shape[0])
            out[y0:y1, x0:x1] = image[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
            return out
        return warp_to_calibrated(image, self.scale, self.offset, (W, H))

    def to_dict(self, working_size=None) -> dict:
        out = {
            "file": self.file,
            "size": list(self.size),
            "calibrated_size": list(self.calibrated),
            "decision": self.decision,
        }
        if self.decision != "exact":
            out["scale"] = round(self.scale, 6)
        if self.decision == "placed":
            out["offset"] = [round(float(o), 3) for o in self.offset]
            out["valid_region_calibrated"] = [round(float(v), 3) for v in self.valid]
            out["reference"] = self.reference
            out["score"] = round(float(self.score), 4)
            out["runner_up"] = round(float(self.runner_up), 4)
            out["candidates"] = self.candidates
        if working_size is not None:
            out["working_size"] = list(working_size)
            out["valid_region"] = list(self.valid_at(working_size))
        return out


def warp_to_calibrated(image, scale, offset, size, interpolation=cv2.INTER_LINEAR):
    """``image`` scaled by ``scale`` and shifted by ``offset`` (calibrated pixels, edge
    coordinates) into a ``size`` canvas; zeros where it has no pixels."""
    # pixel centres: u_cal + 0.5 = scale * (u + 0.5) + offset
    M = np.array([[scale, 0.0, 0.5 * scale - 0.5 + offset[0]], [0.0, scale, 0.5 * scale - 0.5 + offset[1]]], np.float64)
    return cv2.warpAffine(
        image, M, tuple(int(v) for v in size), flags=interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


def uniform_scale(size, calibrated) -> float | None:
    """The factor from ``size`` to ``calibrated`` when both sides scale by it up to
    rounding to whole pixels, else None."""
    (w, h), (W, H) = size, calibrated
    fx, fy = W / w, H / h
    if abs(fx * h - H) < 1.0 and abs(fy * w - W) < 1.0:
        return fx if abs(fx - 1.0) < 1e-9 else (fx + fy) / 2.0
    return None


def grey_median(images) -> np.ndarray:
    """The per-pixel median of the frames in grey (float32): the static room."""
    greys = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im for im in images]
    if len(greys) == 1:
        return greys[0].astype(np.float32)
    return np.median(np.stack(greys), axis=0).astype(np.float32)


def _gradients(grey):
    smooth = cv2.GaussianBlur(grey, (0, 0), 1.0)
    return cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)


def _unit(parts: list) -> np.ndarray:
    """The gradient parts as one zero-mean, unit-length vector (zeros if flat)."""
    x = np.concatenate([v.ravel() for v in parts]).astype(np.float32)
    x -= x.mean()
    norm = float(np.sqrt(np.dot(x, x)))
    return x / norm if norm > 0 else x


def hypotheses(size, calibrated) -> list[dict]:
    """The crop/pad placements worth testing: for each side that can be matched by a
    uniform scale, the other side's difference and whether it is small enough."""
    (w, h), (W, H) = size, calibrated
    out = []
    for axis, scale in ((0, H / h), (1, W / w)):  # axis = the side that may be cropped
        if axis == 0:
            cal, extent = W, scale * w
        else:
            cal, extent = H, scale * h
        diff = cal - extent  # > 0: pixels missing, < 0: pixels extra
        out.append({"axis": axis, "scale": scale, "diff": diff, "small": 1.0 <= abs(diff) <= MAX_MISMATCH * cal + 1e-9})
    return out


def register(source_grey, reference_grey, size, calibrated) -> tuple[dict, list[dict]]:
    """Score every offset of every hypothesis; returns (best, all candidates).

    A crop or pad is tried at whole-pixel offsets by slicing; a rescaled frame is warped
    at each half-pixel offset (its placement is resampled anyway, and a half-pixel error
    costs a fine texture most of its correlation)."""
    W, H = calibrated
    ref_g = _gradients(reference_grey)
    candidates = []
    for hyp in hypotheses(size, calibrated):
        if not hyp["small"]:
            continue
        scale, axis, diff = hyp["scale"], hyp["axis"], hyp["diff"]
        cal, other = (W, H)[axis], (H, W)[axis]
        extent = cal - diff
        lo, hi = (0, int(math.floor(diff))) if diff > 0 else (int(math.ceil(diff)), 0)
        # the calibrated span every candidate covers (so all are compared on equal terms)
        a = max(0, hi) + _EDGE
        b = int(math.floor(min(cal, lo + extent))) - _EDGE

        def span(g, shift=0):
            if axis == 0:
                return g[_EDGE : other - _EDGE, a - shift : b - shift]
            return g[a - shift : b - shift, _EDGE : other - _EDGE]

        ref_vec = _unit([span(g) for g in ref_g])
        if scale == 1.0:
            src_g = _gradients(source_grey)
            steps = [float(o) for o in range(lo, hi + 1)]
        else:
            steps = [lo + 0.5 * i for i in range(2 * (hi - lo) + 1)]
        for off in steps:
            if scale == 1.0:
                parts = [span(g, int(off)) for g in src_g]
            else:
                shift = [0.0, 0.0]
                shift[axis] = off
                parts = [span(g) for g in _gradients(warp_to_calibrated(source_grey, scale, shift, (W, H)))]
            candidates.append(
                {"axis": axis, "scale": scale, "offset": off, "score": float(np.dot(ref_vec, _unit(parts)))}
            )
    if not candidates:
        return None, []
    best = dict(max(candidates, key=lambda c: c["score"]))
    # The rivals are other explanations: the other hypothesis, and a second peak of the
    # best one (a repeating texture); the best one's own shoulders are not.
    rivals = []
    for axis in {c["axis"] for c in candidates}:
        row = [c for c in candidates if c["axis"] == axis]
        if axis != best["axis"]:
            rivals.append(max(c["score"] for c in row))
            continue
        for i, c in enumerate(row):
            left = row[i - 1]["score"] if i > 0 else -np.inf
            right = row[i + 1]["score"] if i + 1 < len(row) else -np.inf
            if c["score"] >= max(left, right) and abs(c["offset"] - best["offset"]) > 1:
                rivals.append(c["score"])
    best["runner_up"] = max(rivals) if rivals else -1.0
    best["subpixel"] = best["offset"]
    if best["scale"] != 1.0:  # a parabola through the peak and its half-pixel neighbours
        around = {c["offset"]: c["score"] for c in candidates if c["axis"] == best["axis"]}
        left, right = around.get(best["offset"] - 0.5), around.get(best["offset"] + 0.5)
        if left is not None and right is not None:
            curve = left - 2 * best["score"] + right
            if curve < 0:
                best["subpixel"] = best["offset"] + 0.5 * float(np.clip(0.5 * (left - right) / curve, -0.5, 0.5))
    return best, candidates


def mismatch_hint(size, calibrated) -> str:
    w, h = size
    if uniform_scale((h, w), calibrated) is not None:
        return " (rotated by 90°?)"
    return ""


def decide(camera, path, size, calibrated, sample=None, reference=None, reference_path=None, is_mask=False):
    """The :class:`SizeDecision` for frames of ``size``, or a :class:`FileFormatError`.

    ``sample()`` gives the median grey of several frames of this footage and
    ``reference()`` the reference's median grey at the calibrated size (None: no
    reference); both are called only when a registration is needed."""
    size, calibrated = tuple(int(v) for v in size), tuple(int(v) for v in calibrated)
    (w, h), (W, H) = size, calibrated
    base = dict(camera=camera, file=str(path), size=size, calibrated=calibrated)
    if size == calibrated:
        return SizeDecision(**base, decision="exact")
    factor = uniform_scale(size, calibrated)
    if factor is not None:
        return SizeDecision(**base, decision="scaled", scale=factor)
    head = f"camera {camera!r}: frames are {w}x{h} but the calibration says {W}x{H}"
    options = [hyp for hyp in hypotheses(size, calibrated) if hyp["small"]]
    if not options:
        raise FileFormatError(
            path,
            f"{head}, not a uniform scale of it nor a crop or pad of a few pixels"
            f"{mismatch_hint(size, calibrated)}; re-export the footage at {W}x{H} or recalibrate at this size",
        )
    if is_mask:
        raise FileFormatError(
            path, f"{head}; masks cannot be placed by registration, write them at {W}x{H} (or an exact scale of it)"
        )
    if reference is None:
        raise FileFormatError(
            path,
            f"{head}: a crop, pad or other rescale whose placement only a registration can tell; give "
            f"--reference {camera}=FILE (a video or image of this camera at {W}x{H} in the same room, "
            f"e.g. another take) or re-export the footage at {W}x{H}",
        )
    best, table = register(sample(), reference(), size, calibrated)
    clear = best is not None and best["score"] >= MIN_SCORE and best["score"] - best["runner_up"] >= MIN_MARGIN
    if not clear:
        found = "no candidate" if best is None else f"best {best['score']:.2f}, next {best['runner_up']:.2f}"
        raise FileFormatError(
            path,
            f"{head}, and registering it against the reference {reference_path} finds no clear placement "
            f"({found}; needs ≥ {MIN_SCORE} and a lead of {MIN_MARGIN}); give a reference of the same camera "
            f"and room, or re-export the footage at {W}x{H}",
        )
    offset = [0.0, 0.0]
    offset[best["axis"]] = best["subpixel"]
    return SizeDecision(
        **base,
        decision="placed",
        scale=float(best["scale"]) if best["scale"] != 1.0 else 1.0,
        offset=tuple(offset),
        reference=str(reference_path),
        score=best["score"],
        runner_up=best["runner_up"],
        candidates=[
            {"side": "columns" if c["axis"] == 0 else "rows", "scale": round(c["scale"], 6), "offset": c["offset"]}
            | {"score": round(c["score"], 4)}
            for c in table
        ],
    )


def reference_grey(camera, path, calibrated, read_frames) -> np.ndarray:
    """The median grey of a reference file at the calibrated size (exact or an exact
    uniform scale of it); ``read_frames(path)`` gives its frames."""
    path = Path(path)
    frames = read_frames(path)
    if not frames:
        raise FileFormatError(path, f"camera {camera!r}: the reference has no readable frame")
    grey = grey_median(frames)
    size = (grey.shape[1], grey.shape[0])
    if size != tuple(calibrated):
        if uniform_scale(size, calibrated) is None:
            raise FileFormatError(
                path,
                f"camera {camera!r}: the reference is {size[0]}x{size[1]}, it must be at the calibrated "
                f"{calibrated[0]}x{calibrated[1]} (or an exact scale of it)",
            )
        grey = cv2.resize(grey, tuple(calibrated), interpolation=cv2.INTER_LINEAR)
    return grey
