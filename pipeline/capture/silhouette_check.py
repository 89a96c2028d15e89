"""How well a capture explains the footage, without ground truth: the posed actor's
silhouette against the segmented one.

The captured motion poses the actor, which is rasterised in every calibrated camera at the
working scale and compared with the mask segmented in that camera. The agreement is the
intersection over union (IoU), per frame and camera, and pooled over the take (summed
intersections over summed unions, per camera and over every camera), so a frame where the
person is small does not count as much as one where they fill the view.

A camera that has footage but that the model does not use is segmented from its own footage
only; its IoU then judges the capture from outside, as a held-out view. A view that the
capture used scores how well the pose was fitted to it, which a refined capture pushes up
by construction.
"""

from __future__ import annotations

import numpy as np

from ..core import asf_to_world
from ..render import RasterRenderer


class SilhouetteAgreement:
    """IoU of rendered and observed masks, per (frame, camera) and pooled per camera."""

    def __init__(self, camera_names):
        self.names = list(camera_names)
        self.intersection = dict.fromkeys(self.names, 0)
        self.union = dict.fromkeys(self.names, 0)
        self.per_frame: dict = {}

    def add(self, frame: int, camera: str, rendered, observed) -> float | None:
        """Record one view; returns its IoU, or None when there is no observed mask (or
        neither mask has a pixel, where IoU says nothing)."""
        if observed is None:
            return None
        a = np.asarray(rendered) > 0
        b = np.asarray(observed) > 0
        inter = int(np.count_nonzero(a & b))
        union = int(np.count_nonzero(a | b))
        if union == 0:
            return None
        self.intersection[camera] += inter
        self.union[camera] += union
        value = inter / union
        self.per_frame.setdefault(int(frame), {})[camera] = value
        return value

    def frame(self, frame: int, camera: str) -> float | None:
        return self.per_frame.get(int(frame), {}).get(camera)

    def summary(self) -> dict:
        """{camera: pooled IoU or None, ..., "overall": pooled over every camera}."""
        out = {n: (self.intersection[n] / self.union[n] if self.union[n] else None) for n in self.names}
        total = sum(self.union.values())
        out["overall"] = sum(self.intersection.values()) / total if total else None
        return out


def posed_world_vertices(actor, skeleton, motion, frame: int) -> np.ndarray:
    """World vertices (V, 3) of ``actor`` in frame index ``frame`` of ``motion`` (on
    ``skeleton``, root translation included)."""
    return asf_to_world(actor.pose_vertices(motion.select([frame]), skeleton)[0])


def judge_capture(actor, skeleton, motion, cameras, observed, on_frame=None) -> SilhouetteAgreement:
    """Render the captured ``motion`` (on ``skeleton``) in ``cameras`` and compare it with
    ``observed(frame_id, camera_name)``, a mask at that camera's size or None. ``on_frame
    (frame_id, {camera: rendered mask})`` sees every rendered frame (overlays)."""
    agreement = SilhouetteAgreement([c.name for c in cameras])
    renderer = RasterRenderer(cameras)
    for f, frame_id in enumerate(motion.frame_ids):
        rendered = renderer.render(posed_world_vertices(actor, skeleton, motion, f), actor.faces)
        for cam, mask in zip(renderer.cameras, rendered):
            agreement.add(int(frame_id), cam.name, mask, observed(int(frame_id), cam.name))
        if on_frame is not None:
            on_frame(int(frame_id), {cam.name: mask for cam, mask in zip(renderer.cameras, rendered)})
    return agreement
