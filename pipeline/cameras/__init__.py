"""Cameras: the pinhole-plus-distortion camera model, its conversion to and from Blender's
camera, and the calibration file formats the product reads and writes.

Takes calibration files; gives :class:`Camera` objects in the calibration world.
"""

from .calibration import load_calibration, write_json
from .camera import Camera, blender_camera_parameters, blender_matrix_world, radial_validity_limit

__all__ = [
    "Camera",
    "blender_camera_parameters",
    "blender_matrix_world",
    "load_calibration",
    "radial_validity_limit",
    "write_json",
]
