"""cellenv's membrane solver: a non-conservative viscous fluid membrane on a closed triangle mesh.

Pure numerics (numpy, scipy, numba); knows nothing of gymnasium, rerun or mcap.

Quick start::

    import solver
    scene = solver.preset("migration", level=3)
    sim = solver.Simulation(scene)
    sim.run(t_end=5.0)
    sim.vertices, sim.faces, sim.velocities, sim.diagnostics()
"""
from solver.errors import (EnergyIncreaseError, IllPosedWarning, InvertedFaceError, LinearSolveError, MeshError, NonFiniteError,
                     OscillationError, RegulatorError, SolverError, VolumeCollapseError)
from solver.physics.flows import CallableFlow, NoFlow, ShearFlow, UniformFlow
from solver.stepping.integrate import StabilityWarning
from solver.mesh.mesh import Mesh, icosphere, icosphere_by_edge_length, periodic_patch
from solver.scene import PRESETS, Scene, preset
from solver.simulation import Simulation, build_mesh
from solver.population import CellError, Population
from solver.population_presets import POPULATION_PRESETS, PopulationPreset, population_preset
from solver.physics.tension import PolarizedTension, UniformTension, VertexTension
from solver.walls import Box, Cylinder, Grid, Plane, Sphere
from solver.physics.term import Energies, Term, TermGeometry, register_term

__version__ = "0.2.0"

__all__ = [
    "Box", "Cylinder", "Grid", "Plane", "Sphere",
    "CallableFlow", "CellError", "Population", "POPULATION_PRESETS", "PopulationPreset", "population_preset", "Energies", "EnergyIncreaseError", "IllPosedWarning", "InvertedFaceError",
    "LinearSolveError", "Mesh", "MeshError",
    "NoFlow", "NonFiniteError", "OscillationError", "PRESETS", "RegulatorError", "PolarizedTension", "Scene", "ShearFlow",
    "Simulation", "SolverError", "StabilityWarning", "Term", "TermGeometry", "UniformFlow", "UniformTension", "VertexTension",
    "VolumeCollapseError", "build_mesh", "icosphere", "icosphere_by_edge_length", "periodic_patch", "preset", "register_term",
]
