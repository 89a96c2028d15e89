"""Forward kinematics of Acclaim skeletons, and the pose ↔ channel conversions built on it.

World rotation of a bone: G = G_parent · C · M · C⁻¹ with C the bone's ``axis`` rotation
and M its channel rotation (docs/conventions.md). A bone starts at its parent's end and ends
``length`` along G·direction. Positions are metres in ASF axes (Y up); all arrays are
vectorised over frames, so a 2,000-frame take costs one numpy pass per bone.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..core import euler_to_matrix, matrix_to_euler
from .acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton


@dataclass
class Pose:
    """FK result. Index 0 is the root; ``names[j]``'s parent is ``names[parents[j]]``."""

    names: list[str]
    parents: np.ndarray  # (J,), -1 for the root
    frame_ids: np.ndarray  # (F,)
    rotations: np.ndarray  # (F, J, 3, 3) world rotations G
    starts: np.ndarray  # (F, J, 3) metres
    ends: np.ndarray  # (F, J, 3) metres

    def index(self, name: str) -> int:
        return self.names.index(name)

    def directions(self) -> np.ndarray:
        """Unit world direction of every bone (zero for zero-length bones and the root)."""
        vec = self.ends - self.starts
        norm = np.linalg.norm(vec, axis=-1, keepdims=True)
        return np.divide(vec, norm, out=np.zeros_like(vec), where=norm > 1e-12)


def axis_matrix(skeleton: Skeleton, name: str) -> np.ndarray:
    if name == "root":
        return _axis(tuple(np.asarray(skeleton.root.orientation, dtype=float)), skeleton.root.axis_order).copy()
    bone = skeleton.bones[name]
    return _axis(tuple(np.asarray(bone.axis, dtype=float)), bone.axis_order).copy()


@lru_cache(maxsize=4096)
def _axis(angles: tuple, order: str) -> np.ndarray:
    # keyed by the values, not the skeleton (which may change): FK asks for every bone's
    # axis on every call, and a refined frame calls it hundreds of times
    return euler_to_matrix(np.array(angles), order)


def _channel_rotation(dofs, values) -> np.ndarray:
    rot_idx = [i for i, d in enumerate(dofs) if d in ROTATION_DOFS]
    order = "".join(dofs[i][1].upper() for i in rot_idx)
    if not order:
        return np.broadcast_to(np.eye(3), values.shape[:-1] + (3, 3))
    return euler_to_matrix(values[..., rot_idx], order)


def _channel_vector(dofs, values, names=TRANSLATION_DOFS) -> np.ndarray:
    out = np.zeros(values.shape[:-1] + (3,))
    for i, d in enumerate(dofs):
        if d in names:
            out[..., names.index(d)] = values[..., i]
    return out


def _channels(motion: Motion, name: str, dofs, n_frames) -> np.ndarray:
    values = motion.channels.get(name)
    if values is None:
        return np.zeros((n_frames, len(dofs)))
    return np.asarray(values, dtype=float)


def _constant(values) -> bool:
    """Whether every frame of (F, …) ``values`` is the first (of several)."""
    return len(values) > 1 and bool(np.all(values == values[:1]))


def local_rotations(skeleton: Skeleton, motion: Motion) -> tuple[list[str], np.ndarray]:
    """Per-segment channel rotations L = C·M·C⁻¹ in the parent's frame, (F, J, 3, 3)."""
    names, out, _ = _local_rotations(skeleton, motion)
    return names, out


def _local_rotations(skeleton: Skeleton, motion: Motion):
    """:func:`local_rotations` and, per segment, whether its channels are the same in every
    frame: such a segment is computed once (candidates of one limb leave the rest alike)."""
    names = ["root", *skeleton.topological_order()]
    n = motion.n_frames
    out = np.empty((n, len(names), 3, 3))
    constant = np.zeros(len(names), dtype=bool)
    for j, name in enumerate(names):
        dofs = skeleton.dofs(name)
        c = axis_matrix(skeleton, name)
        values = _channels(motion, name, dofs, n)
        constant[j] = _constant(values)
        m = _channel_rotation(dofs, values[:1] if constant[j] else values)
        out[:, j] = c @ m @ c.T
    return names, out, constant


