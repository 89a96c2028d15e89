"""An actor reshaped part by part, to fit a performer who is not the body it was built from.

A bundled body, or a scan of someone else, is rarely the performer's: longer or shorter in
the legs, narrower in the shoulders, slimmer in the arms. Silhouettes are unforgiving of
that: a limb drawn too thick or too long loses IoU in every frame, and the refinement bends
the pose to make up for it. :class:`BodyShape` holds one factor per part:

- a **length** for the legs, arms, spine, neck (with the head), shoulders (clavicles) and
  hips (hip joints): the part's bones lengthen, and the skin along them with them, while
  what hangs below moves with the bone ends;
- a **thickness** for the legs, arms, trunk and head: the skin's offset from the bones it
  follows scales, the skeleton kept.

:func:`reshaped_actor` applies it to the rest-pose skin: each vertex is split, for every
bone that moves it, into the bone's start, the part along the bone and the offset from the
segment, and put back together at the bone's new start with the length and thickness
factors, blended by the skin weights. The mesh topology and the skin weights stay, so the
result is an ordinary actor, posable, renderable and trainable like a built one.

For fixed joint angles the posed skin is affine in every factor (a bone's start is a sum of
lengths down the chain), which is what makes fitting the factors cheap
(:func:`posed_shape_basis`; the fit to footage is ``pipeline.capture.actor_fit``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ..core import asf_to_world
from ..motion import Motion, forward_kinematics, rest_motion
from .build import Actor
from .skinning import LinearBlendSkin, bone_frames

# Parts of a CMU-style skeleton by bone name (the side's l/r dropped). A part's length
# factor scales its bones; its thickness factor the skin's offsets from them. Bones of no
# part (another template's) keep theirs.
LENGTH_PARTS = {
    "legs": ("femur", "tibia", "foot", "toes"),
    "arms": ("humerus", "radius", "wrist", "hand", "fingers", "thumb"),
    "spine": ("lowerback", "upperback", "thorax"),
    "neck": ("lowerneck", "upperneck", "head"),
    "shoulders": ("clavicle",),
    "hips": ("hipjoint",),
}
THICKNESS_PARTS = {
    "legs": ("femur", "tibia", "foot", "toes"),
    "arms": ("humerus", "radius", "wrist", "hand", "fingers", "thumb"),
    "trunk": ("root", "lowerback", "upperback", "thorax", "clavicle", "hipjoint"),
    "head": ("lowerneck", "upperneck", "head"),
}
# the factors a fit may reach: beyond them the body is another build, not a reshaped one
FACTOR_RANGE = (0.7, 1.4)


def _stem(name: str) -> str:
    return name[1:] if name[:1] in "lr" and name[1:] in {b for part in LENGTH_PARTS.values() for b in part} else name


@dataclass
class BodyShape:
    """Length and thickness factors per part (1 = the actor as built)."""

    length: dict = field(default_factory=dict)
    thickness: dict = field(default_factory=dict)

    NAMES = tuple(f"length.{p}" for p in LENGTH_PARTS) + tuple(f"thickness.{p}" for p in THICKNESS_PARTS)

    @classmethod
    def from_vector(cls, x) -> BodyShape:
        x = [float(v) for v in x]
        n = len(LENGTH_PARTS)
        return cls(dict(zip(LENGTH_PARTS, x[:n])), dict(zip(THICKNESS_PARTS, x[n:])))

    def vector(self) -> np.ndarray:
        return np.array(
            [self.length.get(p, 1.0) for p in LENGTH_PARTS] + [self.thickness.get(p, 1.0) for p in THICKNESS_PARTS]
        )

    def to_dict(self, digits: int = 4) -> dict:
        v = self.vector()
        n = len(LENGTH_PARTS)
        return {
            "length": {p: round(float(f), digits) for p, f in zip(LENGTH_PARTS, v[:n])},
            "thickness": {p: round(float(f), digits) for p, f in zip(THICKNESS_PARTS, v[n:])},
        }

    def per_bone(self, names) -> tuple[np.ndarray, np.ndarray]:
        """Length and thickness factors (J,) of the bones ``names``."""
        length_of = {b: self.length.get(p, 1.0) for p, bones in LENGTH_PARTS.items() for b in bones}
        thickness_of = {b: self.thickness.get(p, 1.0) for p, bones in THICKNESS_PARTS.items() for b in bones}
        stems = [_stem(n) for n in names]
        return (np.array([length_of.get(s, 1.0) for s in stems]), np.array([thickness_of.get(s, 1.0) for s in stems]))


def reshaped_actor(actor, shape: BodyShape):
    """A copy of ``actor`` with each part's bones lengthened and its skin thickened by
    ``shape`` (the same mesh topology and skin weights).

    Each rest-pose vertex is split, for every bone that moves it, into its start, the part
    along the bone (scaled by the bone's length factor) and the offset from the segment
    (scaled by the thickness factor), and put back together at the bone's new start,
    blended by its weights: a vertex moves with the bones it follows."""
    skeleton = copy.deepcopy(actor.skeleton)
    names = list(actor.bone_names)
    lengths, thickness = shape.per_bone(names)
    for name, factor in zip(names, lengths):
        if name in skeleton.bones:
            skeleton.bones[name].length *= factor
    old = forward_kinematics(actor.skeleton, rest_motion(actor.skeleton))
    new = forward_kinematics(skeleton, rest_motion(skeleton))
    at_old = {n: i for i, n in enumerate(old.names)}
    at_new = {n: i for i, n in enumerate(new.names)}
    v = np.asarray(actor.rest_vertices, dtype=float)
    rest = np.zeros_like(v)
    for column, name in enumerate(names):
        w = actor.weights[:, column]
        rows = np.flatnonzero(w > 0)
        if not len(rows):
            continue
        a, b = old.starts[0, at_old[name]], old.ends[0, at_old[name]]
        axis = b - a
        span = float(axis @ axis)
        p = v[rows] - a
        t = np.clip((p @ axis) / span, 0.0, 1.0) if span > 1e-12 else np.zeros(len(rows))
        along = t[:, None] * axis
        moved = new.starts[0, at_new[name]] + lengths[column] * along + thickness[column] * (p - along)
        rest[rows] += w[rows, None] * moved
    rest /= np.asarray(actor.weights).sum(axis=1, keepdims=True)
    names_new, rest_rot, rest_origin = bone_frames(skeleton, rest_motion(skeleton))
    skin = LinearBlendSkin(rest, actor.weights, names_new, rest_rot[0], rest_origin[0])
    _, bind_rot, bind_origin = bone_frames(skeleton, actor.bind)
    vertices = skin.deform(bind_rot[0], bind_origin[0])[0]
    return Actor(skeleton, actor.bind, vertices, actor.faces, actor.weights, names, rest)


def posed_shape_basis(actor, motion: Motion, shape: BodyShape, rows=None):
    """World points (F, P, 3) of ``actor`` reshaped by ``shape`` and posed by ``motion`` (on
    the actor's skeleton: its channels mean the same rotations for any lengths), and their
    derivatives (n, F, P, 3) with respect to the factors of :attr:`BodyShape.NAMES`: for
    fixed joint angles the posed skin is affine in every factor (a bone's start is a sum of
    lengths down the chain), so unit differences are exact. ``rows`` picks vertices."""
    rows = slice(None) if rows is None else rows
    x = shape.vector()

    def posed(vector):
        reshaped = reshaped_actor(actor, BodyShape.from_vector(vector))
        return asf_to_world(reshaped.pose_vertices(motion)[:, rows])

    base = posed(x)
    basis = np.stack([posed(x + np.eye(len(x))[k]) - base for k in range(len(x))])
    return base, basis
