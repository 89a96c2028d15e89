import cv2
import numpy as np
import pytest

from pipeline.cameras.camera import (
    Camera,
    blender_camera_parameters,
    blender_matrix_world,
    extrinsics_from_blender,
    intrinsics_from_blender,
    radial_validity_limit,
)
from pipeline.core.axes import ASF_TO_WORLD, asf_to_world
from pipeline.core.errors import PipelineError


def random_camera(rng, n_dist=5, size=(640, 480)):
    R = cv2.Rodrigues(rng.normal(size=3))[0]
    w, h = size
    K = [
        [rng.uniform(300, 900), 0, w / 2 + rng.uniform(-40, 40)],
        [0, rng.uniform(300, 900), h / 2 + rng.uniform(-40, 40)],
        [0, 0, 1],
    ]
    dist = rng.normal(0, 0.03, n_dist)
    return Camera("cam", size, K, dist, R, rng.normal(size=3))


def points_in_view(cam, rng, n=2000):
    """World points in front of ``cam`` whose projection lands within 2 image sizes."""
    w, h = cam.size
    px = np.stack([rng.uniform(-w / 2, 1.5 * w, n), rng.uniform(-h / 2, 1.5 * h, n)], 1)
    xy = (px - cam.K[[0, 1], [2, 2]]) / cam.K[[0, 1], [0, 1]]
    depth = rng.uniform(0.5, 10, n)
    cam_pts = np.concatenate([xy * depth[:, None], depth[:, None]], 1)
    return (cam_pts - cam.t) @ cam.R  # Rᵀ (p - t)


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8, 12, 14])
def test_projection_equals_cv2_project_points(n_dist):
    rng = np.random.default_rng(n_dist)
    cam = random_camera(rng, n_dist)
    pts = points_in_view(cam, rng)
    ref, _ = cv2.projectPoints(pts, cam.rvec, cam.t, cam.K, cam.dist if n_dist else None)
    ref = ref.reshape(-1, 2)
    # Far outside the image the polynomial reaches 1e5 px and only relative precision holds.
    near = np.all(np.abs(ref - cam.K[[0, 1], [2, 2]]) < 2 * max(cam.size), axis=1)
    assert near.sum() > 1000
    np.testing.assert_allclose(cam.project(pts)[near], ref[near], atol=1e-9, rtol=0)


def test_project_keeps_leading_shape():
    cam = random_camera(np.random.default_rng(1))
    pts = points_in_view(cam, np.random.default_rng(2), 24).reshape(2, 3, 4, 3)
    assert cam.project(pts).shape == (2, 3, 4, 2)


def test_rays_pass_through_the_points_they_came_from():
    rng = np.random.default_rng(3)
    cam = random_camera(rng, 5)
    pts = points_in_view(cam, rng, 2000)
    pts = pts[cam.in_image(cam.project(pts))]
    assert len(pts) > 200
    origin, dirs = cam.rays(cam.project(pts))
    np.testing.assert_allclose(origin, cam.centre)
    expected = pts - origin
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    # Mild distortion everywhere in view: iterative undistortion converges to ~1e-9.
    np.testing.assert_allclose(dirs, expected, atol=1e-7)


def test_centre_projects_nowhere_and_is_minus_rt_t():
    cam = random_camera(np.random.default_rng(4))
    np.testing.assert_allclose(cam.to_camera(cam.centre), 0, atol=1e-12)


def test_scaled_follows_pixel_centre_convention():
    rng = np.random.default_rng(5)
    cam = random_camera(rng, 5, size=(1088, 1920))
    small = cam.scaled(1 / 8)
    assert small.size == (136, 240)
    pts = points_in_view(cam, rng)
    # A pixel edge at -0.5 stays the image edge: u' + 0.5 = s (u + 0.5).
    np.testing.assert_allclose(small.project(pts) + 0.5, (cam.project(pts) + 0.5) / 8, atol=1e-9)
    np.testing.assert_array_equal(small.dist, cam.dist)
    assert cam.scaled(1.0).allclose(cam, atol=0)


def test_camera_rejects_bad_parameters():
    good = dict(name="c", size=(10, 10), K=np.diag([5.0, 5.0, 1.0]))
    Camera(**good)
    with pytest.raises(PipelineError, match="focal length"):
        Camera(**{**good, "K": np.diag([-5.0, 5.0, 1.0])})
    with pytest.raises(PipelineError, match="rotation"):
        Camera(**good, R=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(PipelineError, match="coefficients"):
        Camera(**good, dist=[0.1, 0.2, 0.3])
    with pytest.raises(PipelineError, match="size"):
        Camera(**{**good, "size": (0, 10)})


def test_asf_to_world_is_the_blender_y_up_mapping():
    np.testing.assert_allclose(asf_to_world([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0])
    assert np.isclose(np.linalg.det(ASF_TO_WORLD), 1.0)
    np.testing.assert_allclose(asf_to_world(np.ones((4, 2, 3))).shape, (4, 2, 3))


def test_blender_parameters_invert_exactly():
    rng = np.random.default_rng(6)
    for size in [(640, 480), (480, 640), (1088, 1920), (100, 101)]:
        for fx_over_fy in (0.7, 1.0, 1.4):
            fy = rng.uniform(200, 2000)
            K = np.array([[fy * fx_over_fy, 0, rng.uniform(0, size[0])], [0, fy, rng.uniform(0, size[1])], [0, 0, 1]])
            params = blender_camera_parameters(K, size)
            assert params.pixel_aspect_x >= 1 and params.pixel_aspect_y >= 1
            np.testing.assert_allclose(intrinsics_from_blender(params), K, atol=1e-9)


def test_blender_matrix_world_round_trip():
    rng = np.random.default_rng(7)
    R = cv2.Rodrigues(rng.normal(size=3))[0]
    t = rng.normal(size=3)
    m = blender_matrix_world(R, t)
    np.testing.assert_allclose(m[:3, 3], -R.T @ t)
    # The Blender camera looks down its -Z axis, i.e. along OpenCV's +z.
    np.testing.assert_allclose(-m[:3, 2], R[2], atol=1e-12)
    R2, t2 = extrinsics_from_blender(m)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def test_radial_validity_limit():
    assert radial_validity_limit([-0.3, 0, 0, 0]) == pytest.approx(1 / np.sqrt(0.9), abs=1e-3)
    assert radial_validity_limit([0.1, 0.01, 0, 0]) == 10.0
