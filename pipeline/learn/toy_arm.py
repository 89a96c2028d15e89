"""A toy body for checking pose estimators without an actor: a two-link arm (shoulder ball
joint, elbow hinge) on a fixed torso, drawn as silhouettes from several views.

The shoulder experiments and the estimator tests and bench use it: its poses are known
exactly, it renders in milliseconds, and ``thickness`` gives it another "person".
"""

import cv2
import numpy as np

from ..core import angle_between, euler_to_matrix
from .silhouette_features import extract_features

ARM_PARENTS = (-1, 0)
UPPER, FORE = 0.55, 0.45


def random_arm_poses(n, rng):
    """Shoulder: XYZ Euler in wide ranges (twist ±60°, two swings); elbow flexion 0–126°."""
    angles = np.stack(
        [
            rng.uniform(-np.pi / 3, np.pi / 3, n),
            rng.uniform(-np.pi / 2.5, np.pi / 2.5, n),
            rng.uniform(-np.pi / 2, np.pi / 2.5, n),
        ],
        axis=1,
    )
    shoulder = euler_to_matrix(angles, "XYZ")
    elbow = euler_to_matrix(rng.uniform(0, 2.2, (n, 1)), "Z")
    return np.stack([shoulder, elbow], axis=1)


def arm_points(poses):
    g1 = poses[:, 0]
    g2 = g1 @ poses[:, 1]
    elbow = UPPER * g1[:, :, 0]
    return elbow, elbow + FORE * g2[:, :, 0]


def render_arm(poses, n_views=4, px=64, thickness=1.0):
    """(N, V, px, px) bool masks; ``thickness`` scales every limb (another "person")."""
    elbow, hand = arm_points(poses)
    views = [
        euler_to_matrix(np.array([0.0, 2 * np.pi * v / n_views + 0.3, 0.25 * (-1) ** v]), "XYZ") for v in range(n_views)
    ]
    scale = px / 3.2
    masks = np.zeros((poses.shape[0], n_views, px, px), np.uint8)

    def to_px(p, r):
        q = r @ p
        return int(round(px / 2 + scale * (q[0] + 0.3))), int(round(px / 2 - scale * (q[2] + 0.2)))

    torso_top, torso_bottom, head = np.array([-0.3, 0, -0.05]), np.array([-0.3, 0, -1.1]), np.array([-0.3, 0, 0.3])
    width = lambda w: max(1, int(round(scale * w * thickness)))  # noqa: E731
    for i in range(poses.shape[0]):
        for v, r in enumerate(views):
            img = masks[i, v]
            cv2.line(img, to_px(torso_top, r), to_px(torso_bottom, r), 1, width(0.38))
            cv2.circle(img, to_px(head, r), width(0.15), 1, -1)
            cv2.line(img, to_px(np.zeros(3), r), to_px(elbow[i], r), 1, width(0.12))
            cv2.line(img, to_px(elbow[i], r), to_px(hand[i], r), 1, width(0.09))
    return masks.astype(bool)


def arm_error_deg(estimated, true):
    """Eq. 33 on both links: mean angle between true and estimated world directions."""
    e1, h1 = arm_points(estimated)
    e2, h2 = arm_points(true)
    return np.degrees((angle_between(e1, e2) + angle_between(h1 - e1, h2 - e2)) / 2)


def arm_dataset(n_train, n_test, seed=0, size=20, px=64, n_views=4, test_thickness=1.0):
    rng = np.random.default_rng(seed)
    poses = random_arm_poses(n_train + n_test, rng)
    train = extract_features(render_arm(poses[:n_train], n_views, px), size=size).features
    test = extract_features(render_arm(poses[n_train:], n_views, px, test_thickness), size=size).features
    return train, poses[:n_train], test, poses[n_train:]
