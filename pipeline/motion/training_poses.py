"""Training poses for the renderer: frames of motion files and poses sampled within limits.

A :class:`PoseSet` holds motion channels for the actor's skeleton (the exact pose of each
frame, root translation included, ASF units) and, per frame, the world offset that places
it in front of the cameras. World = ``asf_to_world(FK root position in metres) + offset``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import PipelineError, asf_to_world, axis_rotation
from .acclaim import ROTATION_DOFS, Motion, Skeleton, load_motion
from .kinematics import local_rotations, motion_from_local_rotations, retarget, root_translation

PLACEMENTS = ("centre", "motion")


@dataclass
class PoseSet:
    skeleton: Skeleton
    motion: Motion  # channels for ``skeleton``; frame ids are the dataset's frame ids
    offsets: np.ndarray  # (F, 3) world metres added after the fixed ASF → world mapping
    sources: list[str]  # per frame: where the pose came from ("02_01.amc:17", "synthetic")

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames


def parse_frame_range(text: str | None, n_frames: int, frame_ids=None) -> np.ndarray:
    """Row indices for ``START:STOP:STEP`` in AMC frame numbers (STOP inclusive, any part
    may be empty); ``None`` selects everything."""
    frame_ids = np.arange(1, n_frames + 1) if frame_ids is None else np.asarray(frame_ids)
    if not text:
        return np.arange(n_frames)
    parts = text.split(":")
    if len(parts) > 3:
        raise PipelineError(f"--frames {text!r}: expected START:STOP:STEP")
    try:
        values = [int(p) if p.strip() else None for p in parts] + [None] * (3 - len(parts))
    except ValueError:
        raise PipelineError(f"--frames {text!r}: START, STOP and STEP must be whole numbers") from None
    start, stop, step = values
    if len(parts) == 1:
        stop = start
    step = 1 if step is None else step
    if step <= 0:
        raise PipelineError(f"--frames {text!r}: STEP must be positive")
    lo = frame_ids.min() if start is None else start
    hi = frame_ids.max() if stop is None else stop
    sel = np.nonzero((frame_ids >= lo) & (frame_ids <= hi) & ((frame_ids - lo) % step == 0))[0]
    if sel.size == 0:
        raise PipelineError(
            f"--frames {text!r} selects no frame (the take has frames {int(frame_ids.min())}..{int(frame_ids.max())})"
        )
    return sel


def offsets_for(skeleton: Skeleton, motion: Motion, placement: str) -> np.ndarray:
    if placement not in PLACEMENTS:
        raise PipelineError(f"unknown placement {placement!r}; choose {' or '.join(PLACEMENTS)}")
    world_root = asf_to_world(root_translation(skeleton, motion) * skeleton.scale)
    offsets = np.zeros_like(world_root)
    if placement == "centre":
        offsets[:, :2] = -world_root[:, :2]
    return offsets


def _concat(skeleton: Skeleton, motions: list[Motion]) -> Motion:
    channels = {name: np.concatenate([m.channels[name] for m in motions], axis=0) for name in motions[0].channels}
    frame_ids = np.concatenate([m.frame_ids for m in motions])
    return Motion(frame_ids, channels)


def poses_from_motions(
    actor: Skeleton, amc_paths, asf_paths=None, frames: str | None = None, placement: str = "centre", first_id: int = 1
) -> PoseSet:
    """Frames of AMC takes, each read with its own ASF and retargeted onto ``actor``.

    Dataset frame ids run from ``first_id`` consecutively across takes (the takes' own
    frame numbers are kept in ``sources``).
    """
    amc_paths = [Path(p) for p in amc_paths]
    if asf_paths and len(asf_paths) not in (1, len(amc_paths)):
        raise PipelineError("give one --motion-asf for all motions or one per motion")
    motions, sources, offsets = [], [], []
    for i, amc in enumerate(amc_paths):
        asf = None
        if asf_paths:
            asf = asf_paths[0] if len(asf_paths) == 1 else asf_paths[i]
        skel, motion = load_motion(amc, asf)
        rows = parse_frame_range(frames, motion.n_frames, motion.frame_ids)
        motion = motion.select(rows)
        moved = retarget(skel, motion, actor)
        sources += [f"{amc.name}:{int(f)}" for f in motion.frame_ids]
        offsets.append(offsets_for(actor, moved, placement))
        motions.append(moved)
    motion = _concat(actor, motions)
    motion.frame_ids = np.arange(first_id, first_id + motion.n_frames)
    return PoseSet(actor, motion, np.concatenate(offsets), sources)


def bind_channels(actor: Skeleton, bind: Motion | None, n: int) -> dict[str, np.ndarray]:
    layout = actor.channel_layout()
    out = {}
    for name, dofs in layout.items():
        if bind is not None and name in bind.channels:
            out[name] = np.repeat(bind.channels[name][:1], n, axis=0).astype(float)
        else:
            out[name] = np.zeros((n, len(dofs)))
    return out


def sample_synthetic_poses(
    actor: Skeleton,
    n: int,
    bind: Motion | None = None,
    joints=None,
    yaw: bool = True,
    seed: int = 0,
    first_id: int = 1,
    default_limit_deg: float = 60.0,
) -> PoseSet:
    """Poses sampled uniformly within each bone's ASF DOF limits (the report's E_syn).

    ``joints`` restricts sampling to those bones (the report's single-shoulder experiment
    is ``["lhumerus"]``), the rest held at the bind pose. Bones without limits use
    ±``default_limit_deg``. ``yaw`` turns the whole body about the vertical so that the
    actor is seen from all sides. The root stays at the bind position (placement centre).
    """
    if n <= 0:
        raise PipelineError("the number of synthetic poses must be positive")
    rng = np.random.default_rng(seed)
    channels = bind_channels(actor, bind, n)
    names = list(actor.bones) if joints is None else list(joints)
    for name in names:
        if name not in actor.bones:
            raise PipelineError(f"--joints: the actor skeleton has no bone {name!r}")
        bone = actor.bones[name]
        for i, dof in enumerate(bone.dofs):
            if dof not in ROTATION_DOFS:
                continue
            if bone.limits:
                lo, hi = bone.limits[i]
            else:
                lo, hi = -math.radians(default_limit_deg), math.radians(default_limit_deg)
            lo, hi = max(lo, -math.pi), min(hi, math.pi)
            channels[name][:, i] = rng.uniform(lo, hi, n)
    motion = Motion(np.arange(first_id, first_id + n), channels)
    if yaw:
        motion = turn_about_vertical(actor, motion, rng.uniform(0, 2 * math.pi, n))
    offsets = offsets_for(actor, motion, "centre")
    return PoseSet(actor, motion, offsets, ["synthetic"] * n)


def turn_about_vertical(skeleton: Skeleton, motion: Motion, angles) -> Motion:
    """The same poses turned by ``angles`` (radians) about ASF +Y through the root."""
    names, local = local_rotations(skeleton, motion)
    local = local.copy()
    local[:, 0] = axis_rotation("Y", np.asarray(angles)) @ local[:, 0]
    extra = {name: motion.channels[name] for name in motion.channels if name != "root"}
    return motion_from_local_rotations(
        skeleton, names, local, root_translation(skeleton, motion), motion.frame_ids, extra_channels=extra
    )


def concatenate(sets: list[PoseSet]) -> PoseSet:
    """Pose sets of one skeleton one after another, frame ids renumbered from the first."""
    first = int(sets[0].motion.frame_ids[0])
    motion = _concat(sets[0].skeleton, [s.motion for s in sets])
    motion.frame_ids = np.arange(first, first + motion.n_frames)
    return PoseSet(
        sets[0].skeleton, motion, np.concatenate([s.offsets for s in sets]), [src for s in sets for src in s.sources]
    )
