"""Geometric primitives shared by the rooms above (walls, contact): the closest point of a triangle
(:mod:`~solver.primitives.closest`)."""
