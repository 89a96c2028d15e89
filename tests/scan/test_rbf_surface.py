"""RBF implicit surfaces: accuracy on known shapes, topology, closedness, robustness, CLI."""

from __future__ import annotations

import numpy as np
import pytest
from support import assert_refused, run_cli

from pipeline.core.errors import PipelineError
from pipeline.scan import rbf_surface as rbf
from pipeline.scan.pointcloud import read_mesh, read_point_cloud

# Body-scale tolerances: a 1.8 m actor with 1–2 mm error is about 0.1 % of its size.
RADIUS = 0.25


def sphere_points(n, noise, rng):
    p = rng.normal(size=(n, 3))
    return RADIUS * p / np.linalg.norm(p, axis=1, keepdims=True) + rng.normal(0, noise, (n, 3))


def torus_points(n, noise, rng, big=0.3, small=0.1):
    u, v, w = rng.uniform(0, 2 * np.pi, 4 * n), rng.uniform(0, 2 * np.pi, 4 * n), rng.random(4 * n)
    keep = w < (big + small * np.cos(v)) / (big + small)  # uniform in area
    u, v = u[keep][:n], v[keep][:n]
    p = np.stack(
        [(big + small * np.cos(v)) * np.cos(u), (big + small * np.cos(v)) * np.sin(u), small * np.sin(v)], axis=-1
    )
    return p + rng.normal(0, noise, p.shape)


def torus_distance(p, big=0.3, small=0.1):
    return np.abs(np.hypot(np.hypot(p[:, 0], p[:, 1]) - big, p[:, 2]) - small)


def euler_characteristic(vertices, faces):
    return len(vertices) - len(faces) * 3 // 2 + len(faces)


def test_ellipsoid_with_noise_and_outliers_is_closed_outward_and_accurate():
    rng = np.random.default_rng(0)
    axes = np.array([1.0, 0.7, 0.5]) * RADIUS
    p = sphere_points(4000, 0.0, rng) / RADIUS * axes + rng.normal(0, 1e-3, (4000, 3))
    strays = rng.uniform(-1.3 * axes, 1.3 * axes, (40, 3))
    strays = strays[np.linalg.norm(strays / axes, axis=1) > 1.15]  # clearly off the surface
    surface = rbf.RBFSurface().fit(np.vstack([p, strays]))
    vertices, faces = surface.mesh()
    assert rbf.is_watertight(faces)
    assert euler_characteristic(vertices, faces) == 2
    assert rbf.signed_volume(vertices, faces) > 0
    # algebraic distance scaled to the ellipsoid: a good proxy for small errors
    radial = np.linalg.norm(vertices / axes, axis=1)
    error = np.abs(radial - 1) * np.linalg.norm(vertices, axis=1) / radial
    assert error.mean() < 1.5e-3 and error.max() < 8e-3  # no blobs from the strays
    assert surface.n_removed_ >= 0.8 * len(strays)
    assert surface.fit_error_max_ < 0.01 and surface.evaluation_error_max_ < 0.01
    assert surface.evaluate([[0, 0, 0]])[0] < 0 < surface.evaluate([[0.5, 0, 0]])[0]


def test_torus_keeps_its_hole():
    rng = np.random.default_rng(1)
    vertices, faces = rbf.reconstruct_mesh(torus_points(4000, 1e-3, rng))
    assert rbf.is_watertight(faces)
    assert euler_characteristic(vertices, faces) == 0  # genus one
    d = torus_distance(vertices)
    assert d.mean() < 1.5e-3 and d.max() < 6e-3


def test_randomly_flipped_normals_are_oriented_outwards():
    rng = np.random.default_rng(2)
    p = sphere_points(3000, 0.0, rng)
    normals, neighbours = rbf.estimate_normals(p, 12)
    normals *= rng.choice([-1.0, 1.0], len(p))[:, None]
    oriented = rbf.orient_normals(p, normals, neighbours)
    outward = np.einsum("ij,ij->i", oriented, p / RADIUS)
    assert np.all(outward > 0.95)


