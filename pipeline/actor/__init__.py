"""The actor: a CMU skeleton fitted inside a mesh or scan (body frame, joint finding,
template fit), skin weights, linear blend skinning, ACTOR_DIR built and read back, and an
actor reshaped part by part (lengths, thicknesses).

Takes a mesh or scan and a template ASF; gives an :class:`Actor` that poses its mesh for
any motion.
"""

from .build import actor_digest, build_actor, load_actor, summary_lines, write_actor
from .proportions import FACTOR_RANGE, BodyShape, posed_shape_basis, reshaped_actor
from .skinning import LinearBlendSkin, bone_frames, sparse_influences

__all__ = [
    "FACTOR_RANGE",
    "BodyShape",
    "LinearBlendSkin",
    "actor_digest",
    "bone_frames",
    "build_actor",
    "load_actor",
    "posed_shape_basis",
    "reshaped_actor",
    "sparse_influences",
    "summary_lines",
    "write_actor",
]
