"""How results are judged (docs/conventions.md): bone-axis error (the report's eq. 33) and MPJPE."""

from __future__ import annotations

import numpy as np

from ..core import PipelineError, angle_between
from .acclaim import Motion, Skeleton
from .kinematics import Pose, forward_kinematics

MAJOR_BONES = (
    "lfemur",
    "ltibia",
    "lfoot",
    "rfemur",
    "rtibia",
    "rfoot",
    "lowerback",
    "upperback",
    "thorax",
    "lowerneck",
    "upperneck",
    "head",
    "lclavicle",
    "lhumerus",
    "lradius",
    "rclavicle",
    "rhumerus",
    "rradius",
)
ALIGN_MODES = ("none", "intersect", "index")


def align_frames(truth: Motion, estimate: Motion, mode: str = "none") -> tuple[np.ndarray, np.ndarray]:
    """Row indices into ``truth`` and ``estimate`` of the frames that are compared.

    ``none``: both must hold exactly the same frame numbers; ``intersect``: the frame
    numbers they share; ``index``: position by position, over the shorter of the two.
    """
    if mode == "index":
        n = min(truth.n_frames, estimate.n_frames)
        return np.arange(n), np.arange(n)
    common, ti, ei = np.intersect1d(truth.frame_ids, estimate.frame_ids, return_indices=True)
    if mode == "intersect":
        if common.size == 0:
            raise PipelineError("the two motions share no frame number")
        return ti, ei
    if mode != "none":
        raise PipelineError(f"unknown --align mode {mode!r}; choose one of {', '.join(ALIGN_MODES)}")
    if truth.n_frames != estimate.n_frames or common.size != truth.n_frames:
        only_t = np.setdiff1d(truth.frame_ids, estimate.frame_ids)
        only_e = np.setdiff1d(estimate.frame_ids, truth.frame_ids)
        raise PipelineError(
            f"frame numbers differ: truth has {truth.n_frames} frames, estimate "
            f"{estimate.n_frames}; {only_t.size} only in truth (first {only_t[:3].tolist()}), "
            f"{only_e.size} only in estimate (first {only_e[:3].tolist()}); "
            "use --align intersect or --align index"
        )
    return ti, ei


def pose_errors(truth: Pose, estimate: Pose, bones) -> dict:
    """Per-frame, per-bone angle (degrees) and root-relative end-point distance (mm)."""
    idx_t = [truth.index(b) for b in bones]
    idx_e = [estimate.index(b) for b in bones]
    dir_t = truth.directions()[:, idx_t]
    dir_e = estimate.directions()[:, idx_e]
    angle = np.degrees(angle_between(dir_t, dir_e))
    end_t = truth.ends[:, idx_t] - truth.starts[:, :1]
    end_e = estimate.ends[:, idx_e] - estimate.starts[:, :1]
    dist = np.linalg.norm(end_t - end_e, axis=-1) * 1000.0
    return {"angle_deg": angle, "distance_mm": dist}


def evaluate_motions(
    skeleton: Skeleton,
    truth: Motion,
    estimate: Motion,
    bones=None,
    align: str = "none",
    estimate_skeleton: Skeleton | None = None,
) -> dict:
    """The JSON report of ``pipeline evaluate``."""
    bones = list(bones) if bones else list(MAJOR_BONES)
    est_skel = estimate_skeleton or skeleton
    for skel, what in ((skeleton, "truth"), (est_skel, "estimate")):
        missing = [b for b in bones if b not in skel.bones]
        if missing:
            raise PipelineError(
                f"{what} skeleton has no bone {missing[0]!r} ({len(missing)} of the evaluated bones missing)"
            )
    ti, ei = align_frames(truth, estimate, align)
    pose_t = forward_kinematics(skeleton, truth.select(ti))
    pose_e = forward_kinematics(est_skel, estimate.select(ei))
    err = pose_errors(pose_t, pose_e, bones)
    per_bone = {
        bone: {
            "bone_axis_deg": float(err["angle_deg"][:, i].mean()),
            "mpjpe_mm": float(err["distance_mm"][:, i].mean()),
            "max_bone_axis_deg": float(err["angle_deg"][:, i].max()),
        }
        for i, bone in enumerate(bones)
    }
    per_frame_angle = err["angle_deg"].mean(axis=1)
    return {
        "bone_axis_deg": float(err["angle_deg"].mean()),
        "mpjpe_mm": float(err["distance_mm"].mean()),
        "median_bone_axis_deg": float(np.median(per_frame_angle)),
        "p90_bone_axis_deg": float(np.percentile(per_frame_angle, 90)),
        "frames": int(len(ti)),
        "bones": bones,
        "per_bone": per_bone,
    }
