"""Pose estimators on a synthetic "silhouette" generator: a torso, a head and a 2-link arm
drawn with cv2 from several orthographic views; the pose is the arm's two rotations.

``arm_dataset`` is also used by bench/bench_estimator.py.
"""

import json

import numpy as np
import pytest

from pipeline.core.errors import FileFormatError, PipelineError
from pipeline.core.rotations import euler_to_matrix
from pipeline.learn import pose_estimator as pe
from pipeline.learn.model_io import MODEL_ARRAYS, MODEL_JSON, load_model, read_model_info, save_model
from pipeline.learn.silhouette_features import extract_features
from pipeline.learn.toy_arm import ARM_PARENTS, arm_dataset, arm_error_deg, random_arm_poses, render_arm


@pytest.fixture(scope="module")
def arm():
    return arm_dataset(1200, 150, seed=0)


@pytest.fixture(scope="module")
def aligned(arm):
    x, p, _, _ = arm
    return pe.AlignedManifoldEstimator(k_lle=15, k_gen=5, parents=ARM_PARENTS, pca_components=100).fit(x, p)


# --------------------------------------------------------------------------- pose maths


def test_combined_rotations_stay_in_so3():
    rng = np.random.default_rng(1)
    base = random_arm_poses(1, rng)[0]
    small = euler_to_matrix(rng.normal(0, 0.2, (6, 2, 3)), "XYZ")
    rotations = np.einsum("kbij,bjl->kbil", small, base)
    weights = np.array([[0.6, 0.5, -0.3, 0.1, 0.2, -0.1]])  # LLE weights can be negative
    out = pe.combine_poses(rotations, np.arange(6)[None], weights)
    assert out.shape == (1, 2, 3, 3)
    np.testing.assert_allclose(out[0] @ np.swapaxes(out[0], 1, 2), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(out[0]), 1.0)
    # identical neighbours give that rotation back
    same = pe.combine_poses(np.repeat(rotations[:1], 3, 0), np.arange(3)[None], np.array([[0.2, 0.5, 0.3]]))
    np.testing.assert_allclose(same[0], rotations[0], atol=1e-10)


def test_pose_feature_is_wrap_free_and_world_chains():
    near_plus = euler_to_matrix(np.array([[[0, 0, np.pi - 0.01]]]), "XYZ")
    near_minus = euler_to_matrix(np.array([[[0, 0, -np.pi + 0.01]]]), "XYZ")
    f = pe.pose_features(np.concatenate([near_plus, near_minus]), "local")
    assert np.linalg.norm(f[0] - f[1]) < 0.05  # 0.02 rad apart, although Euler says 2π - 0.02
    rng = np.random.default_rng(2)
    poses = random_arm_poses(3, rng)
    world = pe.pose_features(poses, "auto", parents=ARM_PARENTS).reshape(3, 2, 3, 3)
    np.testing.assert_allclose(world[:, 1], poses[:, 0] @ poses[:, 1])
    weighted = pe.pose_features(poses, "local", bone_weights=[2.0, 0.0]).reshape(3, 2, 3, 3)
    np.testing.assert_allclose(weighted[:, 1], 0.0)
    with pytest.raises(PipelineError):
        pe.pose_features(poses, "world")
    with pytest.raises(PipelineError):
        pe.pose_features(poses, "world", parents=[0, 0])


def test_oracle_finds_the_nearest_training_pose(arm):
    _, p, _, p_test = arm
    poses, idx = pe.oracle_poses(p_test, p, parents=ARM_PARENTS)
    np.testing.assert_allclose(poses, p[idx])
    poses_self, idx_self = pe.oracle_poses(p[:20], p, parents=ARM_PARENTS)
    assert idx_self.tolist() == list(range(20))


# --------------------------------------------------------------------------- accuracy


def test_aligned_recovers_arm_pose_and_is_competitive_with_pca_knn(arm, aligned):
    x, p, x_test, p_test = arm
    err = arm_error_deg(aligned.predict(x_test), p_test).mean()
    chance = arm_error_deg(p[np.random.default_rng(0).integers(0, len(p), len(p_test))], p_test).mean()
    knn = pe.PcaKnnEstimator(k_gen=5, parents=ARM_PARENTS, pca_components=100).fit(x, p)
    err_knn = arm_error_deg(knn.predict(x_test), p_test).mean()
    assert err < chance / 4
    assert err <= 1.15 * err_knn, (err, err_knn)


