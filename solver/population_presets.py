"""Named populations of cells in contact (docs/theory/many_cells.md §9).

A :class:`PopulationPreset` is the frozen description of a :class:`solver.Population`: one Scene per
cell, where each cell starts, the cell–cell contact law and the shared walls, plus a description of
what to expect and how long to run.  ``population_preset("doublet").build()`` is a ready
Population; ``population_preset("cluster", cell_adhesion=0.2, level=2)`` changes a preset's fields
(``cell_adhesion``, ``cell_range``, ``cell_friction``, ``duration``, ...) or, for a Scene field such
as ``level`` or ``gamma1``, that field of every cell's Scene.

Presets (lengths in units of the cell radius R = 1, times in τ = ξR²/Γ₀ with ξ = 0.5, Γ₀ = 1):

* ``doublet``  two cells adhering with W = 0.5 Γ₀; they relax to two truncated spheres meeting at
  the Young–Dupré angle cos φ = 1 − W/(2Γ₀) = 0.75 (φ = 41.4°).
* ``cluster``  seven cells (a hexagon around a centre) adhering with W = 0.3 Γ₀, each with the
  polarized tension Γ = Γ₀ − Γ₁ p̂·r̂ along p̂ = x̂: the cluster migrates along x̂ as a whole.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from solver.scene import Scene

_SCENE_FIELDS = {f.name for f in dataclasses.fields(Scene)}


@dataclass(frozen=True)
class PopulationPreset:
    """A named Population: ``scenes`` (k Scenes), ``centers`` ((k, 3) [l], where each cell's icosphere
    is placed), the contact law ``cell_adhesion`` W [Γ₀], ``cell_range`` δ [l], ``cell_friction``
    ξ_c [Γ₀ τ/l²], ``walls`` shared by every cell, and ``duration`` [τ], the time a run of the
    preset lasts by default.  Validated on construction (a ValueError names the field, the value and
    what is allowed); the cells' overlap is checked by :meth:`build`."""

    name: str
    description: str
    scenes: tuple
    centers: tuple
    cell_adhesion: float = 0.0
    cell_range: float = 0.1
    cell_friction: float = 0.0
    walls: tuple = ()
    duration: float = 1.0

    def __post_init__(self):
        scenes = (self.scenes,) if isinstance(self.scenes, Scene) else tuple(self.scenes)
        c = np.asarray(self.centers, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0 or not np.isfinite(c).all():
            raise ValueError(f"PopulationPreset(centers=...) has shape {c.shape}: allowed is a finite (k, 3) "
                             f"array with k >= 1")
        if len(scenes) == 1 and c.shape[0] > 1:
            scenes = scenes * c.shape[0]
        if len(scenes) != c.shape[0]:
            raise ValueError(f"PopulationPreset: {len(scenes)} scenes but {c.shape[0]} centers: allowed is one "
                             f"scene (for all) or one per center")
        for i, s in enumerate(scenes):
            if not isinstance(s, Scene):
                raise TypeError(f"PopulationPreset scenes[{i}] is a {type(s).__name__}: allowed is a solver.Scene")
        d = float(self.duration) if isinstance(self.duration, (int, float)) else float("nan")
        if not (np.isfinite(d) and d > 0):
            raise ValueError(f"PopulationPreset(duration={self.duration!r}) is invalid: allowed is a finite "
                             f"number > 0 [τ]")
        object.__setattr__(self, "scenes", scenes)
        object.__setattr__(self, "centers", tuple(tuple(float(x) for x in row) for row in c))
        object.__setattr__(self, "walls", tuple(self.walls))
        object.__setattr__(self, "duration", d)

    @property
    def k(self) -> int:
        """The number of cells."""
        return len(self.centers)

    def replace(self, **changes) -> "PopulationPreset":
        """A copy with preset fields and/or every cell's Scene fields changed (module docstring)."""
        mine = {f.name for f in dataclasses.fields(self)}
        scene_changes = {key: v for key, v in changes.items() if key not in mine}
        bad = [key for key in scene_changes if key not in _SCENE_FIELDS]
        if bad:
            raise ValueError(f"population preset {self.name!r}: unknown field(s) {', '.join(map(repr, bad))}: "
                             f"allowed are the preset's fields ({', '.join(sorted(mine))}) and the "
                             f"Scene fields applied to every cell")
        own = {key: v for key, v in changes.items() if key in mine}
        if scene_changes:
            scenes = tuple(s.replace(**scene_changes) for s in own.get("scenes", self.scenes))
            own["scenes"] = scenes
        return dataclasses.replace(self, **own)

    def build(self):
        """The :class:`solver.Population` of this preset, at time 0."""
        from solver.population import Population
        return Population(list(self.scenes), np.array(self.centers), cell_adhesion=self.cell_adhesion,
                          cell_range=self.cell_range, cell_friction=self.cell_friction, walls=self.walls)


def _cell(**kw) -> Scene:
    """A cell of radius 1 with small bending (√(κ/Γ₀) ≪ R), ALE mesh motion."""
    base = dict(radius=1.0, level=3, gamma0=1.0, gamma1=0.0, kappa=0.005, xi=0.5, mesh_motion="ale")
    base.update(kw)
    return Scene(**base)


def hexagonal_cluster(k: int, spacing: float) -> np.ndarray:
    """(k, 3) centres of k ≤ 19 cells packed in the z = 0 plane: a centre, then the hexagonal rings
    (k = 2: a pair; 3: a triangle; 4: a rhombus; 7: a hexagon around a centre)."""
    if not (isinstance(k, (int, np.integer)) and 1 <= k <= 19):
        raise ValueError(f"hexagonal_cluster(k={k!r}): allowed is an int in 1..19")
    pts = [(0.0, 0.0)]
    for ring in (1, 2):
        corners = [np.array([np.cos(t), np.sin(t)]) * ring for t in np.arange(6) * np.pi / 3]
        for j in range(6):
            a, b = corners[j], corners[(j + 1) % 6]
            for s in range(ring):
                pts.append(tuple(a + (b - a) * s / ring))
    order = sorted(range(len(pts)), key=lambda i: (round(np.hypot(*pts[i]), 6), i))
    xy = np.array([pts[i] for i in order[:k]]) * spacing
    if k == 3:                      # the triangle, not a bent row
        xy = np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]]) * spacing
    if k == 4:                      # the rhombus of two triangles
        xy = np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2], [0.5, -np.sqrt(3) / 2]]) * spacing
    return np.c_[xy, np.zeros(k)]


