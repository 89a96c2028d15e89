import numpy as np
import pytest
from skimage.measure import marching_cubes

from pipeline.core.errors import PipelineError
from pipeline.scan.mesh_simplify import simplify_mesh


def _sphere(n=80):
    g = np.linspace(-1.2, 1.2, n)
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    verts, faces, _, _ = marching_cubes(np.sqrt(x**2 + y**2 + z**2) - 1.0, 0.0, spacing=(g[1] - g[0],) * 3)
    return verts - 1.2, faces


def test_simplified_sphere_keeps_its_shape_within_budget():
    verts, faces = _sphere()
    assert len(faces) > 20000
    v, f = simplify_mesh(verts, faces, max_faces=3000)
    assert len(f) <= 3100 and f.max() < len(v) and f.min() >= 0
    radius = np.linalg.norm(v, axis=1)
    assert np.abs(radius - 1.0).max() < 0.02
    # Still closed: every edge is shared by two triangles.
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.mean(counts == 2) > 0.99


def test_small_mesh_is_left_alone_and_bad_budget_refused():
    verts, faces = _sphere(20)
    v, f = simplify_mesh(verts, faces, max_faces=10**6)
    assert v is not None and len(f) == len(faces)
    with pytest.raises(PipelineError):
        simplify_mesh(verts, faces, max_faces=10)