def root_translation(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Root position per frame in ASF units: AMC translation where given, ASF position elsewhere."""
    n = motion.n_frames
    dofs = skeleton.root.order
    values = _channels(motion, "root", dofs, n)
    position = np.broadcast_to(skeleton.root.position, (n, 3)).copy()
    for i, d in enumerate(dofs):
        if d in TRANSLATION_DOFS:
            position[:, TRANSLATION_DOFS.index(d)] = values[:, i]
    return position


def forward_kinematics(skeleton: Skeleton, motion: Motion, scale: float | None = None) -> Pose:
    """World rotations and joint positions of every bone in every frame.

    ``scale`` converts ASF lengths to output units; the default is metres.
    """
    scale = skeleton.scale if scale is None else scale
    names, local, constant = _local_rotations(skeleton, motion)
    n, count = motion.n_frames, len(names)
    index = {name: j for j, name in enumerate(names)}
    parents_of = skeleton.parents
    parents = np.array([-1] + [index[parents_of[name]] for name in names[1:]])
    rotations = np.empty((n, count, 3, 3))
    starts = np.empty((n, count, 3))
    ends = np.empty((n, count, 3))
    rotations[:, 0] = local[:, 0]
    starts[:, 0] = ends[:, 0] = root_translation(skeleton, motion) * scale
    # a bone whose chain up to the root is alike in every frame is posed once, for frame 0
    alike = np.zeros(count, dtype=bool)
    alike[0] = constant[0] and _constant(starts[:, 0])
    for j in range(1, count):
        name = names[j]
        bone = skeleton.bones[name]
        p = parents[j]
        values = _channels(motion, name, bone.dofs, n)
        alike[j] = alike[p] and constant[j] and (values.shape[1] == 0 or _constant(values))
        if alike[j]:
            g = rotations[:1, p] @ local[:1, j]
            rotations[:, j] = g
            start = ends[:1, p]
            length = bone.length + (values[:1, bone.dofs.index("l")][:, None] if "l" in bone.dofs else 0.0)
            if any(d in TRANSLATION_DOFS for d in bone.dofs):
                offset = _channel_vector(bone.dofs, values[:1]) @ axis_matrix(skeleton, name).T
                start = start + np.einsum("fij,fj->fi", g, offset) * scale
            starts[:, j] = start
            ends[:, j] = start + (g @ bone.direction) * length * scale
            continue
        g = rotations[:, p] @ local[:, j]
        rotations[:, j] = g
        start = ends[:, p]
        if any(d in TRANSLATION_DOFS for d in bone.dofs):
            offset = _channel_vector(bone.dofs, values) @ axis_matrix(skeleton, name).T
            start = start + np.einsum("fij,fj->fi", g, offset) * scale
        length = bone.length
        if "l" in bone.dofs:
            length = length + values[:, bone.dofs.index("l")][:, None]
        starts[:, j] = start
        ends[:, j] = start + (g @ bone.direction) * length * scale
    return Pose(names, parents, motion.frame_ids.copy(), rotations, starts, ends)


def motion_from_local_rotations(
    skeleton: Skeleton,
    names,
    local: np.ndarray,
    root_position: np.ndarray,
    frame_ids,
    extra_channels: dict[str, np.ndarray] | None = None,
) -> Motion:
    """Channels that reproduce the given local rotations L (F, J, 3, 3) as closely as each
    bone's DOFs allow (a hinge keeps only its own axis). ``root_position`` is (F, 3) in
    ASF units. Angles are unwrapped over frames so curves stay continuous."""
    local = np.asarray(local, dtype=float)
    root_position = np.asarray(root_position, dtype=float)
    channels: dict[str, np.ndarray] = {}
    n = local.shape[0]
    for j, name in enumerate(names):
        dofs = skeleton.dofs(name)
        values = np.zeros((n, len(dofs)))
        c = axis_matrix(skeleton, name)
        rot_idx = [i for i, d in enumerate(dofs) if d in ROTATION_DOFS]
        if rot_idx:
            order = "".join(dofs[i][1].upper() for i in rot_idx)
            m = c.T @ local[:, j] @ c
            angles = matrix_to_euler(m, order)
            values[:, rot_idx] = np.unwrap(angles, axis=0) if n > 1 else angles
        if name == "root":
            for i, d in enumerate(dofs):
                if d in TRANSLATION_DOFS:
                    values[:, i] = root_position[:, TRANSLATION_DOFS.index(d)]
        elif extra_channels and name in extra_channels:
            for i, d in enumerate(dofs):
                if d not in ROTATION_DOFS:
                    values[:, i] = extra_channels[name][:, i]
        channels[name] = values
    return Motion(np.asarray(frame_ids, dtype=int).copy(), channels)


def retarget(source: Skeleton, motion: Motion, target: Skeleton) -> Motion:
    """Carry a motion onto another skeleton by bone name.

    Each bone keeps its parent-relative rotation (L = C·M·C⁻¹), so skeletons whose bone
    axes differ still get the same pose; bones the source lacks stay at rest. The root
    translation keeps its metres.
    """
    names_src, local_src = local_rotations(source, motion)
    names_tgt = ["root", *target.topological_order()]
    src_index = {name: j for j, name in enumerate(names_src)}
    n = motion.n_frames
    local = np.broadcast_to(np.eye(3), (n, len(names_tgt), 3, 3)).copy()
    for j, name in enumerate(names_tgt):
        if name in src_index:
            local[:, j] = local_src[:, src_index[name]]
    root = root_translation(source, motion) * (source.scale / target.scale)
    return motion_from_local_rotations(target, names_tgt, local, root, motion.frame_ids)
