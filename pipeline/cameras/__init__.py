"""Cameras: the pinhole-plus-distortion camera model, its conversion to and from Blender's
camera, the calibration file formats the product reads and writes, and the check that a
camera has not moved since a model was trained.

Takes calibration files; gives :class:`Camera` objects in the calibration world.
"""

from .calibration import camera_to_dict, load_calibration, save_calibration, write_json
from .camera import Camera, blender_camera_parameters, blender_matrix_world, radial_validity_limit
from .compare import TOLERANCES_TEXT, CameraChange, camera_change, check_unmoved

__all__ = [
    "TOLERANCES_TEXT",
    "Camera",
    "CameraChange",
    "blender_camera_parameters",
    "blender_matrix_world",
    "camera_change",
    "camera_to_dict",
    "check_unmoved",
    "load_calibration",
    "radial_validity_limit",
    "save_calibration",
    "write_json",
]