def test_fast_and_exact_agree_in_distribution(arm, aligned):
    _, _, x_test, p_test = arm
    fast = aligned.predict(x_test[:60], mode="fast")
    exact, quality = aligned.predict_with_quality(x_test[:60], mode="exact")
    assert quality["placed_exact"].mean() > 0.9
    e_fast, e_exact = arm_error_deg(fast, p_test[:60]).mean(), arm_error_deg(exact, p_test[:60]).mean()
    assert abs(e_fast - e_exact) < 0.3 * max(e_fast, e_exact)
    # closer to each other than either is to the truth
    assert np.median(arm_error_deg(fast, exact)) < 0.8 * min(e_fast, e_exact)


def test_quality_flags_off_manifold_frames_and_exact_falls_back(arm, aligned):
    _, _, x_test, _ = arm
    _, quality = aligned.predict_with_quality(x_test)
    assert np.median(quality["distance_ratio"]) < 1.5
    assert quality["off_manifold"].mean() < 0.05
    rng = np.random.default_rng(3)
    junk = rng.uniform(0, 1, x_test[:20].shape).astype(np.float32)
    poses, quality = aligned.predict_with_quality(junk, mode="exact")
    assert quality["off_manifold"].all()
    assert not quality["placed_exact"].any()
    assert quality["residual_ratio"].min() > 1.0
    np.testing.assert_allclose(np.linalg.det(poses), 1.0)


def test_exact_mode_refuses_a_take_from_another_body(aligned):
    rng = np.random.default_rng(6)
    poses = random_arm_poses(30, rng)
    thick = extract_features(render_arm(poses, thickness=1.4), size=20).features
    exact, quality = aligned.predict_with_quality(thick, mode="exact")
    assert quality["take_distance_ratio"][0] > aligned.exact_max_median_ratio
    assert not quality["placed_exact"].any()
    np.testing.assert_allclose(exact, aligned.predict(thick, mode="fast"))


def test_extra_poses_and_ratio(arm):
    x, p, x_test, p_test = arm
    extra = random_arm_poses(800, np.random.default_rng(9))
    est = pe.AlignedManifoldEstimator(k_lle=15, ratio=0.6, parents=ARM_PARENTS, pca_components=100)
    est.fit(x, p, extra_poses=extra)
    assert est.ratio_ == pytest.approx(0.6, abs=0.01)
    assert est.embedding_.shape == (est.node_rotations_.shape[0], est.n_components)
    chance = 60.0
    assert arm_error_deg(est.predict(x_test), p_test).mean() < chance / 4
    # no extra poses: a share of the training frames become pose-only points
    est.set_params(ratio=0.5).fit(x, p)
    assert est.x_img_.shape[0] == 600 and est.node_rotations_.shape[0] == 1200


def test_masks_are_preprocessed_with_the_estimators_params():
    rng = np.random.default_rng(4)
    poses = random_arm_poses(120, rng)
    masks = render_arm(poses)
    est = pe.PcaKnnEstimator(k_gen=3, size=16, aspect="stretch").fit(masks, poses)
    features = extract_features(masks, size=16, aspect="stretch").features
    np.testing.assert_allclose(est.predict(masks[:10]), est.predict(features[:10]))
    _, quality = est.predict_with_quality(masks[:3])
    assert quality["empty_views"].shape == (3, 4)
    with pytest.raises(PipelineError, match="features"):
        est.predict(features[:, :-1])


@pytest.mark.parametrize(
    "method,params",
    [
        ("pca-knn", {"k_gen": 3, "weights": "uniform"}),
        ("lle-knn", {"k_lle": 12, "n_components": 6}),
        ("ridge", {"kernel": "linear"}),
        ("ridge", {"kernel": "rbf"}),
        ("kpca", {"n_components": 8}),
        ("kpca", {"n_components": 8, "preimage": "ridge"}),
    ],
)
def test_baselines_beat_chance(arm, method, params):
    x, p, x_test, p_test = arm
    est = pe.make_estimator(method, parents=ARM_PARENTS, pca_components=100, **params).fit(x[:600], p[:600])
    poses = est.predict(x_test)
    assert poses.shape == p_test.shape
    assert arm_error_deg(poses, p_test).mean() < 35.0  # chance is ~75°


