import cv2
import numpy as np
import pytest
from support import ASSETS
from support.scenes import actor_on_floor, box_mesh, iou, look_at

from pipeline.cameras.calibration import load_calibration
from pipeline.cameras.camera import Camera
from pipeline.core.errors import PipelineError
from pipeline.render.raster import RasterRenderer, fill_triangles


def ray_cast_box(camera, lo, hi):
    """Ground truth: pixels whose (undistorted) ray through the centre hits the box."""
    origin, d = camera.rays(camera.pixel_grid().reshape(-1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - origin) / d
        t2 = (np.asarray(hi) - origin) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = far >= np.maximum(near, 0)
    return (hit.reshape(camera.height, camera.width) * 255).astype(np.uint8)


def test_fill_matches_brute_force_point_in_triangle():
    rng = np.random.default_rng(0)
    tris = rng.uniform(-5, 45, size=(6, 3, 2))
    mask = fill_triangles(tris, (40, 30))
    u, v = np.meshgrid(np.arange(40.0), np.arange(30.0))
    expected = np.zeros((30, 40), bool)
    for tri in tris:
        # Barycentric coordinates of every pixel centre.
        m = np.array([tri[1] - tri[0], tri[2] - tri[0]]).T
        lam = np.linalg.solve(m, np.stack([u - tri[0, 0], v - tri[0, 1]], -1)[..., None])[..., 0]
        expected |= (lam[..., 0] >= 0) & (lam[..., 1] >= 0) & (lam.sum(-1) <= 1)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    np.testing.assert_array_equal(mask > 0, expected)


def test_overlapping_triangles_add_up_instead_of_cancelling():
    # cv2.fillPoly on a list uses the even-odd rule and would leave a hole here.
    big = [[0, 0], [30, 0], [0, 30]]
    small = [[2, 2], [10, 2], [2, 10]]
    mask = fill_triangles(np.array([big, small], float), (32, 32))
    assert mask[4, 4] == 255
    ref = np.zeros((32, 32), np.uint8)
    cv2.fillPoly(ref, [np.array(big), np.array(small)], 255)
    assert ref[4, 4] == 0  # the trap this module avoids


def test_shared_edges_leave_no_cracks():
    # A grid of tiny triangles covering a square: every centre inside must be set.
    g = np.linspace(0.3, 20.7, 52)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx, yy], -1)
    quads = np.stack([pts[:-1, :-1], pts[:-1, 1:], pts[1:, 1:], pts[1:, :-1]], 2).reshape(-1, 4, 2)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    mask = fill_triangles(tris, (22, 22))
    assert (mask[1:21, 1:21] == 255).all()
    assert mask[0].sum() == 0 and mask[:, 0].sum() == 0 and mask[21].sum() == 0


@pytest.mark.parametrize("dist", [[0, 0, 0, 0], [-0.28, 0.07, 0.001, -0.002, 0.0]])
def test_box_matches_ray_casting_even_with_strong_distortion(dist):
    R, t = look_at([2.5, -3.0, 1.6], [0.2, 0.3, 0.8])
    cam = Camera("c", (160, 120), [[110, 0, 83], [0, 112, 57], [0, 0, 1]], dist, R, t)
    lo, hi = [-0.6, -0.5, 0.0], [0.9, 1.1, 1.7]
    verts, faces = box_mesh(lo, hi)
    (mask,) = RasterRenderer([cam]).render(verts, faces)
    truth = ray_cast_box(cam, lo, hi)
    assert truth.mean() > 0.15 * 255
    differ = (mask > 0) != (truth > 0)
    # Only pixel centres within a hair of the true edge may disagree.
    assert differ.sum() <= 3, differ.sum()
    assert iou(mask, truth) > 0.998


def test_geometry_behind_the_camera_is_clipped():
    # A floor slab running under and behind the camera: its far part fills the lower
    # image, the part behind must not be projected through the centre into the image.
    R, t = look_at([0.0, 0.0, 1.5], [0.0, 4.0, 0.5])
    cam = Camera("c", (120, 90), [[80, 0, 60], [0, 80, 45], [0, 0, 1]], [-0.1, 0.01, 0, 0], R, t)
    lo, hi = [-3.0, -6.0, -0.1], [3.0, 8.0, 0.0]
    verts, faces = box_mesh(lo, hi)
    (mask,) = RasterRenderer([cam]).render(verts, faces)
    truth = ray_cast_box(cam, lo, hi)
    assert 0.2 < (truth > 0).mean() < 0.8
    assert ((mask > 0) != (truth > 0)).sum() <= 3
    # A mesh entirely behind the camera draws nothing.
    (empty,) = RasterRenderer([cam]).render(verts - [0, 20, 0], faces)
    assert empty.sum() == 0


def test_actor_vertices_fall_inside_their_silhouette():
    cams = load_calibration(ASSETS / "calib" / "pose2sim_Calib_scene.toml")
    verts, faces = actor_on_floor(turn_deg=30)
    renderer = RasterRenderer(cams, scale=1 / 8)
    masks = renderer.render(verts, faces)
    assert [m.shape for m in masks] == [(240, 136)] * 4
    for cam, mask in zip(renderer.cameras, masks):
        uv = np.rint(cam.project(verts)).astype(int)
        seen = cam.in_image(uv)
        assert seen.mean() > 0.5  # this rig crops the actor at the origin in some views
        uv = uv[seen]
        on = mask[uv[:, 1], uv[:, 0]] > 0
        assert on.mean() > 0.85  # the rest sit on 1-px fingers and edges at this scale
        grown = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        assert (grown[uv[:, 1], uv[:, 0]] > 0).all()
        # The person is a small part of the frame, not a smear across it.
        assert 0.01 < (mask > 0).mean() < 0.3


def test_scaled_render_agrees_with_downsampled_full_render():
    cams = load_calibration(ASSETS / "calib" / "pose2sim_Calib_scene.toml")[:1]
    verts, faces = actor_on_floor()
    (full,) = RasterRenderer(cams, scale=1 / 2).render(verts, faces)
    (small,) = RasterRenderer(cams, scale=1 / 8).render(verts, faces)
    down = cv2.resize(full, small.shape[::-1], interpolation=cv2.INTER_AREA)
    assert iou(small, (down > 127) * 255) > 0.9


def test_bad_meshes_are_reported():
    renderer = RasterRenderer([Camera("c", (10, 10), np.diag([5.0, 5.0, 1.0]))])
    with pytest.raises(PipelineError, match="face indices"):
        renderer.render(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(PipelineError, match=r"\(V, 3\)"):
        renderer.render(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(PipelineError, match="no cameras"):
        RasterRenderer([])
