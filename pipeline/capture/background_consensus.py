"""A camera's background learned from frames the performer is in: per pixel, the colour
most of the frames agree on.

The per-pixel median is the background only where the performer covers the pixel in less
than half of the frames. A performer who moves about but stays near one spot covers
some pixels in more than half of them, and the median keeps part of him there (a ghost that
later hides the same part of him). The performer's colours at such a pixel change as the
limbs pass over it (shirt, trousers, skin, shadowed folds); the background's does not. So
the background is taken as the largest group of mutually consistent samples (within the
noise of a difference of two frames, ``agreement`` as a χ² quantile with 3 degrees of
freedom): the sample with the most others near it, and the median of those others. It is
the median again wherever the background is seen in most frames, and it recovers the
background wherever it is the most frequent colour, not just the majority one.

Most pixels need no search: where half the frames agree with the median, it is the
background. Memory stays bounded: the samples are compared a band of rows at a time.
"""

from __future__ import annotations

import cv2
import numpy as np

# 99 % quantile of a χ² variable with 3 degrees of freedom: two samples of the same
# background differ by less than this (in units of the difference's per-channel variance)
# with probability 0.99.
_CHI2_3_99 = 11.345

_BAND_BYTES = 64 * 2**20  # the (samples × samples) distance arrays of one band of rows


def _masked_median(values, keep):
    """Median along axis 0 of ``values`` (N, ...) over the entries where ``keep``; every
    position must keep at least one."""
    big = np.where(keep, values, np.inf)
    big.sort(axis=0)
    count = keep.sum(axis=0)
    lo = np.take_along_axis(big, ((count - 1) // 2)[None], axis=0)[0]
    hi = np.take_along_axis(big, (count // 2)[None], axis=0)[0]
    return 0.5 * (lo + hi)


def consensus_background(
    images, noise: float, edge_shake: float = 0.3, agreement: float = _CHI2_3_99, max_candidates: int = 12
):
    """(background float32 H×W×3, per-pixel noise σ H×W or None) from ``images``, a list of
    N colour frames (H×W×3) of one camera.

    ``noise`` is one frame's sensor σ per channel (grey levels); at a pixel the tolerance
    also grows with the background's gradient times ``edge_shake`` (edges flicker with
    sub-pixel shake and compression, as in the segmenter's own noise model). The noise
    returned is the median absolute deviation of the agreeing samples (None with fewer than
    three frames, as a plain median gives none either). ``max_candidates`` samples, spread
    evenly, are tried as the centre of the largest group."""
    stack = np.stack([np.asarray(im)[..., :3] for im in images])
    n, height, width = stack.shape[:3]
    if n < 3:
        return np.median(stack, axis=0).astype(np.float32), None
    median = np.median(stack, axis=0).astype(np.float32)
    gy, gx = np.gradient(cv2.cvtColor(median, cv2.COLOR_BGR2GRAY))
    sigma2 = np.square(noise) + np.square(edge_shake * np.hypot(gx, gy))
    # a difference of two frames has twice one frame's variance, on each channel
    limit = (agreement * 2.0 * sigma2).astype(np.float32)
    background = np.empty((height, width, 3), np.float32)
    spread = np.empty((height, width), np.float32)
    # A background seen in a good share of the frames is seen in a good share of any
    # evenly spread subset of them: those are the candidates for the centre of its group.
    candidates = np.unique(np.linspace(0, n - 1, min(n, max_candidates)).round().astype(int))
    rows = max(1, int(_BAND_BYTES // (4 * 3 * n * width)))
    for r0 in range(0, height, rows):
        r1 = min(height, r0 + rows)
        x = stack[:, r0:r1].astype(np.float32)
        band_limit = limit[r0:r1]
        centre = median[r0:r1].copy()
        agree = np.square(x - centre).sum(axis=-1) < band_limit
        # where half the frames agree with the median it is the background (most pixels:
        # the performer covers a small part of the image); the rest look for the group
        hard = 2 * np.count_nonzero(agree, axis=0) < n
        if hard.any():
            hx, hard_limit = x[:, hard], band_limit[hard]
            support = np.empty((len(candidates), hx.shape[1]), np.int32)
            for k, i in enumerate(candidates):
                support[k] = np.count_nonzero(np.square(hx - hx[i]).sum(axis=-1) < hard_limit, axis=0)
            best = candidates[np.argmax(support, axis=0)]
            centre[hard] = hx[best, np.arange(hx.shape[1])]
            agree[:, hard] = np.square(hx - centre[hard]).sum(axis=-1) < hard_limit
        agree = np.repeat(agree[..., None], 3, axis=-1)
        med = _masked_median(x, agree)
        background[r0:r1] = med
        mad = _masked_median(np.abs(x - med), agree)
        spread[r0:r1] = 1.4826 * mad.mean(axis=-1)
    return background, spread