@pytest.mark.parametrize(
    "method,params",
    [
        ("pca-knn", {"k_gen": 3}),
        ("lle-knn", {"k_lle": 12, "n_components": 6}),
        ("kpca", {"n_components": 8}),
        ("aligned", {"k_lle": 15}),
    ],
)
def test_candidates_are_the_methods_own_nearest_training_poses(arm, method, params):
    x, p, x_test, p_test = arm
    est = pe.make_estimator(method, parents=ARM_PARENTS, pca_components=100, **params).fit(x[:600], p[:600])
    own = est.candidates(x[:100], 4)
    assert own.shape == (100, 4, *p.shape[1:])
    # a training image's nearest candidate is its own pose
    assert np.mean(np.all(np.isclose(own[:, 0], p[:100]), axis=(1, 2, 3))) > 0.9
    near = est.candidates(x_test, 4)
    errors = np.stack([arm_error_deg(near[:, j], p_test) for j in range(4)], axis=1)
    assert errors[:, 0].mean() < 35.0  # chance is ~75°
    assert errors.min(axis=1).mean() < errors[:, 0].mean()  # the others are alternatives, not copies
    with pytest.raises(PipelineError, match="1 or more"):
        est.candidates(x_test, 0)


def test_aligned_uniform_weights_give_the_mean_of_its_candidates(arm, aligned):
    x, p, x_test, p_test = arm
    est = pe.AlignedManifoldEstimator(
        k_lle=15, k_gen=8, weights="uniform", parents=ARM_PARENTS, pca_components=100
    ).fit(x, p)
    near = est.candidates(x_test, 8)
    mean = pe.combine_poses(
        near.reshape(-1, *p.shape[1:]), np.arange(len(near) * 8).reshape(-1, 8), np.full((len(near), 8), 1 / 8)
    )
    np.testing.assert_allclose(est.predict(x_test), mean, atol=1e-9)
    assert arm_error_deg(est.predict(x_test), p_test).mean() < 35.0
    with pytest.raises(PipelineError, match="weighting"):
        est.set_params(weights="median").fit(x[:200], p[:200])


def test_aligned_candidates_reach_poses_that_have_no_image(arm):
    x, p, x_test, _ = arm
    extra = random_arm_poses(600, np.random.default_rng(9))
    est = pe.AlignedManifoldEstimator(k_lle=15, parents=ARM_PARENTS, pca_components=100)
    est.fit(x[:600], p[:600], extra_poses=extra)
    near = est.candidates(x_test, 5).reshape(-1, *p.shape[1:])
    from_extra = np.any(np.all(np.isclose(near[:, None], extra[None]), axis=(2, 3, 4)), axis=1)
    assert 0.05 < from_extra.mean() < 0.95
    ridge = pe.make_estimator("ridge", parents=ARM_PARENTS, pca_components=100).fit(x[:600], p[:600])
    with pytest.raises(PipelineError, match="no training poses"):
        ridge.candidates(x_test, 3)


def test_own_transforms_match_scikit_learn(arm):
    from sklearn.decomposition import KernelPCA
    from sklearn.manifold import LocallyLinearEmbedding

    x, p, x_test, _ = arm
    lle = pe.LleKnnEstimator(k_lle=12, n_components=4, pca_components=50).fit(x[:500], p[:500])
    ref = LocallyLinearEmbedding(n_neighbors=12, n_components=4, eigen_solver="dense").fit(lle.x_train_)
    xt = lle.pca_.transform(x_test)
    ours = lle.transform(xt)
    theirs = ref.transform(xt) @ np.linalg.lstsq(ref.embedding_, lle.embedding_, rcond=None)[0]
    np.testing.assert_allclose(ours, theirs, atol=1e-6 * np.abs(ours).max())
    kp = pe.KpcaEstimator(n_components=5, pca_components=50).fit(x[:500], p[:500])
    ref = KernelPCA(n_components=5, kernel="rbf", gamma=kp.gamma_, eigen_solver="dense").fit(kp.x_train_)
    xt = kp.pca_.transform(x_test)
    a, b = kp.transform(xt), ref.transform(xt)
    np.testing.assert_allclose(np.abs(a), np.abs(b), atol=1e-6 * np.abs(b).max())


# --------------------------------------------------------------------------- persistence


