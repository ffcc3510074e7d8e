"""Walls: rigid confinement as scene data (shapes), their signed distances (numba kernels), the
contact law φ(d), the crossing checks and wall motion in time.  The contact *term* that acts on the membrane is
:mod:`solver.physics.walls`; the theory is docs/theory/confinement.md."""
from solver.walls.motion import WallMotion, motion_from_config
from solver.walls.shapes import WALL_TYPES, Box, Cylinder, Grid, Plane, Pore, Sphere, wall_from_config

__all__ = ["WALL_TYPES", "Box", "Cylinder", "Grid", "Plane", "Pore", "Sphere", "WallMotion", "motion_from_config",
           "wall_from_config"]
