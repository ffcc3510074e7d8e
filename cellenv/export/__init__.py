"""Mesh interop with the field's other tools: ParaView series (:mod:`.paraview`) and mesh files
read and written through meshio (:mod:`.mesh_io`)."""
from .mesh_io import read_mesh, write_mesh
from .paraview import export_paraview, export_population_paraview

__all__ = ["export_paraview", "export_population_paraview", "read_mesh", "write_mesh"]
