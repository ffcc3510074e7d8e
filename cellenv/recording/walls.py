"""Walls in the recordings: when to (re)draw them and their plotted series.

The writer keeps one :class:`WallDrawing` per recording.  A frame that carries a wall placement
(``Frame.walls``: the first frame of a run with walls, and after ``set_walls`` or wall motion)
replaces the walls; :meth:`WallDrawing.update` then returns the meshes to draw
(:func:`solver.walls.display.display_mesh`).  A bounded wall (Sphere, Box, Grid) is drawn whole,
once per placement.  An unbounded one (Plane, Cylinder, any other shape) is drawn in a box around
the cell, ``MARGIN_R`` cell radii wider than its bounding box on every side, and redrawn only when
the cell's bounding box comes within ``REDRAW_R`` · R of that box's side (a comparison of two
bounding boxes per frame: nothing is drawn per frame).

Series (from the producer's diagnostics ``wall_forces`` (n, 3) [Γ₀ l] and ``contact_area`` (n,) [l²],
which :meth:`.recorder.Recorder.record_simulation` adds for a scene with walls): ``wall_force_<i>``
= |F_i| and ``wall_contact_area_<i>`` per wall.
"""
from __future__ import annotations

import numpy as np

#: the drawing box of an unbounded wall: the cell's bounding box widened by this many radii R
MARGIN_R = 3.0
#: redraw when the cell's bounding box comes within this many radii of the drawing box's side
REDRAW_R = 1.0
#: lattice / segments of a drawing (solver.walls.display.display_mesh's resolution)
RESOLUTION = 64
#: translucent neutral grey (RGBA 0–255) of the walls in both viewers
WALL_COLOR = (150, 160, 175, 90)


def wall_series(diagnostics: dict, area_key: str = "contact_area") -> dict:
    """``{"wall_force_<i>": |F_i|, "wall_contact_area_<i>": A_i}`` from a frame's diagnostics (empty when
    it has no wall series or they are malformed); ``area_key``: where the wall contact areas are
    (``contact_area_walls`` in a population's frames, whose ``contact_area`` is the cells')."""
    out = {}
    f = diagnostics.get("wall_forces") if diagnostics else None
    a = diagnostics.get(area_key) if diagnostics else None
    try:
        if f is not None:
            F = np.asarray(f, dtype=float).reshape(-1, 3)
            for i, v in enumerate(np.linalg.norm(F, axis=1)):
                out[f"wall_force_{i}"] = float(v)
        if a is not None:
            for i, v in enumerate(np.asarray(a, dtype=float).reshape(-1)):
                out[f"wall_contact_area_{i}"] = float(v)
    except (TypeError, ValueError):
        return {}
    return {k: v for k, v in out.items() if np.isfinite(v)}


class WallDrawing:
    """The current walls and their drawn meshes; ``update`` says what to draw at a frame."""

    def __init__(self, resolution: int = RESOLUTION):
        self.resolution = resolution
        self.walls: tuple = ()
        self.boxes: list = []            # (lower, upper) each wall was drawn in (None: not drawn yet)
        self.changed = False             # a new placement waits to be drawn
        self.removed = 0                 # walls of the previous placement beyond the new count
        self.configs: list | None = None

    def set(self, configs: list) -> None:
        """A new placement (a list of wall config dicts)."""
        from solver.walls.shapes import wall_from_config
        walls = tuple(wall_from_config(c, f"walls[{k}]") for k, c in enumerate(configs))
        self.removed = max(len(self.walls) - len(walls), self.removed)
        self.walls = walls
        self.configs = list(configs)
        self.boxes = [None] * len(walls)
        self.changed = True

    def update(self, vertices: np.ndarray, radius: float) -> tuple[list, list]:
        """``([(i, V (M, 3), F (K, 3)), ...] to draw, [indices to clear])`` at a frame whose (cell or all cells')
        vertices are ``vertices``; ``radius`` R [l] sets the margins."""
        from solver.walls.display import bounded, display_box, display_mesh
        draw, clear = [], []
        if self.changed:
            clear = list(range(len(self.walls), len(self.walls) + self.removed))
            self.removed = 0
            self.changed = False
        if not self.walls or not len(vertices):
            return draw, clear
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        R = float(radius) if radius and np.isfinite(radius) and radius > 0 else float(np.max(hi - lo)) / 2 or 1.0
        for i, w in enumerate(self.walls):
            box = self.boxes[i]
            if box is not None and (bounded(w) or ((lo - box[0] >= REDRAW_R * R).all()
                                                   and (box[1] - hi >= REDRAW_R * R).all())):
                continue
            box = display_box(w, lo, hi, MARGIN_R * R)
            self.boxes[i] = box
            V, F = display_mesh(w, box[0], box[1], resolution=self.resolution)
            draw.append((i, V, F))
        return draw, clear


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(M, 3) unit vertex normals of a drawing: the area-weighted face normals summed per vertex
    (faces point to the free side, so the normals do)."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    out = np.empty_like(V)
    idx = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    for c in range(3):
        out[:, c] = np.bincount(idx, np.tile(n[:, c], 3), minlength=len(V))
    L = np.linalg.norm(out, axis=1)
    return out / np.where(L > 0, L, 1.0)[:, None]
