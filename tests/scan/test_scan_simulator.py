"""The laser-scan simulator: exact first hits, occlusion, noise, outliers, axes."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import PipelineError
from pipeline.scan import scan_simulator as sim
from pipeline.scan.pointcloud import read_mesh


def box(lo, hi):
    """Closed, outward-oriented box mesh."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    vertices = lo + corners * (hi - lo)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return vertices, np.array(faces)


def two_boxes():
    """A tall box with a small one hidden right behind it (seen from +Z)."""
    v1, f1 = box([-0.3, -0.9, -0.1], [0.3, 0.9, 0.1])
    v2, f2 = box([-0.1, -0.2, -0.4], [0.1, 0.2, -0.2])
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def test_noise_free_hits_lie_exactly_on_the_surface_and_respect_occlusion():
    vertices, faces = two_boxes()
    scan = sim.simulate_scan(
        vertices, faces, views="front", up=[0, 1, 0], front=[0, 0, 1], n_points=5000, noise_mm=0, outliers=0
    )
    p = scan.points
    assert 3500 < len(p) < 6500
    on_big = np.isclose(np.abs(p / [0.3, 0.9, 0.1]).max(axis=1), 1.0, atol=1e-9)
    assert on_big.all()  # the hidden box is never hit
    assert np.all(p[:, 2] > -0.1 - 1e-9)
    back = sim.simulate_scan(
        vertices, faces, views="back", up=[0, 1, 0], front=[0, 0, 1], n_points=5000, noise_mm=0, outliers=0
    )
    assert np.any(back.points[:, 2] < -0.39)  # seen from behind, it is


def test_range_noise_is_along_the_ray_with_the_requested_size():
    vertices, faces = box([-0.5, -0.9, -0.05], [0.5, 0.9, 0.05])
    scan = sim.simulate_scan(
        vertices, faces, views="front", up=[0, 1, 0], front=[0, 0, 1], n_points=20000, noise_mm=2.0, outliers=0, seed=4
    )
    front = np.abs(scan.points[:, 2] - 0.05) < 0.02
    ray = scan.points[front] - scan.scanners[0]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    # range error = depth error / cos(angle between the ray and the face normal)
    range_error = (scan.points[front, 2] - 0.05) / -ray[:, 2]
    assert 1.8e-3 < range_error.std() < 2.2e-3
    assert abs(range_error.mean()) < 1e-4


def test_outlier_fraction_and_reproducibility():
    vertices, faces = box([-0.3, -0.9, -0.1], [0.3, 0.9, 0.1])
    a = sim.simulate_scan(vertices, faces, n_points=20000, noise_mm=0, outliers=0.01, seed=2)
    b = sim.simulate_scan(vertices, faces, n_points=20000, noise_mm=0, outliers=0.01, seed=2)
    assert np.array_equal(a.points, b.points)
    off = np.abs(np.abs(a.points / [0.3, 0.9, 0.1]).max(axis=1) - 1.0) > 1e-6
    assert a.n_outliers == pytest.approx(0.01 * len(a.points), rel=0.1)
    assert 0.5 * a.n_outliers <= off.sum() <= a.n_outliers
    assert set(np.unique(a.view)) == {0, 1}


def test_axes_are_detected_for_y_up_and_z_up_actors(assets):
    vertices, faces = read_mesh(assets / "actors" / "male.obj")
    up, front = sim.detect_up_front(vertices, faces)
    assert sim.axis_name(up) == "+Y" and sim.axis_name(front) == "+Z"
    z_up = vertices @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]).T  # Y-up → Blender Z-up
    up, front = sim.detect_up_front(z_up, faces)
    assert sim.axis_name(up) == "+Z" and abs(front[1]) == 1


def test_views_and_axes_parse_or_fail_clearly():
    assert sim.parse_views("front, back,45") == [0.0, 180.0, 45.0]
    assert np.array_equal(sim.parse_axis("-z"), [0, 0, -1])
    with pytest.raises(PipelineError, match="bad view 'top'"):
        sim.parse_views("front,top")
    with pytest.raises(PipelineError, match="bad axis"):
        sim.parse_axis("W")
    vertices, faces = box([-0.3, -0.9, -0.1], [0.3, 0.9, 0.1])
    with pytest.raises(PipelineError, match="inside or behind"):
        sim.simulate_scan(vertices, faces, distance=0.05)
