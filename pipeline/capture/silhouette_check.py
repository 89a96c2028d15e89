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

import cv2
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


def posed_world_vertices(actor, skeleton, motion, batch: int = 32):
    """World vertices (V, 3) of ``actor`` posed by each frame of ``motion`` (on ``skeleton``,
    root translation included), skinned ``batch`` frames at a time."""
    for start in range(0, motion.n_frames, batch):
        rows = list(range(start, min(start + batch, motion.n_frames)))
        yield from asf_to_world(actor.pose_vertices(motion.select(rows), skeleton))


def judge_capture(actor, skeleton, motion, cameras, observed, on_frame=None) -> SilhouetteAgreement:
    """Render the captured ``motion`` (on ``skeleton``) in ``cameras`` and compare it with
    ``observed(frame_id, camera_name)``, a mask at that camera's size or None. ``on_frame
    (frame_id, {camera: rendered mask})`` sees every rendered frame (overlays)."""
    agreement = SilhouetteAgreement([c.name for c in cameras])
    renderer = RasterRenderer(cameras)
    posed = posed_world_vertices(actor, skeleton, motion)
    for frame_id, vertices in zip(motion.frame_ids, posed):
        rendered = renderer.render(vertices, actor.faces)
        for cam, mask in zip(renderer.cameras, rendered):
            agreement.add(int(frame_id), cam.name, mask, observed(int(frame_id), cam.name))
        if on_frame is not None:
            on_frame(int(frame_id), {cam.name: mask for cam, mask in zip(renderer.cameras, rendered)})
    return agreement


def pick_frames(frame_ids, count: int = 4) -> list[int]:
    """``count`` frame numbers spread evenly over a take (all of them if it is shorter)."""
    frame_ids = list(frame_ids)
    if len(frame_ids) <= count:
        return [int(f) for f in frame_ids]
    return [int(frame_ids[i]) for i in np.linspace(0, len(frame_ids) - 1, count).round().astype(int)]


OUTLINE_BGR = (0, 220, 255)  # the posed model's outline: yellow
SKELETON_BGR = (40, 40, 230)  # its bones: red


def overlay_view(image, camera, rendered, starts, ends, label: str = "") -> np.ndarray:
    """One camera's frame (BGR, or a mask) with the posed model's outline (the contour of its
    ``rendered`` silhouette), its skeleton (world bone ``starts``/``ends``, (J, 3)) and a
    label drawn over it, at the camera's size."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    out = np.ascontiguousarray(image.copy())
    width = max(1, int(round(out.shape[0] / 400)))
    contours, _ = cv2.findContours((np.asarray(rendered) > 0).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, OUTLINE_BGR, width, cv2.LINE_AA)
    a, b = camera.project(starts), camera.project(ends)
    for p, q in zip(a, b):
        if np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and np.all(np.abs(np.r_[p, q]) < 1e5):
            cv2.line(out, tuple(int(v) for v in p), tuple(int(v) for v in q), SKELETON_BGR, width + 1, cv2.LINE_AA)
    if label:
        scale = out.shape[0] / 600
        cv2.putText(out, label, (5, int(22 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (0, 0, 0), 3)
        cv2.putText(out, label, (5, int(22 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (255, 255, 255), 1)
    return out
