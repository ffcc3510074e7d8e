"""Meshes and the geometry of (V, F): the mesh class and generators, topology tables, the half-edge
mesh used by remeshing, validity checks, and the numba kernels for areas, volumes, curvature and their
gradients.  Imports nothing else from the solver but :mod:`solver.errors`."""
from solver.mesh.mesh import Mesh, icosphere, icosphere_by_edge_length, periodic_patch

__all__ = ["Mesh", "icosphere", "icosphere_by_edge_length", "periodic_patch"]
