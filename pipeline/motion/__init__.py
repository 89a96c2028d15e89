"""Motion data: Acclaim ASF/AMC and BVH files, forward kinematics and retargeting, the
armature's rest pose, joint-angle and position errors, and the pose sets a training set
is made of (poses from takes, synthetic samples, part-wise mixes).

Takes files and numbers; gives :class:`Skeleton`, :class:`Motion` and pose sets.
"""

from .acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton, read_amc, read_asf, write_amc, write_asf
from .armature_pose import rest_motion
from .bvh import BvhFile, read_bvh, write_bvh
from .kinematics import (
    axis_matrix,
    forward_kinematics,
    local_rotations,
    motion_from_local_rotations,
    retarget,
    root_translation,
)
from .metrics import MAJOR_BONES, evaluate_motions
from .pose_mixing import TRUNK, body_parts, mix_pose_set, mix_rotations, part_indices, part_of_bones
from .training_poses import PoseSet, concatenate, poses_from_motions, sample_synthetic_poses

__all__ = [
    "BvhFile",
    "read_bvh",
    "MAJOR_BONES",
    "Motion",
    "PoseSet",
    "ROTATION_DOFS",
    "Skeleton",
    "TRANSLATION_DOFS",
    "TRUNK",
    "axis_matrix",
    "body_parts",
    "concatenate",
    "evaluate_motions",
    "forward_kinematics",
    "local_rotations",
    "mix_pose_set",
    "mix_rotations",
    "motion_from_local_rotations",
    "part_indices",
    "part_of_bones",
    "poses_from_motions",
    "read_amc",
    "read_asf",
    "rest_motion",
    "retarget",
    "root_translation",
    "sample_synthetic_poses",
    "write_amc",
    "write_asf",
    "write_bvh",
]
