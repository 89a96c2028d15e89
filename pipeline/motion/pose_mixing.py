"""Mix-and-match training poses: body parts of different motion frames put together.

A whole-body training set made of a few takes covers an unseen take badly (the nearest
training pose is 26° away on average over the bundled left-out takes) although each body
part on its own is covered better (19° when each part takes its own nearest training part;
docs/experiments/whole-body.md): a walk's legs appear in a dance, its arms in another. Uniform random
joint angles fill the gaps with unnatural poses. Mixing keeps every part natural: a new
pose takes its trunk (root orientation, spine, neck, head) from frame i, its left arm from
frame j, its right leg from frame k, … of the source motions, and is turned about the
vertical by a uniform angle so that the actor is seen from all sides.

Body parts come from the skeleton: each *limb* is the subtree below one limb root bone
(CMU names by default: the hip joints and the clavicles), the *trunk* is everything else,
the root included. The part-wise pose feature (:func:`pipeline.learn.part_estimator.part_features`) describes a limb by
its rotations relative to the bone it hangs from, so a limb taken from one frame and
attached to another frame's trunk keeps its feature.
"""

from __future__ import annotations

import math

import numpy as np

from ..core import PipelineError
from .acclaim import Motion, Skeleton
from .training_poses import PoseSet, offsets_for, turn_about_vertical

DEFAULT_LIMB_ROOTS = {
    "left_leg": "lhipjoint",
    "right_leg": "rhipjoint",
    "left_arm": "lclavicle",
    "right_arm": "rclavicle",
}
TRUNK = "trunk"


def body_parts(skeleton: Skeleton, limb_roots: dict[str, str] | None = None) -> dict[str, list[str]]:
    """Part name → bone names (``"root"`` included in the trunk), in topological order.

    Limb roots the skeleton lacks are skipped (their bones stay in the trunk); a skeleton
    with none of them has a single part, the trunk.
    """
    limb_roots = DEFAULT_LIMB_ROOTS if limb_roots is None else dict(limb_roots)
    order = ["root", *skeleton.topological_order()]
    parents = skeleton.parents
    owner: dict[str, str] = {}
    for name in order[1:]:
        part = next((p for p, bone in limb_roots.items() if bone == name), None)
        if part is None:
            part = owner.get(parents[name], TRUNK)
        owner[name] = part
    owner["root"] = TRUNK
    parts: dict[str, list[str]] = {TRUNK: []}
    for name in order:
        parts.setdefault(owner[name], []).append(name)
    return parts


def part_indices(names, parts: dict[str, list[str]]) -> dict[str, np.ndarray]:
    """Part name → indices into ``names`` (the bone order of a rotation array)."""
    index = {n: i for i, n in enumerate(names)}
    out = {}
    for part, bones in parts.items():
        missing = [b for b in bones if b not in index]
        if missing:
            raise PipelineError(f"body part {part!r}: bone {missing[0]!r} is not in the pose's bones")
        out[part] = np.array([index[b] for b in bones], dtype=int)
    covered = np.sort(np.concatenate(list(out.values())))
    if covered.size != len(names) or np.any(covered != np.arange(len(names))):
        raise PipelineError("the body parts must cover every bone exactly once")
    return out


def part_of_bones(names, parts: dict[str, list[str]]) -> np.ndarray:
    """(B,) index of each bone's part, in the order of ``parts``."""
    out = np.full(len(names), -1, dtype=int)
    for p, idx in enumerate(part_indices(names, parts).values()):
        out[idx] = p
    return out


# --------------------------------------------------------------------------- mixing


def choose_frames(n_source: int, n_parts: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, n_parts) source frame per new pose and part, uniformly and independently."""
    if n_source <= 0:
        raise PipelineError("mixing needs at least one source frame")
    if n <= 0:
        raise PipelineError("the number of mixed poses must be positive")
    return rng.integers(0, n_source, size=(n, n_parts))


def mix_rotations(rotations, part_index: dict[str, np.ndarray], frames: np.ndarray) -> np.ndarray:
    """Local rotations (F, B, 3, 3) → (n, B, 3, 3): part p of new pose q from frame frames[q, p]."""
    rotations = np.asarray(rotations)
    out = np.empty((frames.shape[0],) + rotations.shape[1:], dtype=rotations.dtype)
    for p, idx in enumerate(part_index.values()):
        out[:, idx] = rotations[frames[:, p]][:, idx]
    return out


def mix_motion(
    skeleton: Skeleton,
    motion: Motion,
    n: int,
    seed: int = 0,
    yaw: bool = True,
    parts: dict[str, list[str]] | None = None,
    first_id: int = 1,
) -> tuple[Motion, np.ndarray]:
    """``n`` mixed poses of ``motion``'s frames as channels of ``skeleton``.

    Each bone's channels (all of them: rotations, and a root's translation with the
    trunk) are copied from its part's chosen frame, so every part is exactly a pose that
    occurs in the source. ``yaw`` then turns each pose about the vertical by a uniform
    angle. Returns the motion and the (n, parts) chosen source rows.
    """
    parts = body_parts(skeleton) if parts is None else parts
    rng = np.random.default_rng(seed)
    frames = choose_frames(motion.n_frames, len(parts), n, rng)
    owner = {bone: p for p, bones in enumerate(parts.values()) for bone in bones}
    channels = {}
    for name, values in motion.channels.items():
        rows = frames[:, owner.get(name, 0)]
        channels[name] = np.asarray(values)[rows].copy()
    mixed = Motion(np.arange(first_id, first_id + n), channels)
    if yaw:
        mixed = turn_about_vertical(skeleton, mixed, rng.uniform(0, 2 * math.pi, n))
    return mixed, frames


def mix_pose_set(source, n: int, seed: int = 0, yaw: bool = True, parts=None, first_id: int = 1):
    """A :class:`.training_poses.PoseSet` of ``n`` mixed poses of a source pose set (its
    frames are the material; placement centre). Each pose's source names the frame of
    every part, e.g. ``"mix trunk=02_01.amc:17 left_arm=pirouette.amc:3 …"``."""
    parts = body_parts(source.skeleton) if parts is None else parts
    motion, frames = mix_motion(source.skeleton, source.motion, n, seed=seed, yaw=yaw, parts=parts, first_id=first_id)
    names = list(parts)
    sources = ["mix " + " ".join(f"{names[p]}={source.sources[r]}" for p, r in enumerate(row)) for row in frames]
    return PoseSet(source.skeleton, motion, offsets_for(source.skeleton, motion, "centre"), sources)


# --------------------------------------------------------------------------- part features
