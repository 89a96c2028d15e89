import cv2
import numpy as np
import pytest

from pipeline.core.errors import PipelineError
from pipeline.core.rotations import angle_between, euler_to_matrix
from pipeline.learn.model_io import load_model, save_model
from pipeline.learn.part_estimator import PartAlignedEstimator
from pipeline.learn.pose_estimator import METHODS, make_estimator
from pipeline.learn.silhouette_features import extract_features

# a torso (root) with two one-bone arms hanging from it; parts: torso, left arm, right arm
PARENTS = (-1, 0, 0)
LABELS = (0, 1, 2)
SHOULDERS = np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])


def arm_rotations(n, rng):
    angles = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-1.4, 1.4, n)], axis=1)
    return euler_to_matrix(angles, "XYZ")


def poses(left, right):
    root = np.broadcast_to(np.eye(3), left.shape)
    return np.stack([root, left, right], axis=1)


def hands(p):
    side = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    return np.stack([SHOULDERS[s] + 0.8 * (p[:, s + 1] @ side[s]) for s in range(2)], axis=1)


def render(p, px=48):
    views = [euler_to_matrix(np.array([0.3, 2 * np.pi * v / 3 + 0.2, 0.0]), "XYZ") for v in range(3)]
    h = hands(p)
    masks = np.zeros((len(p), 3, px, px), np.uint8)

    def to_px(point, r):
        q = r @ point
        return int(round(px / 2 + px / 3.5 * q[0])), int(round(px / 2 - px / 3.5 * q[1]))

    for i in range(len(p)):
        for v, r in enumerate(views):
            cv2.line(masks[i, v], to_px(np.array([0, 0.2, 0]), r), to_px(np.array([0, -1.0, 0]), r), 1, 6)
            for s in range(2):
                cv2.line(masks[i, v], to_px(SHOULDERS[s], r), to_px(h[i, s], r), 1, 3)
    return masks.astype(bool)


def arm_error_deg(est, truth):
    side = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    errs = [angle_between(est[:, s + 1] @ side[s], truth[:, s + 1] @ side[s]) for s in range(2)]
    return np.degrees(np.mean(errs))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    # training: the arms move together (right mirrors left, plus a little noise), so no
    # training pose has the arms of the test poses, which combine them independently
    left = arm_rotations(500, rng)
    mirror = np.diag([-1.0, 1.0, 1.0])
    right = mirror @ left @ mirror
    train = poses(left, right)
    extra = poses(arm_rotations(900, rng), arm_rotations(900, rng))  # pose-only points
    test = poses(arm_rotations(60, rng), arm_rotations(60, rng))
    x_train = extract_features(list(np.moveaxis(render(train), 1, 0)), size=24).features
    x_test = extract_features(list(np.moveaxis(render(test), 1, 0)), size=24).features
    return x_train, train, extra, x_test, test


def test_parts_estimate_as_well_as_the_whole_body_manifold(data):
    # Measured: parts 38.5 deg, whole-body aligned 38.6 deg. Recombining limbs does not pay
    # off here because the image neighbours that place a frame are still whole-body ones.
    x_train, train, extra, x_test, test = data
    common = dict(parents=PARENTS, k_lle=12, k_gen=4, n_components=8, size=24)
    parts = PartAlignedEstimator(part_labels=LABELS, **common).fit(x_train, train, extra_poses=extra)
    whole = make_estimator("aligned", **common).fit(x_train, train, extra_poses=extra)
    e_parts = arm_error_deg(parts.predict(x_test), test)
    e_whole = arm_error_deg(whole.predict(x_test), test)
    blind = arm_error_deg(np.broadcast_to(train[:1], test.shape), test)
    assert e_parts < 0.6 * blind and e_parts < 1.1 * e_whole, (e_parts, e_whole, blind)
    est = parts.predict(x_test)
    np.testing.assert_allclose(np.einsum("nbij,nbkj->nbik", est, est), np.broadcast_to(np.eye(3), est.shape), atol=1e-9)


def test_save_load_round_trip_and_registry(data, tmp_path):
    x_train, train, extra, x_test, _ = data
    est = PartAlignedEstimator(part_labels=LABELS, parents=PARENTS, k_lle=10, n_components=6, size=24)
    est.fit(x_train[:300], train[:300])
    save_model(est, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back, PartAlignedEstimator) and METHODS["parts"] is PartAlignedEstimator
    np.testing.assert_allclose(back.predict(x_test), est.predict(x_test), atol=1e-10)
    _, quality = back.predict_with_quality(x_test, mode="exact")
    assert not quality["placed_exact"].any() and quality["off_manifold"].shape == (len(x_test),)


def test_bad_parameters_are_refused(data):
    x_train, train, _, _, _ = data
    with pytest.raises(PipelineError):
        PartAlignedEstimator(part_labels=(0, 1), parents=PARENTS).fit(x_train[:100], train[:100])
    with pytest.raises(PipelineError):
        PartAlignedEstimator(part_labels=LABELS).fit(x_train[:100], train[:100])  # no parents
    with pytest.raises(PipelineError):
        PartAlignedEstimator(part_labels=LABELS, parents=PARENTS, k_lle=200).fit(x_train[:100], train[:100])
