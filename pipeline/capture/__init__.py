"""Capturing a take: footage and clean plates read, silhouettes segmented, the root
located, the pose refined against the silhouettes frame by frame and through the take,
smoothed, and written as AMC, BVH and a Blender file; and an actor fitted to the
performer of a captured take.

Takes a MODEL, a calibration and footage (or masks); gives the captured motion.
"""

from .actor_fit import CALIBRATION_FILE, BodyShapeFit, fit_actor_to_take
from .apply_model import predict_dataset
from .take import capture

__all__ = ["CALIBRATION_FILE", "BodyShapeFit", "capture", "fit_actor_to_take", "predict_dataset"]
