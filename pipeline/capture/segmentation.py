"""Silhouettes from colour footage: background subtraction and mask cleanup.

The background of each camera comes from a clean plate (an image of the empty scene) or
is learned from frames of the take: by default the colour most of those frames agree on at
each pixel (:mod:`pipeline.capture.background_consensus`: the background wherever it is
the most frequent colour, even where the performer covers the pixel in most frames), a
per-pixel median (the background only where it is seen in most frames), each with a
per-pixel noise level from the median absolute deviation, or OpenCV's MOG2 mixture warmed
up on the same frames. Either way the person must move while it learns.

A pixel is foreground when it differs from the background by more than ``threshold``
times the noise level. Before comparing, a global gain per colour channel (the median
ratio image/background, dominated by background pixels) is divided out, so a change of
exposure or lighting of the whole scene does not turn everything into foreground.

Shadow suppression follows Horprasert et al. (1999): with the brightness distortion
α = (I·B)/(B·B) and the chromaticity distortion |I − αB|, a pixel that is darker than the
background (``shadow_darkest`` ≤ α < 1) but of the same chroma is shadow-like. Brightness
and chroma alone take clothes of the background's own hue, only darker, for shadow; so a
shadow-like pixel that would otherwise be foreground is shadow only where the frame is the
plate dimmed by a smoothly varying ratio (``shadow_texture``, see
:meth:`BackgroundSegmenter.shadow_residual`): a cast shadow keeps the plate's texture, a
cloth replaces it.

Against a clean plate the difference is then grown by hysteresis (``grow_threshold``,
:meth:`BackgroundSegmenter.grown`): pixels whose smoothed score passes a lower threshold
and that are connected to the person join him, so dark trousers a few grey levels from a
dark floor stay one leg rather than a few specks; a background learned from the take is
not grown into (it is wrong where the performer stood longest), nor is a mask whose
boundary is not refined after (the growth takes the halo too).

Cleanup: morphological opening (speckle) then closing (cracks), with sizes given as
fractions of the image height so the behaviour does not depend on the resolution; keep
the largest connected component plus any other at least ``keep_fraction`` of its size
(an arm separated by a thin gap), pieces closer than ``group_size`` being sized together
(a leg cut into pieces by cracks where it matches the background); fill holes smaller
than ``hole_fraction`` of the silhouette. Real gaps (an arm on the hip shows the background through it) are larger and
stay open, as they are in the training renders.

Flags per mask: ``empty`` (no person), ``too_large`` (implausibly many foreground pixels:
the camera moved or the light changed locally) and ``touches_border`` (the person is
partly out of view, so the crop lacks part of the body).
"""

from __future__ import annotations

import math
import queue
import threading
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..core import PipelineError, Progress
from .background_consensus import consensus_background
from .visual_hull import VisualHull

METHODS = ("median", "consensus", "mog2")
REFINEMENTS = (None, "grabcut")

_CHI2_3_MEDIAN = 2.366  # median of a χ² variable with 3 degrees of freedom
_GRABCUT_SEED = 0x5EED  # any fixed value: a frame segments the same whatever came before it

# MOG2's labels in its output mask.
_MOG2_SHADOW = 127


def _as_float(image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise PipelineError(f"expected a colour image (H, W, 3), got shape {image.shape}")
    return image[..., :3].astype(np.float32)


def _odd_kernel(fraction: float, height: int) -> np.ndarray | None:
    size = int(round(fraction * height))
    if size < 2:
        return None
    size += 1 - size % 2
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def illumination_gain(image, background, min_level: float = 10.0, stride: int = 3) -> np.ndarray:
    """Per-channel global gain image/background, robust to the person (median ratio).

    A sparse grid of pixels (every ``stride``-th row and column) is plenty for a median.
    """
    image = _as_float(np.asarray(image)[::stride, ::stride])
    background = _as_float(np.asarray(background)[::stride, ::stride])
    gains = np.ones(3, np.float32)
    for c in range(3):
        b = background[..., c]
        sel = b > min_level
        if sel.sum() > 100:
            gains[c] = float(np.median(image[..., c][sel] / b[sel]))
    return np.clip(gains, 0.05, 20.0)


def image_noise(image) -> float:
    """Sensor noise σ (grey levels) of one image, after Immerkær (1996).

    The 3×3 kernel cancels locally planar image content; the median of its absolute
    response (instead of Immerkær's mean) keeps texture edges from inflating the
    estimate.
    """
    grey = _as_float(image).mean(axis=2)
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = cv2.filter2D(grey, -1, kernel)[1:-1, 1:-1]
    # For white noise of σ on each channel, the channel mean has σ/√3 and the kernel
    # multiplies it by √36 = 6.
    return float(1.4826 * np.median(np.abs(response)) / 6.0 * math.sqrt(3.0))


class _CameraBackground:
    """Background image, noise level and (for MOG2) the mixture model of one camera."""

    def __init__(self, image, noise, mog2=None, plate: bool = False):
        self.image = _as_float(image)
        self.plate = plate  # an image of the empty scene, not learned from the take
        # σ of a difference image−background: per pixel when learned from frames, else
        # from the plate's own high-frequency content (two noisy images: × √2).
        self.noise = noise if noise is not None else math.sqrt(2.0) * image_noise(self.image)
        self.mog2 = mog2
        self.norm2 = np.einsum("hwc,hwc->hw", self.image, self.image) + 1e-6
        gy, gx = np.gradient(cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY))
        # Edges of a textured background flicker with sub-pixel shake and compression:
        # their difference is larger than the sensor noise, by about |∇B| × the shake.
        self.gradient = np.hypot(gx, gy).astype(np.float32)

    def sigma(self, noise_floor: float, edge_shake: float) -> np.ndarray:
        """Per-pixel σ of the difference image (cached: it is fixed once fitted)."""
        key = (noise_floor, edge_shake)
        if getattr(self, "_sigma_key", None) != key:
            noise = np.maximum(self.noise, noise_floor)
            self._sigma = np.sqrt(np.square(noise) + np.square(edge_shake * self.gradient))
            self._sigma_key = key
        return self._sigma

    @property
    def shape(self):
        return self.image.shape[:2]


