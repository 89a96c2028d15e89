"""BVH export of Acclaim motions.

Joints carry the ASF bone names; a joint's origin is its bone's start, so a joint's OFFSET
is its parent bone's rest vector, and a leaf bone's end becomes an End Site. Every ASF bone
rests with identity world rotation, so the BVH rest pose is the ASF rest pose and each
joint's BVH rotation is the bone's parent-relative rotation L = C·M·C⁻¹. Y stays up.
"""

from __future__ import annotations

import numpy as np

from ..core import atomic_write, matrix_to_euler
from .acclaim import INCH, Motion, Skeleton
from .kinematics import local_rotations, root_translation

SCALES = ("metres", "inches", "asf")
# "Zrotation Yrotation Xrotation" composes as Rz·Ry·Rx, which is our Euler order "XYZ".
_CHANNELS_ROT = "Zrotation Yrotation Xrotation"


def unit_scale(skeleton: Skeleton, scale: str) -> float:
    if scale == "metres":
        return skeleton.scale
    if scale == "inches":
        return skeleton.scale / INCH
    if scale == "asf":
        return 1.0
    raise ValueError(f"unknown scale {scale!r}; choose one of {', '.join(SCALES)}")


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def format_bvh(skeleton: Skeleton, motion: Motion, fps: float = 120.0, scale: str = "metres") -> str:
    if fps <= 0:
        raise ValueError("fps must be positive")
    k = unit_scale(skeleton, scale)
    names, local = local_rotations(skeleton, motion)
    index = {name: j for j, name in enumerate(names)}
    children = skeleton.children

    def rest_vector(name):
        if name == "root":
            return np.zeros(3)
        bone = skeleton.bones[name]
        return bone.direction * bone.length * k

    lines = ["HIERARCHY"]
    joint_order: list[str] = []

    def write_joint(name, parent, depth):
        pad = "  " * depth
        keyword = "ROOT" if parent is None else "JOINT"
        lines.append(f"{pad}{keyword} {name}")
        lines.append(f"{pad}{{")
        offset = skeleton.root.position * k if parent is None else rest_vector(parent)
        if parent is None:
            offset = np.zeros(3)
        lines.append(f"{pad}  OFFSET " + " ".join(_fmt(v) for v in offset))
        if parent is None:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {_CHANNELS_ROT}")
        else:
            lines.append(f"{pad}  CHANNELS 3 {_CHANNELS_ROT}")
        joint_order.append(name)
        kids = children.get(name, [])
        for kid in kids:
            write_joint(kid, name, depth + 1)
        if not kids and name != "root":
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET " + " ".join(_fmt(v) for v in rest_vector(name)))
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    write_joint("root", None, 0)
    lines += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {1.0 / fps:.8f}"]

    columns = [root_translation(skeleton, motion) * k]
    for name in joint_order:
        angles = matrix_to_euler(local[:, index[name]], "XYZ")
        if motion.n_frames > 1:
            angles = np.unwrap(angles, axis=0)
        columns.append(np.degrees(angles[:, ::-1]))  # Z Y X to match the channel list
    table = np.concatenate(columns, axis=1)
    lines.extend(" ".join(_fmt(v) for v in row) for row in table)
    lines.append("")
    return "\n".join(lines)


def write_bvh(skeleton: Skeleton, motion: Motion, path, fps: float = 120.0, scale: str = "metres") -> None:
    text = format_bvh(skeleton, motion, fps=fps, scale=scale)
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)
