"""Multi-view consistency of silhouettes: a voxel visual hull carved from the calibrated
cameras' masks, projected back into each view.

A voxel is kept when every camera that sees it, except at most ``tolerance`` of them, has
it inside its mask, and at least all cameras but ``tolerance`` see it inside (cameras whose
mask is missing abstain). With ``tolerance=1`` a part the
segmentation missed in one view survives (the other views agree on it), and anything only
one camera sees — a bystander, a flicker, a background object that differs from the plate —
has no support and is carved away. Votes alone leave one gap: where the cones of two other
views of the performer cross beside him, a bystander that one view sees there is voted in
(by those two, the fourth disagreeing or not seeing the place). So a voxel that not every
view has inside must also be corroborated (``corroborate``): every view that has it inside
(two at least) must have it outside what the hull every view agrees on explains of its
mask. A part one view missed or cannot see is unexplained in all the others; the crossing
cones hold the performer in those two views, which the agreed hull explains.

Each view's mask is then cut to the projection of the hull (slightly dilated), which keeps
its own boundary, and a view whose mask disagrees with the hull for most of its area (and
does not cover where the hull puts the person) is reported as failed so the capture can go
on from the other views.

The voxel grid covers ``bounds`` (world metres, z up); by default a box around the point
nearest to all optical axes, 5 m square and 2.3 m high from the floor (z = 0). Each voxel
centre is projected once, so carving a frame is one lookup per voxel and camera.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..core import PipelineError


def axes_meeting_point(cameras) -> np.ndarray:
    """The world point nearest (least squares) to all cameras' optical axes."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in cameras:
        d = cam.R[2] / np.linalg.norm(cam.R[2])  # the optical axis in world coordinates
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ cam.centre
    return np.linalg.lstsq(a, b, rcond=None)[0]


def default_bounds(cameras, half_width: float = 2.5, height: float = 2.3) -> np.ndarray:
    centre = axes_meeting_point(cameras)
    return np.array(
        [
            [centre[0] - half_width, centre[1] - half_width, 0.0],
            [centre[0] + half_width, centre[1] + half_width, height],
        ]
    )