class BackgroundSegmenter:
    """Per-camera background subtraction + cleanup.

    Fit with :meth:`fit_plates` (clean plates) or :meth:`fit_frames` (learn from the
    first frames), then call :meth:`segment` per camera image or :meth:`segment_frame`
    for a whole synchronised frame.
    """

    needs_background = True  # for silhouette_stream: fit a background before segmenting

    def __init__(
        self,
        method: str = "consensus",
        threshold: float = 5.0,
        shadow_suppression: bool = True,
        shadow_darkest: float = 0.35,
        shadow_chroma: float = 0.06,
        shadow_texture: bool = True,
        shadow_texture_limit: float = 6.0,
        shadow_texture_scale: float = 0.004,
        compensate_illumination: bool = True,
        noise_floor: float = 2.0,
        edge_shake: float = 0.3,
        open_size: float = 0.004,
        close_size: float = 0.006,
        keep_fraction: float = 0.1,
        group_size: float = 0.02,
        hole_fraction: float | None = 0.02,
        min_area_fraction: float = 0.0005,
        max_area_fraction: float = 0.6,
        max_samples: int = 30,
        adaptive_noise: bool = True,
        max_noise_gain: float = 4.0,
        refine: str | None = "grabcut",
        seed_factor: float = 1.7,
        seed_erode: float = 0.008,
        refine_band: float = 0.012,
        refine_iterations: int = 3,
        matte: bool = True,
        matte_erode: float = 0.004,
        matte_band: float = 0.006,
        matte_window: float = 0.02,
        matte_contrast: float = 3.0,
        grow_threshold: float | None = 0.7,
    ):
        if refine not in REFINEMENTS:
            raise PipelineError(f"unknown edge refinement {refine!r}; choose grabcut or none")
        self.method = method
        self.threshold = threshold
        self.shadow_suppression = shadow_suppression
        self.shadow_darkest = shadow_darkest
        self.shadow_chroma = shadow_chroma
        self.shadow_texture = shadow_texture
        self.shadow_texture_limit = shadow_texture_limit
        self.shadow_texture_scale = shadow_texture_scale
        self.compensate_illumination = compensate_illumination
        self.noise_floor = noise_floor
        self.edge_shake = edge_shake
        self.open_size = open_size
        self.close_size = close_size
        self.keep_fraction = keep_fraction
        self.group_size = group_size
        self.hole_fraction = hole_fraction
        self.min_area_fraction = min_area_fraction
        self.max_area_fraction = max_area_fraction
        self.max_samples = max_samples
        self.adaptive_noise = adaptive_noise
        self.max_noise_gain = max_noise_gain
        self.refine = refine
        self.seed_factor = seed_factor
        self.seed_erode = seed_erode
        self.refine_band = refine_band
        self.refine_iterations = refine_iterations
        self.matte = matte
        self.matte_erode = matte_erode
        self.matte_band = matte_band
        self.matte_window = matte_window
        self.matte_contrast = matte_contrast
        self.grow_threshold = grow_threshold

    # --- fitting ------------------------------------------------------------------------

    def fit_plates(self, plates: dict) -> BackgroundSegmenter:
        """Clean plates {camera: BGR image}; the noise level is estimated from each plate."""
        if not plates:
            raise PipelineError("no background plates given")
        self.backgrounds_ = {cam: _CameraBackground(img, None, plate=True) for cam, img in plates.items()}
        return self

    def fit_frames(self, frames, n_frames: int) -> BackgroundSegmenter:
        """Learn each camera's background from the first ``n_frames`` of ``frames``, an
        iterable of ``(frame_number, {camera: image or None})`` such as a Footage."""
        if self.method not in METHODS:
            raise PipelineError(f"unknown background method {self.method!r}; choose one of {', '.join(METHODS)}")
        if n_frames < 1:
            raise PipelineError(f"need at least one frame to learn the background, got {n_frames}")
        step = max(1, math.ceil(n_frames / self.max_samples))
        samples: dict = {}
        mog2: dict = {}
        for count, (_, images) in enumerate(frames):
            if count >= n_frames:
                break
            for cam, image in images.items():
                if image is None:
                    continue
                if self.method == "mog2":
                    model = mog2.get(cam)
                    if model is None:
                        model = mog2[cam] = cv2.createBackgroundSubtractorMOG2(
                            history=max(2, n_frames),
                            varThreshold=self.threshold**2,
                            detectShadows=self.shadow_suppression,
                        )
                        model.setShadowThreshold(self.shadow_darkest)
                    model.apply(np.ascontiguousarray(image[..., :3]), learningRate=-1)
                elif count % step == 0:
                    samples.setdefault(cam, []).append(np.ascontiguousarray(image[..., :3]))
        if self.method == "mog2":
            if not mog2:
                raise PipelineError("no readable frame to learn the background from")
            self.backgrounds_ = {cam: _CameraBackground(m.getBackgroundImage(), None, m) for cam, m in mog2.items()}
            return self
        if not samples:
            raise PipelineError("no readable frame to learn the background from")
        self.backgrounds_ = {}
        for cam, images in samples.items():
            if self.method == "consensus":
                noise = float(np.median([image_noise(im) for im in images[:: max(1, len(images) // 5)]]))
                median, spread = consensus_background(images, max(noise, self.noise_floor), self.edge_shake)
                if spread is not None:
                    spread = np.maximum(spread, self.noise_floor)
                self.backgrounds_[cam] = _CameraBackground(median, spread)
                continue
            stack = np.stack(images)
            median = np.median(stack, axis=0).astype(np.float32)
            if len(images) >= 3:
                mad = np.median(np.abs(stack.astype(np.float32) - median), axis=0)
                noise = np.maximum(1.4826 * mad.mean(axis=2), self.noise_floor)
            else:
                noise = None
            self.backgrounds_[cam] = _CameraBackground(median, noise)
        return self

    def fit_take(self, footage) -> BackgroundSegmenter:
        """Learn each camera's background from the whole take (no plate): frames spread
        evenly over it, so a performer who moves about but never leaves still uncovers
        most of the background for the per-pixel median. ``footage`` is a Footage (read
        once more from its start afterwards)."""
        numbers = footage.frame_numbers()
        if numbers:
            step = max(1, math.ceil(len(numbers) / self.max_samples))
            wanted = set(numbers[::step])
            # the whole take is decoded once before the capture starts: say how far it is
            with Progress(numbers.index(max(wanted)) + 1, label="learning the background", unit="frames") as progress:

                def frames():
                    for f, images in footage:
                        progress.update()
                        if f in wanted:
                            yield f, images

                return self.fit_frames(frames(), len(wanted))
        # Unknown length (a video without a frame count): keep every frame, thinning the
        # kept ones by half whenever there are twice too many.
        kept: list = []
        stride = 1
        for count, (frame, images) in enumerate(footage):
            if count % stride == 0:
                kept.append((frame, images))
                if len(kept) >= 2 * self.max_samples:
                    kept = kept[::2]
                    stride *= 2
        return self.fit_frames(iter(kept), len(kept))

    # --- segmentation -------------------------------------------------------------------

    def _background(self, camera: str) -> _CameraBackground:
        if not hasattr(self, "backgrounds_"):
            raise PipelineError("the segmenter has no background yet: fit it first")
        bg = self.backgrounds_.get(camera)
        if bg is None:
            raise PipelineError(f"camera {camera!r}: no background (no plate, or no readable frame while learning)")
        return bg

    def _prepared(self, camera: str, image):
        bg = self._background(camera)
        img = _as_float(image)
        if img.shape[:2] != bg.shape:
            raise PipelineError(
                f"camera {camera!r}: image is {img.shape[1]}x{img.shape[0]}, its background {bg.shape[1]}x{bg.shape[0]}"
            )
        if self.compensate_illumination:
            img = img / illumination_gain(img, bg.image)
        return bg, img

    def score(self, camera: str, image) -> np.ndarray:
        """Squared difference image−background over its noise variance (float, H×W);
        shadow pixels score 0 (see :meth:`score_and_shadow`)."""
        z, shadow = self.score_and_shadow(camera, image)
        z[shadow] = 0.0
        return z

    def score_and_shadow(self, camera: str, image):
        """The score before shadow suppression and the shadow-like pixels (bool).

        With ``adaptive_noise`` the variance is rescaled per frame so that the median pixel
        (background, as the person covers far less than half the image) scores the median
        of a χ² with 3 degrees of freedom."""
        bg, img = self._prepared(camera, image)
        diff = img - bg.image
        sigma2 = np.square(bg.sigma(self.noise_floor, self.edge_shake))
        z = np.einsum("hwc,hwc->hw", diff, diff) / sigma2
        noise_scale = 1.0
        if self.adaptive_noise:
            # JPEG and the sensor make a frame differ from its plate by more than the
            # plate's own high-frequency content suggests; the frame itself tells by how much.
            # A ratio beyond ``max_noise_gain``² is no noise: the camera moved or the light
            # changed, which must stay visible (flagged too_large), so it is left alone.
            ratio = float(np.median(z[::2, ::2])) / _CHI2_3_MEDIAN
            if 0 < ratio <= self.max_noise_gain**2:
                noise_scale = max(ratio, 1.0 / self.max_noise_gain**2)
                z /= noise_scale
        if self.shadow_suppression:
            alpha = np.einsum("hwc,hwc->hw", img, bg.image) / bg.norm2
            # |I − αB|² = |I|² − α²|B|² for the projection αB of I onto B.
            chroma2 = np.einsum("hwc,hwc->hw", img, img) - np.square(alpha) * bg.norm2
            limit2 = np.square(self.threshold) * sigma2
            same_chroma = (chroma2 < limit2) | (chroma2 < np.square(self.shadow_chroma * alpha) * bg.norm2)
            shadow = same_chroma & (alpha >= self.shadow_darkest) & (alpha < 1.0)
            if self.shadow_texture:
                # Only shadow-like pixels that would otherwise be foreground matter.
                candidates = shadow & (z > self.threshold**2)
                if candidates.any():
                    shadow &= ~candidates | self._textureless(img, bg, sigma2 * noise_scale, candidates)
        else:
            shadow = np.zeros(z.shape, bool)
        return z, shadow

    def _textureless(self, img, bg: _CameraBackground, sigma2, candidates) -> np.ndarray:
        """Where the residual of :meth:`shadow_residual` is below ``shadow_texture_limit``,
        computed only on the candidates' box plus the reach of its two Gaussians (beyond
        it the result is not looked at, inside it is the whole image's): the candidates
        lie near the person, a small part of the frame."""
        height, width = candidates.shape
        scale = self.shadow_texture_scale * height
        # OpenCV's float Gaussian reaches 4σ; the residual is blurred twice (σ, then 1.5σ)
        reach = int(math.ceil(4.0 * scale) + math.ceil(4.0 * 1.5 * scale)) + 2
        rows, cols = np.nonzero(candidates.any(axis=1))[0], np.nonzero(candidates.any(axis=0))[0]
        y0, y1 = max(0, rows[0] - reach), min(height, rows[-1] + 1 + reach)
        x0, x1 = max(0, cols[0] - reach), min(width, cols[-1] + 1 + reach)
        out = np.ones(candidates.shape, bool)
        if (y1 - y0) * (x1 - x0) >= 0.8 * height * width:
            return self.shadow_residual(img, bg, sigma2) < self.shadow_texture_limit
        crop = _CameraBackground.__new__(_CameraBackground)
        crop.image, crop.norm2 = bg.image[y0:y1, x0:x1], bg.norm2[y0:y1, x0:x1]
        residual = self.shadow_residual(img[y0:y1, x0:x1], crop, sigma2[y0:y1, x0:x1], height=height)
        out[y0:y1, x0:x1] = residual < self.shadow_texture_limit
        return out

    def shadow_residual(self, img, bg: _CameraBackground, sigma2, height: int | None = None) -> np.ndarray:
        """How far the frame is from the plate dimmed by a smoothly varying ratio (H×W).

        A cast shadow dims the light falling on the surface, so the frame is the plate
        times a ratio that varies slowly (the penumbra) and keeps the plate's texture
        (multiplicative, so camera gamma keeps it too); a cloth replaces the plate: its
        folds and edges, or the plate texture it hides, are not explained by any smooth
        ratio. Per pixel, the ratio is the local least-squares one, ``G*(I·B) / G*(B·B)``
        with a Gaussian G of ``shadow_texture_scale`` × the image height; the residual
        ``|I − ratio·B|²`` over the difference variance, averaged over a somewhat larger
        Gaussian, is about 3 (χ² with 3 degrees of freedom) for a shadow. Where frame and
        plate are both flat the test cannot tell (nor can anything local): such pixels
        stay shadow. ``height`` is the whole image's when ``img`` is a crop of it.
        """
        height = img.shape[0] if height is None else height
        scale = self.shadow_texture_scale * height
        ratio = cv2.GaussianBlur(np.einsum("hwc,hwc->hw", img, bg.image), (0, 0), scale)
        ratio /= cv2.GaussianBlur(bg.norm2, (0, 0), scale)
        rest = img - ratio[..., None] * bg.image
        energy = np.einsum("hwc,hwc->hw", rest, rest) / sigma2
        return cv2.GaussianBlur(energy, (0, 0), 1.5 * scale)

    def foreground(self, camera: str, image) -> np.ndarray:
        """Raw foreground (bool, H×W) before cleanup."""
        bg = self._background(camera)
        if bg.mog2 is not None:
            _, img = self._prepared(camera, image)
            frame = np.clip(img, 0, 255).astype(np.uint8)
            labels = bg.mog2.apply(frame, learningRate=0)
            return labels == 255 if self.shadow_suppression else labels > 0
        return self.score(camera, image) > self.threshold**2

    def refine_edges(self, camera: str, image, mask, z, shadow=None) -> np.ndarray:
        """GrabCut around a cleaned mask, seeded by confident fore- and background.

        Sure foreground: the eroded mask of pixels scoring above ``seed_factor``² times the
        threshold; probable foreground: the mask and the shadow-like pixels near it that
        differ from the background; probable background: a band around it;
        sure background elsewhere. GrabCut's colour models run on an image whose first
        channel is the difference to the background (so clothes of the background's colour
        still stand out) and whose others are the frame's blue and green, and its graph cut
        snaps the boundary to the edges of both. The cleaned mask's halo (JPEG ringing,
        closing) and its misses on colour-close background are what it corrects.

        GrabCut's colour models also take dark clothes over a dark ground for background
        and cut whole limbs away; with ``matte`` the result is joined by the cleaned mask
        with its boundary and the pixels GrabCut removed decided pixel by pixel
        (:meth:`matte_edges`), which keeps such a limb and still drops the halo and the
        gaps between the limbs that the cleanup's closing filled; the pixels GrabCut added
        beyond the cleaned mask are decided the same way, against the person's colour
        inside it (its colour models add a dark gap between an arm and the trunk to dark
        clothes beside it); a piece of the cleaned mask that is not chained to GrabCut's
        person by gaps under ``group_size`` stays dropped.
        """
        if not mask.any():
            return mask
        shadow = np.zeros(mask.shape, bool) if shadow is None else shadow
        bg, img = self._prepared(camera, image)
        height, width = mask.shape
        band = max(2, int(round(self.refine_band * height)))
        ys, xs = np.nonzero(mask)
        x0, x1 = max(0, xs.min() - 2 * band), min(width, xs.max() + 2 * band + 1)
        y0, y1 = max(0, ys.min() - 2 * band), min(height, ys.max() + 2 * band + 1)
        strong = self.clean((z > np.square(self.seed_factor * self.threshold)) & ~shadow)
        erode = _odd_kernel(self.seed_erode, height)
        if erode is not None:
            strong = cv2.erode(strong, erode)
        labels = np.full(mask.shape, cv2.GC_BGD, np.uint8)
        labels[cv2.dilate(mask, np.ones((2 * band + 1, 2 * band + 1), np.uint8)) > 0] = cv2.GC_PR_BGD
        labels[mask > 0] = cv2.GC_PR_FGD
        # Clothes darker than the background in its own hue look like shadow: near the
        # silhouette they are left to GrabCut's colour models instead of being dropped.
        labels[(labels == cv2.GC_PR_BGD) & shadow & (z > self.threshold**2)] = cv2.GC_PR_FGD
        labels[strong > 0] = cv2.GC_FGD
        fallback = self.clean((z > self.threshold**2) & ~shadow)
        if not (labels == cv2.GC_FGD).any():
            return fallback
        diff = np.abs(img - bg.image).mean(axis=2) * 3.0
        guide = np.concatenate([diff[..., None], img[..., :2]], axis=2)
        guide = np.ascontiguousarray(np.clip(guide[y0:y1, x0:x1], 0, 255).astype(np.uint8))
        sub = np.ascontiguousarray(labels[y0:y1, x0:x1])
        models = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        # GrabCut starts its colour models by k-means from OpenCV's random generator, whose
        # state is the calling thread's and moves on with every call: unseeded, a frame's
        # mask would depend on which frames that thread segmented before it.
        cv2.setRNGSeed(_GRABCUT_SEED)
        try:
            cv2.grabCut(guide, sub, None, models[0], models[1], self.refine_iterations, cv2.GC_INIT_WITH_MASK)
        except cv2.error:  # a degenerate seed set (one colour only): keep the cleaned mask
            return fallback
        out = np.zeros_like(mask)
        out[y0:y1, x0:x1] = np.where((sub == cv2.GC_FGD) | (sub == cv2.GC_PR_FGD), 255, 0).astype(np.uint8)
        if self.matte:
            # every pixel GrabCut removed is decided too, not only the boundary band: the
            # cleanup's closing fills the gap between an arm and the trunk, which GrabCut
            # opens again and an undecided interior would close
            matted = self._matte(bg, img, mask, also=out == 0) > 0
            # and so is every pixel GrabCut added beyond the cleaned mask, against the
            # person's colour inside that mask: its colour models take a dark gap between an
            # arm and the trunk for the dark clothes beside it
            kept = out > 0
            added = kept & (mask == 0)
            if added.any():
                judged = self._matte(bg, img, (mask > 0) | added, also=added, person=mask) > 0
                kept &= ~added | judged
            joined = (kept | matted).astype(np.uint8)
            # what GrabCut dropped as a whole (a blob apart from the person) stays dropped;
            # pieces chained to the person by gaps under the cleanup's grouping size are his
            kernel = _odd_kernel(self.group_size, height) if self.group_size else None
            grouping = cv2.dilate(joined, kernel) if kernel is not None else joined
            count, pieces = cv2.connectedComponents(grouping, connectivity=8)
            held = np.unique(pieces[out > 0])
            out = (np.isin(pieces, held[held > 0]) & (joined > 0)).astype(np.uint8)
        return self.clean(out > 0)

    def matte_edges(self, camera: str, image, mask, also=None) -> np.ndarray:
        """The cleaned mask with each pixel near its boundary (and each pixel of ``also``,
        a bool image) decided as a mixture.

        A boundary pixel sees part person, part background: I ≈ αF + (1 − α)B, with B the
        background there and F the person's colour nearby (the mean of the frame over the
        mask's interior, eroded by ``matte_erode`` × the image height, under a Gaussian of
        ``matte_window`` × the height). Within ``matte_band`` × the height inside the
        boundary, a pixel stays foreground only if the least-squares α = (I − B)·(F − B) /
        |F − B|² exceeds one half; nothing is added (beside the feet, a cast shadow of the
        clothes' own hue would pass). Where F is too close to B (within ``matte_contrast`` times the
        difference's noise σ) or there is no interior near, α says nothing and the mask is
        kept. Unlike GrabCut's colour models, this compares a pixel with the person beside
        it and the background behind it, so dark trousers over a dark floor of another
        shade stay; the halo (a pixel mostly background) goes.
        """
        if not (np.asarray(mask) > 0).any():
            return mask
        return self._matte(*self._prepared(camera, image), mask, also)

    def _matte(self, bg: _CameraBackground, img, mask, also=None, person=None) -> np.ndarray:
        """:meth:`matte_edges` on an image already :meth:`_prepared` against ``bg``; the
        person's colour F comes from the interior of ``person`` (a mask, default ``mask``)."""
        m = np.asarray(mask) > 0
        if not m.any():
            return mask
        height = m.shape[0]
        erode = max(1, int(round(self.matte_erode * height)))
        band = max(1, int(round(self.matte_band * height)))
        inside = m if person is None else np.asarray(person) > 0
        interior = cv2.erode(inside.astype(np.uint8), np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
        inner_band = cv2.erode(m.astype(np.uint8), np.ones((2 * band + 1, 2 * band + 1), np.uint8))
        zone = m & (inner_band == 0)
        if also is not None:
            zone |= m & np.asarray(also, bool)
        ys, xs = np.nonzero(zone)
        if not len(ys):
            return mask
        # only the box around the boundary zone, plus the Gaussian's reach, is needed
        scale = max(1.0, self.matte_window * height)
        reach = int(math.ceil(4.0 * scale)) + 1
        y0, y1 = max(0, ys.min() - reach), min(height, ys.max() + 1 + reach)
        x0, x1 = max(0, xs.min() - reach), min(m.shape[1], xs.max() + 1 + reach)
        inner = interior[y0:y1, x0:x1].astype(np.float32)
        frame, back = img[y0:y1, x0:x1], bg.image[y0:y1, x0:x1]
        weight = cv2.GaussianBlur(inner, (0, 0), scale)
        person = cv2.GaussianBlur(frame * inner[..., None], (0, 0), scale) / np.maximum(weight, 1e-6)[..., None]
        contrast = person - back
        contrast2 = np.einsum("hwc,hwc->hw", contrast, contrast)
        alpha = np.einsum("hwc,hwc->hw", frame - back, contrast) / np.maximum(contrast2, 1e-6)
        sigma = bg.sigma(self.noise_floor, self.edge_shake)[y0:y1, x0:x1]
        decided = zone[y0:y1, x0:x1] & (weight > 0.05) & (contrast2 > np.square(self.matte_contrast * sigma))
        out = m.copy()
        box = out[y0:y1, x0:x1]
        box[decided] = alpha[decided] > 0.5
        return out.astype(np.uint8) * 255

    def grown(self, foreground, z, shadow) -> np.ndarray:
        """``foreground`` (bool) grown by hysteresis: the pixels whose score, smoothed by a
        Gaussian of one pixel (the noise is per pixel, whatever the resolution), exceeds
        (``grow_threshold`` × the threshold)² and that are connected to the cleaned
        foreground, shadow-like pixels excepted.

        Dark trousers over a dark ground differ from it by little more than the noise: per
        pixel most of such a leg scores under the threshold, but it is one piece of weak
        difference joined to the person, which background noise is not. Only against a
        clean plate: a background learned from the take is wrong where the performer stood
        longest, and the growth follows those errors into the room. And only with the
        boundary refinement after it: the growth also takes the halo around the person
        (JPEG ringing, blur, resampling), which the refinement trims.
        """
        smooth = cv2.GaussianBlur(z.astype(np.float32), (0, 0), 1.0)
        weak = (smooth > np.square(self.grow_threshold * self.threshold)) & ~shadow
        if not weak.any():
            return foreground
        _, pieces = cv2.connectedComponents((weak | foreground).astype(np.uint8), connectivity=8)
        held = np.unique(pieces[self.clean(foreground) > 0])
        return foreground | (np.isin(pieces, held[held > 0]) & weak)

    def clean(self, foreground) -> np.ndarray:
        """Morphology, connected components and hole filling; uint8 mask 0/255."""
        mask = np.asarray(foreground).astype(np.uint8)
        height = mask.shape[0]
        kernel = _odd_kernel(self.open_size, height)
        if kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        kernel = _odd_kernel(self.close_size, height)
        if kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        grouping = mask
        kernel = _odd_kernel(self.group_size, height) if self.group_size else None
        if kernel is not None:
            grouping = cv2.dilate(mask, kernel)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(grouping, connectivity=8)
        if count <= 1:
            return np.zeros_like(mask)
        # Pieces a few pixels apart (a leg cut by a crack of colour-close background) are
        # sized as one, by the area of the mask inside their dilated union.
        areas = np.bincount(labels[mask > 0], minlength=count)[1:]
        keep = np.nonzero(areas >= self.keep_fraction * areas.max())[0] + 1
        mask = (np.isin(labels, keep) & (mask > 0)).astype(np.uint8)
        if self.hole_fraction is None or self.hole_fraction > 0:
            mask = self._fill_holes(mask)
        return mask * 255

    def _fill_holes(self, mask):
        count, labels, stats, _ = cv2.connectedComponentsWithStats(1 - mask, connectivity=4)
        border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
        limit = np.inf if self.hole_fraction is None else self.hole_fraction * mask.sum()
        holes = [k for k in range(1, count) if k not in border and stats[k, cv2.CC_STAT_AREA] <= limit]
        if holes:
            mask = mask | np.isin(labels, holes).astype(np.uint8)
        return mask

    def flags(self, mask) -> list[tuple[str, str]]:
        """Problems of a cleaned mask as ``(flag, detail)`` pairs."""
        mask = np.asarray(mask)
        total = mask.size
        area = int(np.count_nonzero(mask))
        out = []
        if area < max(1, self.min_area_fraction * total):
            out.append(("empty", f"{area} foreground pixels"))
            return out
        if area > self.max_area_fraction * total:
            out.append(("too_large", f"{100.0 * area / total:.0f}% of the image is foreground"))
        edges = (mask[0].any(), mask[-1].any(), mask[:, 0].any(), mask[:, -1].any())
        if any(edges):
            sides = [s for s, e in zip(("top", "bottom", "left", "right"), edges) if e]
            out.append(("touches_border", "silhouette touches the " + ", ".join(sides) + " edge"))
        return out

    def segment(self, camera: str, image) -> tuple[np.ndarray, list[tuple[str, str]]]:
        """Cleaned mask (uint8 0/255) of one camera image and its flags."""
        bg = self._background(camera)
        if bg.mog2 is not None:
            mask = self.clean(self.foreground(camera, image))
            return mask, self.flags(mask)
        z, shadow = self.score_and_shadow(camera, image)
        foreground = (z > self.threshold**2) & ~shadow
        if self.grow_threshold is not None and bg.plate and self.refine == "grabcut":
            foreground = self.grown(foreground, z, shadow)
        mask = self.clean(foreground)
        if self.refine == "grabcut":
            mask = self.refine_edges(camera, image, mask, z, shadow)
        return mask, self.flags(mask)

    def segment_frame(self, frame: int, images: dict, quality=None) -> dict:
        """Masks {camera: mask or None} for one synchronised frame; flags go to ``quality``
        (a :class:`pipeline.capture.footage.QualityRecord`) when given."""
        return segment_views(self.segment, frame, images, quality)


def segment_views(segment, frame: int, images: dict, quality=None) -> dict:
    """{camera: mask or None} of one synchronised frame, each image through ``segment(camera,
    image) → (mask, flags)``; the flags go to ``quality`` (a QualityRecord) when given."""
    out = {}
    for cam, image in images.items():
        if image is None:
            out[cam] = None
            continue
        mask, flags = segment(cam, image)
        if quality is not None:
            for flag, detail in flags:
                quality.add(frame, cam, flag, detail)
        out[cam] = mask
    return out


def mask_flags(mask, min_area_fraction: float = 0.0005, max_area_fraction: float = 0.6):
    """The flags of :meth:`BackgroundSegmenter.flags` for ready-made masks."""
    checker = BackgroundSegmenter(min_area_fraction=min_area_fraction, max_area_fraction=max_area_fraction)
    return checker.flags(mask)


def iou(a, b) -> float:
    """Intersection over union of two masks (nonzero = foreground); 1.0 when both are empty."""
    a = np.asarray(a) != 0
    b = np.asarray(b) != 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def _fit_background(segmenter, footage, plates, background_frames, whole_take) -> None:
    """Fit ``segmenter``'s background: the plates, the whole take or its first frames."""
    if plates is not None:
        segmenter.fit_plates(plates)
    elif whole_take:
        segmenter.fit_take(footage)
    elif background_frames:
        segmenter.fit_frames(footage.frames(limit=background_frames), background_frames)
    else:
        raise PipelineError(
            "colour footage needs a background: clean plates (--background "
            "DIR), a number of frames to learn it from (--background-frames N) or the whole take"
        )
    missing = [n for n in footage.names if n not in segmenter.backgrounds_]
    if missing:
        raise PipelineError(
            f"camera {missing[0]!r}: no background (no readable frame among the frames it was to be learned from)"
        )


def silhouette_stream(
    footage,
    plates: dict | None = None,
    background_frames: int | None = None,
    segmenter: BackgroundSegmenter | None = None,
    whole_take: bool = False,
    multi_view: bool = False,
    hull_cameras=None,
    ahead: int = 0,
):
    """(frame_number, {camera: mask or None}) for a whole take, whatever the input kind.

    ``footage`` is a :class:`pipeline.capture.footage.Footage`. Ready-made masks pass through
    and are only checked; colour footage is segmented against ``plates`` ({camera:
    image}, see :func:`pipeline.capture.footage.read_background_plates`), against a background
    learned from the first ``background_frames`` frames, or (``whole_take``) from frames
    spread over the whole take; either way the take is then read again from its start.
    ``multi_view`` cuts each mask to the visual hull of all views
    (:class:`pipeline.capture.visual_hull.VisualHull`), which drops what one camera alone
    sees (a bystander) and flags a view that disagrees with the others
    ``segmentation_failed`` (its mask is then the hull's projection); ``hull_cameras``
    (names) carve it from those cameras only, the others' masks passing unchanged (a camera
    kept out to judge the capture must not be shaped by the others). A ``segmenter`` that
    needs no background (``needs_background`` False, e.g.
    :class:`pipeline.capture.person_segmentation.PersonSegmenter`) segments each frame as
    it comes. Flags go into ``footage.quality``.

    ``ahead`` > 0 decodes the footage in a thread of its own and segments each camera in
    another, up to ``ahead`` frames ahead of the caller (OpenCV and numpy release the GIL,
    so they run beside the caller's work); the masks and flags are the same as without.
    """
    if footage.is_mask:
        checker = segmenter or BackgroundSegmenter()
        for frame, masks in footage:
            for cam, mask in masks.items():
                if mask is not None:
                    for flag, detail in checker.flags(mask):
                        footage.quality.add(frame, cam, flag, detail)
            yield frame, masks
        return
    segmenter = segmenter or BackgroundSegmenter()
    if segmenter.needs_background:
        _fit_background(segmenter, footage, plates, background_frames, whole_take)
    carved = [c for c in footage.cameras if hull_cameras is None or c.name in hull_cameras]
    hull = VisualHull(carved) if multi_view else None
    if ahead > 0:
        segmented = _segmented_ahead(segmenter, footage, ahead)
    else:
        segmented = ((frame, segmenter.segment_frame(frame, images, footage.quality)) for frame, images in footage)
    for frame, masks in segmented:
        if hull is not None:
            cut, failed = hull.consistent({c.name: masks.get(c.name) for c in carved})
            masks.update(cut)
            for cam, detail in failed.items():
                footage.quality.add(frame, cam, "segmentation_failed", detail)
        yield frame, masks


_END = object()  # the reader's last word: the footage is over
SEGMENTING_THREADS = 2  # a camera always in the same one, in take order


def _segmented_ahead(segmenter, footage, ahead: int):
    """(frame, {camera: mask or None}) of ``footage`` in order, as ``segment_frame`` gives
    them, read by one thread and segmented by :data:`SEGMENTING_THREADS` others, up to
    ``ahead`` frames in advance. A camera is always segmented by the same thread, which
    keeps its frames in take order (a person segmenter tracks its person from frame to
    frame). The flags are added here, in the caller's thread, once a frame's masks are all
    done: the record sees one writer per frame, the reader having added that frame's
    footage flags before handing it on."""
    frames: queue.Queue = queue.Queue(maxsize=ahead)
    stop = threading.Event()

    def read():
        try:
            for item in footage:
                while not stop.is_set():
                    try:
                        frames.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            frames.put(_END)
        except BaseException as error:  # handed to the caller, which raises it
            frames.put(error)

    def take():
        item = frames.get()
        if isinstance(item, BaseException):
            raise item
        return item

    reader = threading.Thread(target=read, name="footage-reader", daemon=True)
    workers: dict = {}
    lanes: dict = {}  # camera → the thread that segments it
    pending: list = []
    try:
        reader.start()
        done = False
        while True:
            while not done and len(pending) < ahead:
                item = take()
                if item is _END:
                    done = True
                    break
                frame, images = item
                futures = {}
                for cam, image in images.items():
                    if image is None:
                        futures[cam] = None
                        continue
                    if cam not in lanes:
                        lanes[cam] = len(lanes) % SEGMENTING_THREADS
                    if lanes[cam] not in workers:
                        workers[lanes[cam]] = ThreadPoolExecutor(1, thread_name_prefix=f"segment-{lanes[cam]}")
                    futures[cam] = workers[lanes[cam]].submit(segmenter.segment, cam, image)
                pending.append((frame, futures))
            if not pending:
                return
            frame, futures = pending.pop(0)
            masks = {}
            for cam, future in futures.items():
                if future is None:
                    masks[cam] = None
                    continue
                mask, flags = future.result()
                for flag, detail in flags:
                    footage.quality.add(frame, cam, flag, detail)
                masks[cam] = mask
            yield frame, masks
    finally:
        stop.set()
        for future in (f for _, futures in pending for f in futures.values() if f is not None):
            future.cancel()
        for worker in workers.values():
            worker.shutdown(wait=True)
        while reader.is_alive():
            try:
                frames.get(timeout=0.1)
            except queue.Empty:
                pass
        reader.join()
