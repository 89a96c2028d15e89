"""Learning the pose estimator: silhouette features, LLE and the aligned manifold, the
estimators (the report's aligned manifold and the baselines), their npz+JSON files, and
``train``'s glue (a MODEL directory from datasets).

Takes DATASETs; gives a trained MODEL.
"""

from .part_estimator import partwise_nearest
from .pose_estimator import METHODS, oracle_poses
from .training import TrainedModel, dataset_features, open_model, rotations_to_motion, train_model

__all__ = [
    "METHODS",
    "TrainedModel",
    "dataset_features",
    "open_model",
    "oracle_poses",
    "partwise_nearest",
    "rotations_to_motion",
    "train_model",
]
