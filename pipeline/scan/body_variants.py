"""Actors for the skeleton-fit tests and bench, including one the fitter has never seen.

``unseen_actor`` deforms a bundled MakeHuman mesh the way a different person and a
different scanner would differ: arms raised into a T-pose by a simple skinning of its
own (rotation about the true shoulder, blended over the shoulder), longer legs, a
non-uniform scale, Z-up axes and another facing direction. The ground-truth joints go
through exactly the same maps, so the fitter's errors stay measurable.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .pointcloud import read_mesh

ASSETS = Path(__file__).resolve().parents[2] / "assets"
# fitter landmark → MakeHuman helper joint
GROUND_TRUTH_NAMES = {
    "lhip": "l-upper-leg",
    "lknee": "l-knee",
    "lankle": "l-ankle",
    "lshoulder": "l-shoulder",
    "lelbow": "l-elbow",
    "lwrist": "l-hand",
    "rhip": "r-upper-leg",
    "rknee": "r-knee",
    "rankle": "r-ankle",
    "rshoulder": "r-shoulder",
    "relbow": "r-elbow",
    "rwrist": "r-hand",
    "neck": "neck",
    "head": "head",
}


def load_actor_mesh(name: str):
    vertices, faces = read_mesh(ASSETS / "actors" / f"{name}.obj")
    with open(ASSETS / "actors" / f"{name}_joints.json", encoding="utf-8") as handle:
        joints = {k: np.asarray(v, float) for k, v in json.load(handle)["joints"].items()}
    return vertices, faces, joints


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _segment_distance(points, a, b):
    ab = b - a
    t = np.clip((points - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _arm_membership(points, joints, side):
    """True for points nearer to this arm's bones than to the trunk, legs, head or the
    other arm (a nearest-bone segmentation on the true joints)."""
    j = joints
    segments = {
        "trunk": [("pelvis", "neck"), ("neck", "head")],
        "legs": [(f"{s}-upper-leg", f"{s}-knee") for s in "lr"] + [(f"{s}-knee", f"{s}-ankle") for s in "lr"],
        "l": [("l-shoulder", "l-elbow"), ("l-elbow", "l-hand"), ("l-hand", "l-hand-3")],
        "r": [("r-shoulder", "r-elbow"), ("r-elbow", "r-hand"), ("r-hand", "r-hand-3")],
    }
    dist = {
        group: np.min([_segment_distance(points, j[a], j[b]) for a, b in segs], axis=0)
        for group, segs in segments.items()
    }
    others = np.min([d for g, d in dist.items() if g != side], axis=0)
    return dist[side] < others


def raise_arms(points, joints_src, lift_deg=45.0, member=None):
    """Rotate each arm up about its shoulder (towards a T-pose), blending the rotation
    over the shoulder so the mesh stays connected."""
    out = points.copy()
    for side, sign in (("l", 1.0), ("r", -1.0)):
        shoulder = joints_src[f"{side}-shoulder"]
        elbow = joints_src[f"{side}-elbow"]
        arm = elbow - shoulder
        arm /= np.linalg.norm(arm)
        mine = _arm_membership(points, joints_src, side) if member is None else member[side]
        # Blend from 4 cm inside the shoulder to 6 cm outside it, along the arm.
        along = (points - shoulder) @ arm
        w = _smoothstep((along + 0.04) / 0.10) * mine
        axis = np.array([0.0, 0.0, 1.0]) * sign  # raising the left arm is +Z rotation
        levels = np.round(w, 3)
        for k in np.unique(levels):
            if k <= 0:
                continue
            m = levels == k
            r = _rotation(axis, np.radians(lift_deg) * k)
            out[m] = (points[m] - shoulder) @ r.T + shoulder
    return out


def lengthen_legs(points, pivot_y, factor):
    """Stretch everything below ``pivot_y`` vertically about it (longer thighs and shins;
    the pelvis above stays as it was)."""
    out = points.copy()
    low = out[:, 1] < pivot_y
    out[low, 1] = pivot_y + factor * (out[low, 1] - pivot_y)
    return out


def unseen_actor(name="female", lift_deg=45.0, leg_factor=1.12, scale=(1.08, 0.97, 0.92), yaw_deg=35.0, z_up=True):
    """(vertices, faces, ground-truth joints) of a deformed bundled actor, in a Z-up frame
    facing away from every axis when ``z_up`` (yaw about the vertical)."""
    vertices, faces, joints = load_actor_mesh(name)
    names = list(joints)
    jpts = np.array([joints[k] for k in names])
    hip_y = 0.5 * (joints["l-upper-leg"][1] + joints["r-upper-leg"][1])
    knee_y = 0.5 * (joints["l-knee"][1] + joints["r-knee"][1])
    pivot_y = hip_y - 0.35 * (hip_y - knee_y)  # just below the crotch

    yaw = _rotation([0, 1, 0], np.radians(yaw_deg))
    to_z_up = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # ASF → Blender axes

    def deform(p, member=None):
        p = raise_arms(p, joints, lift_deg, member)
        p = lengthen_legs(p, pivot_y, leg_factor) * np.asarray(scale)
        p = p @ yaw.T
        return p @ to_z_up.T if z_up else p

    new_vertices = deform(vertices)
    # Joints of an arm move with it; the shoulder itself and the trunk stay.
    fixed = np.array([k.split("-", 1)[-1] in ("shoulder", "clavicle", "scapula") for k in names])
    member = {side: _arm_membership(jpts, joints, side) & ~fixed for side in "lr"}
    new_joints = deform(jpts, member)
    return new_vertices, faces, dict(zip(names, new_joints))


def joint_errors(fitter, truth) -> dict:
    """Distance (m) between fitted landmarks and ground truth, in the fitter's frame."""
    out = {}
    for ours, theirs in GROUND_TRUTH_NAMES.items():
        gt = fitter.frame_.to_canonical(np.asarray(truth[theirs])[None])[0]
        out[ours] = float(np.linalg.norm(fitter.joints_[ours] - gt))
    return out