class VisualHull:
    """Voxel carving over fixed cameras; masks per camera name (uint8/bool, or None)."""

    def __init__(
        self,
        cameras,
        voxel: float = 0.03,
        bounds=None,
        tolerance: int = 1,
        max_voxels: int = 4_000_000,
        corroborate: bool = True,
    ):
        if len(cameras) < 2:
            raise PipelineError("a visual hull needs at least two calibrated cameras")
        self.cameras = list(cameras)
        self.names = [c.name for c in self.cameras]
        self.tolerance = int(tolerance)
        self.corroborate = bool(corroborate)
        bounds = default_bounds(self.cameras) if bounds is None else np.asarray(bounds, float)
        span = bounds[1] - bounds[0]
        count = np.prod(np.ceil(span / voxel))
        if count > max_voxels:  # keep memory bounded: coarser voxels for a large volume
            voxel = voxel * (count / max_voxels) ** (1.0 / 3.0)
        self.voxel = float(voxel)
        axes = [np.arange(lo + voxel / 2, hi, voxel) for lo, hi in zip(bounds[0], bounds[1])]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        index = []
        seen = np.zeros(len(grid), np.int16)
        for cam in self.cameras:
            depth = cam.to_camera(grid)[:, 2]
            pix = cam.project(grid)
            inside = (depth > 0.05) & cam.in_image(pix)
            flat = np.full(len(grid), -1, np.int64)
            uv = np.rint(pix[inside]).astype(np.int64)
            flat[inside] = np.clip(uv[:, 1], 0, cam.height - 1) * cam.width + np.clip(uv[:, 0], 0, cam.width - 1)
            index.append(flat)
            seen += inside
        # Voxels seen by fewer than two cameras cannot be checked by any other view.
        keep = seen >= 2
        self.points = grid[keep]
        self.index = [flat[keep] for flat in index]
        self.seen = seen[keep]
        # Projected size of a voxel in each camera (pixels), for splatting the hull back.
        self.footprint = []
        for cam, flat in zip(self.cameras, self.index):
            depth = cam.to_camera(self.points[flat >= 0])[:, 2] if (flat >= 0).any() else np.array([1.0])
            focal = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
            self.footprint.append(float(np.median(focal * self.voxel / depth)))

    def carve(self, masks: dict) -> np.ndarray:
        """Occupancy (bool per voxel) from ``masks`` {camera name: mask or None}."""
        against = np.zeros(len(self.points), np.int16)
        voters = np.zeros(len(self.points), np.int16)
        for name, flat in zip(self.names, self.index):
            mask = masks.get(name)
            if mask is None:
                continue
            looked = flat >= 0
            voters += looked
            against += looked & ~self._lookup(flat, mask)
        # Out of a camera's view is no vote either way, but at least all cameras with a
        # mask but ``tolerance`` must see the voxel inside: otherwise a voxel only two
        # narrow views share would need only one of them.
        with_mask = int(sum(masks.get(n) is not None for n in self.names))
        needed = max(2, with_mask - self.tolerance)
        inside = voters - against
        occupied = (inside >= needed) & (against <= self.tolerance)
        agreed = occupied & (against == 0) & (voters >= with_mask)
        if not self.corroborate or not (occupied & ~agreed).any():
            return occupied
        # A voxel that not every view has inside (one disagrees, or cannot see it) is kept
        # only where every view that has it inside has it where the agreed hull does not
        # explain its mask: a part one view missed or cannot see is such a part in all the
        # others, while a bystander one view sees meets the other views' cones where they
        # hold the performer (explained), or a halo of theirs.
        unexplained = np.zeros(len(self.points), np.int16)
        for c, (name, flat) in enumerate(zip(self.names, self.index)):
            mask = masks.get(name)
            if mask is None:
                continue
            rest = (np.asarray(mask) > 0) & (self._grown(self.project(agreed, name), c) == 0)
            unexplained += self._lookup(flat, rest)
        return agreed | (occupied & (unexplained == inside))

    @staticmethod
    def _lookup(flat, image) -> np.ndarray:
        """Per voxel: whether ``image`` is nonzero where it projects (False out of view)."""
        looked = flat >= 0
        out = np.zeros(len(flat), bool)
        out[looked] = np.asarray(image).reshape(-1)[flat[looked]] > 0
        return out

    def _grown(self, projection, c: int, margin: float = 1.0):
        size = max(3, int(math.ceil(margin * self.footprint[c])) * 2 + 1)
        return cv2.dilate(projection, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))

    def project(self, occupied: np.ndarray, camera: str) -> np.ndarray:
        """uint8 0/255 mask of the occupied voxels as ``camera`` sees them."""
        c = self.names.index(camera)
        cam = self.cameras[c]
        flat = self.index[c][occupied]
        flat = flat[flat >= 0]
        out = np.zeros(cam.height * cam.width, np.uint8)
        out[flat] = 255
        out = out.reshape(cam.height, cam.width)
        size = max(3, int(math.ceil(self.footprint[c])) | 1)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        return cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel) | cv2.dilate(out, kernel)

    def consistent(self, masks: dict, margin: float = 1.0, fail_below: float = 0.5):
        """Each view's mask cut to the hull's projection, and the views that failed.

        ``margin`` (in voxel footprints) dilates the projection so the view keeps its own
        boundary. A view is failed when less than ``fail_below`` of its mask's area
        (none if the mask is empty) is supported by the hull where the hull projects and its
        mask covers less than ``fail_below`` of that projection (a view whose mask holds a
        bystander besides the performer is cut, not failed); a failed view gets
        the hull's projection instead, which is fatter than the true silhouette
        (the other views' cones) but puts the person in the right place.
        Returns ``({camera: mask or None}, {camera: detail})``.
        """
        occupied = self.carve(masks)
        out, failed = {}, {}
        for c, name in enumerate(self.names):
            mask = masks.get(name)
            if mask is None:
                out[name] = None
                continue
            hull = self.project(occupied, name)
            grown = self._grown(hull, c, margin)
            mask = (np.asarray(mask) > 0).astype(np.uint8) * 255
            kept = mask & grown
            area = np.count_nonzero(mask)
            hull_area = np.count_nonzero(hull)
            support = np.count_nonzero(kept) / area if area else 0.0
            # a bystander only this view sees can outweigh the performer in its mask; the
            # view has not failed as long as it covers where the others put the performer
            covered = np.count_nonzero(mask & hull) / hull_area if hull_area else 0.0
            if hull_area and support < fail_below and covered < fail_below:
                failed[name] = (
                    f"{100 * support:.0f}% of the silhouette agrees with the other views, "
                    f"which it covers {100 * covered:.0f}% of"
                )
                out[name] = hull
            else:
                out[name] = kept
        return out, failed
