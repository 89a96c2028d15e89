"""The shared ground every stage stands on: the error family (:class:`PipelineError`),
atomic writes and versioned JSON files, the rules of where a verb may write its outputs,
progress lines, workers that end with their parent, child jobs followed and stopped, one
BLAS thread for small dense algebra and one OpenCV thread where the cores are taken,
rotation maths, the ASF/world axis convention, and the runner that calls Blender worker
functions in a child process.

Takes nothing from the other stages; gives them these building blocks.
"""

from .axes import ASF_TO_WORLD, asf_to_world
from .blender_jobs import run_blender_job
from .errors import FileFormatError, PipelineError
from .fileio import atomic_directory, atomic_write, read_versioned_json, write_text_atomic
from .outputs import (
    MARKER,
    VERB_ACTOR_BUILD,
    VERB_ACTOR_FIT,
    VERB_CAPTURE,
    VERB_DEMO,
    VERB_RENDER,
    VERB_TRAIN,
    check_blend_target,
    check_output_dir,
    check_output_file,
    check_resumable_dir,
    made_by,
    output_directory,
    write_marker,
)
from .processes import ChildJob, die_with_parent, progress_fraction
from .progress import Progress
from .rotations import (
    angle_between,
    axis_rotation,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quaternion,
    project_to_rotation,
    quaternion_to_matrix,
    rotation_angle,
    weighted_rotation_mean,
)
from .threads import one_blas_thread, one_opencv_thread

__all__ = [
    "ChildJob",
    "die_with_parent",
    "ASF_TO_WORLD",
    "MARKER",
    "VERB_ACTOR_BUILD",
    "VERB_ACTOR_FIT",
    "VERB_CAPTURE",
    "VERB_DEMO",
    "VERB_RENDER",
    "VERB_TRAIN",
    "FileFormatError",
    "PipelineError",
    "Progress",
    "angle_between",
    "asf_to_world",
    "atomic_directory",
    "atomic_write",
    "axis_rotation",
    "check_blend_target",
    "check_output_dir",
    "check_output_file",
    "check_resumable_dir",
    "euler_to_matrix",
    "made_by",
    "matrix_to_euler",
    "matrix_to_quaternion",
    "one_blas_thread",
    "one_opencv_thread",
    "output_directory",
    "progress_fraction",
    "project_to_rotation",
    "quaternion_to_matrix",
    "read_versioned_json",
    "rotation_angle",
    "run_blender_job",
    "weighted_rotation_mean",
    "write_marker",
    "write_text_atomic",
]
