"""Confinement validation (``cellenv validate confinement``; docs/theory/confinement.md §6).

Rows:

* ``plates``     (a) a non-adhesive cell squeezed between plates at two gaps: the force on a plate
                 and the equator radius against the constant-mean-curvature solution at the measured
                 volume and the effective gap h − 2d₀ (d₀ the barrier's resting distance under the
                 measured pressure); (c) the plate force against −dE/dh from the energies at the
                 neighbouring gaps h ± Δh; zero wall crossings.
* ``adhesion``   (b) a cell spreading on an adhesive plane at two adhesion energies W: the contact
                 angle from the cap's height and volume against Young–Dupré cos θ = W/Γ − 1.
* ``channel``    (d) a polarized cell migrating in a channel narrower than itself: the summed force
                 on the cell (Σ_i ζ_i v_i = Σ_i F_i, friction with the walls included) vanishes
                 relative to the friction forces themselves; (e) its speed against the channel radius
                 and the contact friction ξ_w/ξ (series for docs/confinement-channel-speed.png).

The squeezes move the plates in by :func:`squeeze` (never more than a third of the smallest gap
per move) and relax at the target gap.
"""
from __future__ import annotations

import math

import numpy as np

from solver.scene import Scene
from solver.simulation import Simulation
from solver.validation.confinement_analytic import cap_cos_angle, plate_squeeze, young_dupre_cos
from solver.validation.result import CaseResult
from solver.walls.law import WELL_POSITION, equilibrium_distance
from solver.walls.shapes import Cylinder, Plane


def plates_scene(level=3, radius=10.0, wall_range=0.5, kappa=0.1, **kw) -> Scene:
    """A cell between two plates at the edge of the barrier's range (z = ±(R + x₀δ)); non-adhesive."""
    z = radius + WELL_POSITION * wall_range
    return Scene(name="plates", radius=radius, level=level, kappa=kappa, xi=0.5, gamma0=1.0,
                 dt_control="displacement", wall_range=wall_range,
                 walls=(Plane((0, 0, -z), (0, 0, 1)), Plane((0, 0, z), (0, 0, -1))), **kw)


def plate_walls(h):
    return (Plane((0, 0, -h / 2), (0, 0, 1)), Plane((0, 0, h / 2), (0, 0, -1)))


def squeeze(sim: Simulation, h: float, rate: float = 0.2, relax: float = 0.0, chunk: int = 5) -> None:
    """Move the two plates of ``sim`` symmetrically to the gap ``h`` at ``rate`` [l/τ] per plate
    (each move at most a third of the smallest vertex–plate gap), then relax for ``relax`` τ."""
    z = sim.scene.walls[1].point[2]
    while z > h / 2 + 1e-12:
        t0 = sim.time
        sim.step(chunk)
        gap = float(sim._wall_term().distances(np.asarray(sim.vertices)).min())
        z = max(h / 2, z - min(rate * (sim.time - t0), gap / 3.0))
        sim.set_walls(plate_walls(2 * z))
    if relax > 0:
        sim.run(t_end=sim.time + relax)


def _plate_state(sim):
    x = np.asarray(sim.vertices)
    F = sim.wall_forces()
    s = sim.scene
    dp = sim.pi0 * sim.v_ref / sim.volume
    h = s.walls[1].point[2] - s.walls[0].point[2]
    d0 = equilibrium_distance(dp, s.wall_range, s.wall_adhesion)
    return dict(force=0.5 * (F[1, 2] - F[0, 2]), r_m=float(np.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2).max()),
                volume=sim.volume, pressure=dp, h=h, h_eff=h - 2 * d0, energy=sim.energies.total,
                crossings=sim.wall_crossings())


def case_plates(levels=None, overrides=(), gaps=(16.0, 13.0), relax=100.0, dh=0.25):
    """(a) plate force and equator radius vs the CMC squeeze; (c) F vs −dE/dh (module docstring)."""
    levels = levels or [3]
    res = CaseResult("plates")
    for L in levels:
        base = plates_scene(level=L).with_overrides(list(overrides))
        for h in gaps:
            sim = Simulation(base)
            squeeze(sim, h, relax=relax)
            st = _plate_state(sim)
            cmc = plate_squeeze(st["h_eff"], st["volume"], base.gamma0)
            n = sim.mesh.n_vertices
            res.add(L, n, f"plate_force h={h:g}", st["force"], cmc["force"], tolerance=0.05)
            res.add(L, n, f"equator_radius h={h:g}", st["r_m"], cmc["r_m"], tolerance=0.01)
            res.add(L, n, f"pressure h={h:g}", st["pressure"], cmc["pressure"], tolerance=0.01)
            res.add(L, n, f"wall_crossings h={h:g}", st["crossings"], 0, tolerance=0, error_kind="absolute")
            # (c) −dE/dh by central differences of the relaxed energies at h ± dh
            energies = []
            for hh in (h + dh, h - dh):
                s2 = Simulation(base)
                s2._x[:] = sim.vertices          # start from the relaxed state at h
                s2._geom = s2._geometry(s2._x, s2._A, s2._normals, check_flips=False)
                s2._v = None
                s2.set_walls(plate_walls(h))
                squeeze_to = hh
                if hh > h:
                    s2.set_walls(plate_walls(hh))
                    s2.run(t_end=relax / 2)
                else:
                    squeeze(s2, squeeze_to, relax=relax / 2)
                energies.append(s2.energies.total)
            res.add(L, n, f"force_vs_-dE/dh h={h:g}", st["force"], -(energies[0] - energies[1]) / (2 * dh),
                    tolerance=0.03)
            res.series.setdefault("states", []).append({**st, "level": L, "cmc": cmc})
    return res
