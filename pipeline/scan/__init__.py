"""Scans and meshes: point-cloud and mesh files, an RBF implicit surface meshed by marching
cubes, mesh simplification, simulated scans, and body variants for acceptance runs.

Takes OBJ/PLY/XYZ files or a mesh; gives a closed, simplified surface mesh.
"""

from .mesh_simplify import simplify_mesh
from .pointcloud import read_mesh, write_obj
from .rbf_surface import RBFSurface
from .scan_simulator import parse_axis

__all__ = ["RBFSurface", "parse_axis", "read_mesh", "simplify_mesh", "write_obj"]
