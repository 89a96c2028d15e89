"""The axis convention between ASF/AMC space (metres, +Y up, facing +Z) and the
calibration world (metres, +Z up) that cameras, renders and Blender scenes share."""

import numpy as np

# ASF metres (x, y, z) -> world (x, -z, y): Blender's own mapping for Y-up files.
ASF_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def asf_to_world(points) -> np.ndarray:
    """Map points (..., 3) from ASF metres (Y-up) into the calibration world (Z-up)."""
    return np.asarray(points, dtype=float) @ ASF_TO_WORLD.T