def test_given_normals_are_used_and_inward_ones_turned_out():
    rng = np.random.default_rng(5)
    p = sphere_points(3000, 0.0, rng)
    surface = rbf.RBFSurface().fit(p, -p / RADIUS)
    assert np.all(np.einsum("ij,ij->i", surface.normals_, surface.points_) > 0)
    assert surface.evaluate([[0, 0, 0]])[0] < 0
    with pytest.raises(PipelineError, match="normals must be"):
        rbf.RBFSurface().fit(p, p[:10])


def test_outliers_are_removed_and_surface_points_kept():
    rng = np.random.default_rng(3)
    p = sphere_points(3000, 5e-4, rng)
    strays = rng.uniform(-0.4, 0.4, (300, 3))
    strays = strays[np.abs(np.linalg.norm(strays, axis=1) - RADIUS) > 0.05]
    keep = rbf.remove_outliers(np.vstack([p, strays]))
    assert keep[: len(p)].mean() > 0.99
    assert keep[len(p) :].mean() < 0.05


def test_watertight_check_catches_holes_and_flipped_faces():
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert rbf.is_watertight(tet)
    assert not rbf.is_watertight(tet[:3])
    flipped = tet.copy()
    flipped[0] = flipped[0, ::-1]
    assert not rbf.is_watertight(flipped)
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert rbf.signed_volume(vertices, tet) == pytest.approx(1 / 6)


def test_too_few_or_bad_points_are_refused():
    with pytest.raises(PipelineError, match="at least"):
        rbf.RBFSurface().fit(np.random.default_rng(0).normal(size=(20, 3)))
    bad = np.zeros((100, 3))
    bad[5, 1] = np.nan
    with pytest.raises(PipelineError, match="NaN"):
        rbf.RBFSurface().fit(bad)


def test_cli_scans_and_reconstructs_a_decimated_actor(tmp_path, assets):
    scan = tmp_path / "scan.ply"
    out = tmp_path / "actor.obj"
    proc = run_cli(
        "actor",
        "simulate-scan",
        assets / "actors" / "female.obj",
        "--out",
        scan,
        "--points",
        8000,
        "--noise-mm",
        2,
        "--outliers",
        0.002,
        "--seed",
        1,
    )
    assert proc.returncode == 0, proc.stderr
    assert "up +Y, front +Z" in proc.stdout
    cloud = read_point_cloud(scan)
    assert 6000 < len(cloud) < 10000 and cloud.normals is None

    proc = run_cli("actor", "reconstruct", scan, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "fitting error (eq. 9)" in proc.stdout and "evaluation error (eq. 10)" in proc.stdout
    assert "watertight" in proc.stdout
    vertices, faces = read_mesh(out)
    assert rbf.is_watertight(faces) and rbf.signed_volume(vertices, faces) > 0
    truth, _ = read_mesh(assets / "actors" / "female.obj")
    assert np.allclose(vertices.min(axis=0), truth.min(axis=0), atol=0.03)
    assert np.allclose(vertices.max(axis=0), truth.max(axis=0), atol=0.03)

    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n2\n")
    proc = run_cli("actor", "reconstruct", bad, "--out", out, "--overwrite")
    assert proc.returncode == 2
    assert "bad.ply" in proc.stderr and "Traceback" not in proc.stderr
    assert read_mesh(out)[0].shape == vertices.shape  # the failed run left the mesh as it was


def test_cli_scan_and_mesh_files_are_replaced_only_with_overwrite(tmp_path, assets):
    scan, mesh = tmp_path / "scan.ply", tmp_path / "mesh.obj"
    for path in (scan, mesh):
        path.write_text("the user's file")
    body = assets / "actors" / "female.obj"
    simulate = ("actor", "simulate-scan", body, "--points", 2000)
    assert_refused(run_cli(*simulate, "--out", scan), "scan.ply exists", "--overwrite")
    assert_refused(run_cli("actor", "reconstruct", body, "--out", mesh), "mesh.obj exists", "--overwrite")
    assert scan.read_text() == mesh.read_text() == "the user's file"
    assert_refused(run_cli(*simulate, "--out", tmp_path), "is a folder, expected a file")
    assert_refused(run_cli(*simulate, "--out", tmp_path / "s.ply", "--outliers", "1"), "argument --outliers:")
    assert_refused(run_cli(*simulate, "--out", tmp_path / "s.ply", "--points", "5"), "argument --points:")
    proc = run_cli(*simulate, "--out", scan, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert 1000 < len(read_point_cloud(scan)) < 4000