@pytest.mark.parametrize(
    "method,params",
    [
        ("aligned", {"k_lle": 12, "mode": "exact", "exact_batch_size": 20}),
        ("pca-knn", {}),
        ("lle-knn", {"k_lle": 12}),
        ("ridge", {"kernel": "rbf"}),
        ("ridge", {}),
        ("kpca", {}),
    ],
)
def test_save_load_predict_identical(tmp_path, arm, method, params):
    x, p, x_test, _ = arm
    est = pe.make_estimator(method, parents=ARM_PARENTS, pca_components=60, **params).fit(x[:500], p[:500])
    before, q_before = est.predict_with_quality(x_test[:25])
    save_model(est, tmp_path / "model")
    loaded = load_model(tmp_path / "model")
    assert type(loaded) is type(est) and loaded.get_params() == est.get_params()
    after, q_after = loaded.predict_with_quality(x_test[:25])
    np.testing.assert_allclose(after, before, atol=1e-12)
    np.testing.assert_allclose(q_after["distance_ratio"], q_before["distance_ratio"])
    info = read_model_info(tmp_path / "model")
    assert info["method"] == method and info["summary"]["n_bones"] == 2
    with np.load(tmp_path / "model" / MODEL_ARRAYS, allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


@pytest.fixture()
def saved(tmp_path, arm):
    x, p, _, _ = arm
    est = pe.PcaKnnEstimator(pca_components=20).fit(x[:200], p[:200])
    return save_model(est, tmp_path / "m")


def _edit_json(directory, **changes):
    path = directory / MODEL_JSON
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "damage,file,message",
    [
        (lambda d: (d / MODEL_JSON).unlink(), MODEL_JSON, "missing"),
        (lambda d: (d / MODEL_ARRAYS).unlink(), MODEL_ARRAYS, "missing"),
        (lambda d: (d / MODEL_JSON).write_text("{not json"), MODEL_JSON, "JSON"),
        (lambda d: _edit_json(d, format_version=99), MODEL_JSON, "newer"),
        (lambda d: _edit_json(d, format_version=0), MODEL_JSON, "older"),
        (lambda d: _edit_json(d, method="magic"), MODEL_JSON, "unknown method"),
        (lambda d: _edit_json(d, format="something-else"), MODEL_JSON, "not a pose model"),
        (lambda d: (d / MODEL_ARRAYS).write_bytes((d / MODEL_ARRAYS).read_bytes()[:1000]), MODEL_ARRAYS, "corrupt"),
        (lambda d: _edit_json(d, arrays=["pca_mean", "nothing_here"]), MODEL_ARRAYS, "nothing_here"),
    ],
)
def test_damaged_models_raise_clear_errors(saved, damage, file, message):
    damage(saved)
    with pytest.raises(FileFormatError, match=message) as info:
        load_model(saved)
    assert info.value.path.endswith(file)


def test_unknown_method_and_parameters():
    with pytest.raises(PipelineError, match="unknown method"):
        pe.make_estimator("magic")
    with pytest.raises(PipelineError, match="k_lle"):
        pe.make_estimator("ridge", k_lle=3)
    with pytest.raises(PipelineError, match="not been fitted"):
        pe.PcaKnnEstimator().predict(np.zeros((1, 4)))
    with pytest.raises(PipelineError, match="rotation"):
        pe.PcaKnnEstimator().fit(np.zeros((5, 4)), np.ones((5, 2, 3, 3)))


def test_train_picks_the_whole_body_setting_only_when_the_body_moves():
    from support import ASSETS

    from pipeline.learn.training import WHOLE_BODY_PARAMS, method_defaults, moving_bones
    from pipeline.motion.acclaim import read_asf

    skeleton = read_asf(ASSETS / "cmu" / "02.asf")
    names = ["root", *skeleton.topological_order()]
    rng = np.random.default_rng(0)

    def poses(n, moving):
        rot = np.broadcast_to(np.eye(3), (n, len(names), 3, 3)).copy()
        for b in moving:
            rot[:, names.index(b)] = euler_to_matrix(rng.uniform(-0.8, 0.8, (n, 3)), "XYZ")
        rot[:, 0] = euler_to_matrix(rng.uniform(-3, 3, (n, 3)), "XYZ")  # the root does not count
        return rot

    arm = poses(1500, ["lhumerus"])
    assert moving_bones(arm, names) == ["lhumerus"]
    assert method_defaults("aligned", arm, names) == ({}, "")
    body = poses(1500, ["lhumerus", "rhumerus", "lfemur", "rfemur", "lowerback"])
    chosen, why = method_defaults("aligned", body, names)
    assert chosen == WHOLE_BODY_PARAMS and "5 bones" in why
    assert method_defaults("aligned", body[:300], names) == ({}, "")  # too few poses for d 96
    assert method_defaults("ridge", body, names) == ({}, "")
