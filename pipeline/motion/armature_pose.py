"""Acclaim skeletons as Blender-style armatures: rest frames and pose-bone channels.

Pure numpy, so the maths is testable without bpy; ``blender_addon/acclaim_blender.py`` only
moves these arrays in and out of Blender.

Why the formulas are what they are. Every ASF bone has rest world rotation identity, its
world rotation is G = G_parent·L (L = C·M·C⁻¹, ``kinematics.local_rotations``), and Blender
space is ASF space turned by the fixed A (ASF (x, y, z) → Blender (x, −z, y)). A Blender
bone with rest armature-space rotation B ends up with armature-space rotation
A·G·Aᵀ·B, and Blender composes it as parent_pose·B_parent⁻¹·B·basis; solving gives the
pose-bone rotation

    basis = B⁻¹·A·L·Aᵀ·B

for any choice of B. Bones are not connected, so a child's head rides on its parent's pose
matrix exactly as an ASF child starts at its parent's end. The root's pose location is in
its own rest coordinates: loc = B⁻¹·(A·p·scale − head_rest).

The roll of each bone (the X/Z axes around head→tail) is free; it is chosen so that the
bone's local axes coincide with the ASF joint axes C whenever the bone points along one of
them (true for the limbs of CMU skeletons). Then a rotation about a joint axis is a rotation
about a bone axis, which is what makes ASF limits expressible as Blender Limit Rotation
constraints (see :func:`limit_rotation_settings`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import matrix_to_quaternion, quaternion_to_matrix
from .acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton
from .kinematics import axis_matrix, forward_kinematics

# Columns are the images of ASF x, y, z: the mapping of Blender's BVH importer for Y-up data.
ASF_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# Blender drops bones whose head and tail coincide, so zero-length bones (the root, and any
# ASF bone with length 0) get a short stub along their direction. Metres before global_scale.
ZERO_LENGTH_TAIL = 0.01
_UP = np.array([0.0, 1.0, 0.0])  # ASF up: the stub direction of the root


@dataclass
class RestArmature:
    """Rest pose of an armature built from a skeleton, in armature space (Blender axes).

    Index 0 is the root; ``names`` is root-first topological like ``kinematics.Pose``.
    ``matrices`` are the bones' rest rotations B (columns: bone X, Y, Z axes); after building
    the armature they should be replaced by what Blender actually stored (float32, its own
    roll maths) so that poses are exact for that armature.
    """

    names: list[str]
    parents: list[str | None]
    heads: np.ndarray  # (J, 3)
    tails: np.ndarray  # (J, 3)
    matrices: np.ndarray  # (J, 3, 3)
    axes: np.ndarray  # (J, 3, 3) the ASF joint axis rotations C, in ASF space
    scale: float  # ASF length units → armature units (skeleton.scale × global_scale)

    def index(self, name: str) -> int:
        return self.names.index(name)


def rest_motion(skeleton: Skeleton) -> Motion:
    """One frame with every channel at zero and the root at its ASF position: the rest pose."""
    channels = {}
    for seg, dofs in skeleton.channel_layout().items():
        values = np.zeros((1, len(dofs)))
        if seg == "root":
            for i, d in enumerate(dofs):
                if d in TRANSLATION_DOFS:
                    values[0, i] = skeleton.root.position[TRANSLATION_DOFS.index(d)]
        channels[seg] = values
    return Motion(np.array([0]), channels)


def bone_rest_matrix(direction, axis) -> np.ndarray:
    """Rest rotation B (Blender axes) of a bone pointing along ASF ``direction``.

    Y is the bone direction (Blender's rule); X is the joint axis (column of ``axis``) most
    nearly perpendicular to it among the two not nearest the direction, made orthogonal to
    Y. When the direction lies along a joint axis the bone's axes are exactly the joint
    axes, permuted; when it is merely perpendicular to one, that one stays exact.
    """
    direction = np.asarray(direction, dtype=float)
    norm = np.linalg.norm(direction)
    direction = direction / norm if norm > 1e-12 else _UP
    local = axis.T @ direction
    k = int(np.argmax(np.abs(local)))
    first, second = (k + 1) % 3, (k + 2) % 3
    x_local = np.zeros(3)
    x_local[second if abs(local[second]) < abs(local[first]) - 1e-9 else first] = 1.0
    x_local -= (x_local @ local) * local
    x_local /= np.linalg.norm(x_local)
    y = ASF_TO_BLENDER @ direction
    x = ASF_TO_BLENDER @ axis @ x_local
    return np.column_stack([x, y, np.cross(x, y)])


def rest_armature(skeleton: Skeleton, global_scale: float = 1.0) -> RestArmature:
    """Heads, tails and rest rotations of the armature that represents ``skeleton``.

    Heads are bone starts and tails bone ends (metres × ``global_scale``); the root is a
    zero-length bone at the ASF root position.
    """
    scale = skeleton.scale * float(global_scale)
    pose = forward_kinematics(skeleton, rest_motion(skeleton), scale=scale)
    names = pose.names
    parents_of = skeleton.parents
    heads = pose.starts[0] @ ASF_TO_BLENDER.T
    tails = pose.ends[0] @ ASF_TO_BLENDER.T
    matrices = np.empty((len(names), 3, 3))
    axes = np.empty((len(names), 3, 3))
    stub = ZERO_LENGTH_TAIL * float(global_scale)
    for j, name in enumerate(names):
        axes[j] = axis_matrix(skeleton, name)
        direction = _UP if name == "root" else skeleton.bones[name].direction
        matrices[j] = bone_rest_matrix(direction, axes[j])
        if np.linalg.norm(tails[j] - heads[j]) < stub:
            tails[j] = heads[j] + matrices[j][:, 1] * stub
    parents = [None] + [parents_of[name] for name in names[1:]]
    return RestArmature(names, parents, heads, tails, matrices, axes, scale)


def continuous_quaternions(quaternions, axis: int = 0) -> np.ndarray:
    """Flip signs so consecutive quaternions along ``axis`` lie in the same hemisphere.

    q and −q are the same rotation, but Blender interpolates the four numbers, so a sign
    jump between keys would spin the bone the long way round.
    """
    q = np.moveaxis(np.array(quaternions, dtype=float), axis, 0)
    if len(q) > 1:
        flips = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
        signs = np.concatenate([np.ones((1,) + flips.shape[1:]), np.cumprod(flips, axis=0)])
        q = q * signs[..., None]
    return np.moveaxis(q, 0, axis)


def _to_bone(matrices, rotations):
    """B⁻¹·A·R·Aᵀ·B for rotations R (F, J, 3, 3) in ASF space."""
    ab = ASF_TO_BLENDER.T @ matrices  # Aᵀ·B, (J, 3, 3)
    return np.einsum("jki,fjkl,jlm->fjim", ab, rotations, ab)


def _from_bone(matrices, basis):
    """Inverse of :func:`_to_bone`: Aᵀ·B·basis·B⁻¹·A."""
    ab = ASF_TO_BLENDER.T @ matrices
    return np.einsum("jik,fjkl,jml->fjim", ab, basis, ab)


def pose_from_local(rest: RestArmature, local, root_position):
    """Pose-bone quaternions (F, J, 4; w x y z, hemisphere-continuous over frames) and root
    location (F, 3) for local rotations L (F, J, 3, 3) and root positions in ASF units."""
    basis = _to_bone(rest.matrices, np.asarray(local, dtype=float))
    quaternions = continuous_quaternions(matrix_to_quaternion(basis))
    world = np.asarray(root_position, dtype=float) @ ASF_TO_BLENDER.T * rest.scale
    root_location = (world - rest.heads[0]) @ rest.matrices[0]  # rows: B⁻¹·(…)
    return quaternions, root_location


def local_from_pose(rest: RestArmature, basis_rotations, root_location):
    """Local rotations L (F, J, 3, 3) and root positions (F, 3, ASF units) from pose-bone
    rotation matrices (F, J, 3, 3) and the root's pose location (F, 3)."""
    local = _from_bone(rest.matrices, np.asarray(basis_rotations, dtype=float))
    world = np.asarray(root_location, dtype=float) @ rest.matrices[0].T + rest.heads[0]
    return local, world @ ASF_TO_BLENDER / rest.scale


def local_from_quaternions(rest: RestArmature, quaternions, root_location):
    return local_from_pose(rest, quaternion_to_matrix(quaternions), root_location)


def bone_offsets(skeleton: Skeleton, motion: Motion, name: str) -> np.ndarray | None:
    """The tx/ty/tz channels of a bone as (F, 3) in its joint axes, or None if it has none."""
    dofs = skeleton.bones[name].dofs
    if not any(d in TRANSLATION_DOFS for d in dofs):
        return None
    values = np.asarray(motion.channels.get(name, np.zeros((motion.n_frames, len(dofs)))), float)
    out = np.zeros((motion.n_frames, 3))
    for i, d in enumerate(dofs):
        if d in TRANSLATION_DOFS:
            out[:, TRANSLATION_DOFS.index(d)] = values[:, i]
    return out


def location_from_offset(rest: RestArmature, j: int, local_j, offset) -> np.ndarray:
    """Pose location (F, 3) of bone ``j`` that moves its head by the ASF translation
    channels ``offset`` (F, 3, joint axes): start += G·C·t, i.e. loc = B⁻¹·A·L·C·t·scale."""
    moved = np.einsum("fik,fk->fi", local_j, offset @ rest.axes[j].T) * rest.scale
    return moved @ ASF_TO_BLENDER.T @ rest.matrices[j]


def offset_from_location(rest: RestArmature, j: int, local_j, location) -> np.ndarray:
    """Inverse of :func:`location_from_offset`."""
    moved = np.asarray(location, dtype=float) @ rest.matrices[j].T @ ASF_TO_BLENDER / rest.scale
    return np.einsum("fki,fk->fi", local_j, moved) @ rest.axes[j]


# --------------------------------------------------------------------------- limits

_LETTERS = "XYZ"


@dataclass
class LimitSettings:
    """Keyword values for a Blender Limit Rotation constraint in the bone's local space.

    ``misalignment`` is the largest angle (radians) between a joint axis the constraint
    acts on (limited or locked) and the bone axis standing in for it: 0 means exact.
    """

    euler_order: str
    use_limit: tuple[bool, bool, bool]
    minimum: tuple[float, float, float]
    maximum: tuple[float, float, float]
    misalignment: float

    def as_constraint_properties(self) -> dict:
        props = {"euler_order": self.euler_order, "owner_space": "LOCAL"}
        for n, axis in enumerate("xyz"):
            props[f"use_limit_{axis}"] = self.use_limit[n]
            props[f"min_{axis}"] = self.minimum[n]
            props[f"max_{axis}"] = self.maximum[n]
        return props


def limit_rotation_settings(skeleton: Skeleton, name: str, rest_matrix) -> LimitSettings:
    """Map a bone's ASF rotation DOFs and limits onto Blender Limit Rotation settings.

    The pose-bone rotation is K·M·Kᵀ with K = B⁻¹·A·C fixed, M the ASF channel rotation.
    Each ASF joint axis is sent to the bone axis K maps it nearest to (with its sign);
    when K is a signed permutation (bone along a joint axis) an ASF ``rx`` in ``(lo, hi)``
    is exactly a bone-axis Euler angle in ``(lo, hi)`` or ``(−hi, −lo)``, in the dof order.
    Otherwise the constraint acts about bone axes tilted by ``misalignment`` from the
    joint axes: an approximation. Axes without a rotation DOF are locked at 0; DOFs
    without limits are left free.
    """
    bone = skeleton.bones[name] if name != "root" else None
    dofs = skeleton.dofs(name)
    limits = bone.limits if bone is not None else []
    k = np.asarray(rest_matrix, dtype=float).T @ ASF_TO_BLENDER @ axis_matrix(skeleton, name)
    target = np.argmax(np.abs(k), axis=0)  # bone axis of each ASF joint axis
    if len(set(target.tolist())) < 3:  # ties in a badly tilted frame: fall back to identity
        target = np.arange(3)
    sign = np.sign(k[target, np.arange(3)])
    # Angle between each joint axis (as seen in bone axes, column of K) and its stand-in.
    tilt = np.arccos(np.clip(np.abs(k[target, np.arange(3)]), 0.0, 1.0))
    use = [True, True, True]
    lo, hi = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    order = []
    for i, dof in enumerate(dofs):
        if dof not in ROTATION_DOFS:
            continue
        asf_axis = ROTATION_DOFS.index(dof)
        b = int(target[asf_axis])
        order.append(_LETTERS[b])
        if limits:
            a, c = limits[i]
            a, c = (a, c) if sign[asf_axis] > 0 else (-c, -a)
            lo[b], hi[b] = max(a, -2 * np.pi), min(c, 2 * np.pi)
        else:
            use[b] = False
    order += [axis for axis in _LETTERS if axis not in order]
    # Locking all three axes means "no rotation" in any frame, so it is always exact.
    acting = [a for a in range(3) if use[int(target[a])]] if not all(lo[b] == hi[b] == 0.0 for b in range(3)) else []
    misalignment = float(max((tilt[a] for a in acting), default=0.0))
    return LimitSettings("".join(order), tuple(use), tuple(lo), tuple(hi), misalignment)