def _presets() -> dict[str, PopulationPreset]:
    from solver.physics.doublet import doublet_shape
    W_d, delta_d = 0.5, 0.25
    d = doublet_shape(W_d)
    W_c, delta_c, gamma1 = 0.3, 0.15, 0.2
    return {
        "doublet": PopulationPreset(
            name="doublet", scenes=(_cell(), _cell()), centers=((0.0, 0.0, 0.0), (2.0 + 0.6 * delta_d, 0.0, 0.0)),
            cell_adhesion=W_d, cell_range=delta_d, duration=4.0,
            description=f"Two cells (R = 1, 642 vertices each) adhering with W = {W_d:g} Γ₀, range δ = {delta_d:g}: "
                        f"they flatten against each other into two truncated spheres meeting at the "
                        f"Young–Dupré angle cos φ = 1 − W/(2Γ₀) = {d['cos_phi']:g} (φ = {d['phi_deg']:.1f}°), the "
                        f"contact disc growing to radius ρ sin φ = {d['disc']:.3f} and the doublet shrinking "
                        f"from length 4 to 2ρ(1 + cos φ) = {d['length']:.3f} (docs/theory/many_cells.md §7); on 642 "
                        f"vertices the growing contact disc stops where the mesh pins it, a few degrees short of φ "
                        f"(φ ≈ 39.5° from 2 τ on; the advancing angle of §11)."),
        "cluster": PopulationPreset(
            name="cluster", scenes=(_cell(gamma1=gamma1, polarity=(1.0, 0.0, 0.0)),),
            centers=tuple(map(tuple, hexagonal_cluster(7, 2.0 + 0.6 * delta_c))),
            cell_adhesion=W_c, cell_range=delta_c, duration=3.0,
            description=f"Seven adhering cells (R = 1, 642 vertices each; W = {W_c:g} Γ₀, δ = {delta_c:g}), a "
                        f"hexagon around a centre, each with the polarized tension Γ = Γ₀ − Γ₁ p̂·r̂ "
                        f"(Γ₁ = {gamma1:g}, p̂ = x̂): the cells flatten against their neighbours and the "
                        f"cluster migrates along x̂ as one body, at about the lone cell's "
                        f"2Γ₁R/(ξR²) = {2 * gamma1 / 0.5:g} l/τ, within a few per cent (docs/theory/many_cells.md §12)."),
    }


#: the named population presets (:func:`population_preset`)
POPULATION_PRESETS: dict[str, PopulationPreset] = _presets()


def population_preset(name: str, **overrides) -> PopulationPreset:
    """The population preset ``name`` (``doublet``, ``cluster``), with ``overrides`` applied
    (:meth:`PopulationPreset.replace`: preset fields, or Scene fields of every cell)."""
    if name not in POPULATION_PRESETS:
        raise ValueError(f"unknown population preset {name!r}: allowed are {', '.join(POPULATION_PRESETS)}")
    p = POPULATION_PRESETS[name]
    return p.replace(**overrides) if overrides else p
