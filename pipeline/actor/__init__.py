"""The actor: a CMU skeleton fitted inside a mesh or scan (body frame, joint finding,
template fit), skin weights, linear blend skinning, and ACTOR_DIR built and read back.

Takes a mesh or scan and a template ASF; gives an :class:`Actor` that poses its mesh for
any motion.
"""

from .build import actor_digest, build_actor, load_actor, summary_lines
from .skinning import LinearBlendSkin, bone_frames, sparse_influences

__all__ = [
    "LinearBlendSkin",
    "actor_digest",
    "bone_frames",
    "build_actor",
    "load_actor",
    "sparse_influences",
    "summary_lines",
]
