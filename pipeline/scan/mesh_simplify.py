"""Reducing a dense reconstructed surface to a triangle budget for skinning and rendering.

Marching cubes at scan resolution gives ~200k triangles for a body; the silhouettes
need far fewer, and rasterising, skinning and Blender's bone heat all cost in proportion
to the count. Quadric edge collapse (fast-simplification, a maintained wrapper of the
Fast-Quadric-Mesh-Simplification library) keeps the shape within a fraction of a
millimetre at ~30k triangles.
"""

from __future__ import annotations

import numpy as np

from ..core import PipelineError


def simplify_mesh(vertices, faces, max_faces: int = 40000) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with at most about ``max_faces`` triangles (unchanged when already smaller)."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise PipelineError("simplify_mesh needs a triangle mesh")
    if max_faces < 100:
        raise PipelineError(f"a face budget of {max_faces} is too small for a body")
    if len(faces) <= max_faces:
        return vertices, faces
    # deferred: a compiled extension loaded only when a mesh is simplified
    import fast_simplification

    reduction = 1.0 - max_faces / len(faces)
    v, f = fast_simplification.simplify(
        vertices.astype(np.float64), faces.astype(np.int32), target_reduction=reduction, agg=7
    )
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(v, dtype=float)[used], remap[np.asarray(f, dtype=np.int64)]
