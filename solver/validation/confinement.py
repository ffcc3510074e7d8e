"""Confinement validation (``cellenv validate confinement``; docs/theory/confinement.md §6).

Rows:

* ``plates``     (a) a non-adhesive cell squeezed between plates at two gaps: the force on a plate
                 and the equator radius against the constant-mean-curvature solution at the measured
                 volume and the effective gap h − 2d₀ (d₀ the barrier's resting distance under the
                 measured pressure); (c) the plate force against −dE/dh from the energies at the
                 neighbouring gaps h ± Δh; zero wall crossings.
* ``plates-moving``  the ``plates`` preset: plates moved in over time (Scene.wall_motion) to the gap
                 h = 0.7·2R and held; the relaxed plate force, equator radius and pressure against the
                 same CMC squeeze at the final gap; zero wall crossings, counted every step.
* ``adhesion``   (b) a cell spread on an adhesive plane at two adhesion energies W, range δ = 3: the
                 apparent contact angle at two levels against the soft-law continuum at the measured
                 pressure and, with the continuum's finite-δ shift, against Young–Dupré
                 cos θ = W/Γ − 1 (:mod:`solver.validation.confinement_adhesion`,
                 :mod:`solver.validation.adhesion_profile`).
* ``channel``    (d) a polarized cell migrating in a channel narrower than itself: the summed force
                 on the cell (Σ_i ζ_i v_i = Σ_i F_i, friction with the walls included) vanishes
                 relative to the friction forces themselves; (e) its speed against the channel radius
                 and the contact friction ξ_w/ξ (series for docs/confinement-channel-speed.png).

The squeezes move the plates in by :func:`squeeze` (never more than a third of the smallest gap
per move) and relax at the target gap.
"""
from __future__ import annotations


import numpy as np

from solver.scene import Scene
from solver.simulation import Simulation
from solver.validation.confinement_adhesion import adhesion_scene, apparent_angle, case_adhesion  # noqa: F401
from solver.validation.confinement_analytic import plate_squeeze
from solver.validation.result import CaseResult
from solver.walls.law import WELL_POSITION, equilibrium_distance
from solver.walls.shapes import Cylinder, Plane


def plates_scene(level=3, radius=10.0, wall_range=0.5, kappa=0.1, **kw) -> Scene:
    """A cell between two plates at the edge of the barrier's range (z = ±(R + x₀δ)); non-adhesive."""
    z = radius + WELL_POSITION * wall_range
    kw = {"dt_control": "displacement", "xi": 0.5, **kw}
    return Scene(name="plates", radius=radius, level=level, kappa=kappa, gamma0=1.0, wall_range=wall_range,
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
    h = sim.walls[1].point[2] - sim.walls[0].point[2]       # where the plates stand now (moving walls)
    d0 = equilibrium_distance(dp, s.wall_range, s.wall_adhesion)
    return dict(force=0.5 * (F[1, 2] - F[0, 2]), r_m=float(np.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2).max()),
                volume=sim.volume, pressure=dp, h=h, h_eff=h - 2 * d0, energy=sim.energies.total,
                crossings=sim.wall_crossings())


def case_plates(levels=None, overrides=(), gaps=(16.0, 13.0), relax=40.0, dh=0.25, energy_check=True):
    """(a) plate force, equator radius and pressure vs the CMC squeeze at each gap; (c) the force vs
    −dE/dh from the relaxed energies at h ∓ dh (the same cell squeezed on, then let out)."""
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
            crossings = st["crossings"]
            if energy_check:
                squeeze(sim, h - dh, relax=relax)
                e_in = sim.energies.total
                crossings += sim.wall_crossings()
                sim.set_walls(plate_walls(h + dh))          # letting the plates out is always allowed
                sim.run(t_end=sim.time + relax)
                e_out = sim.energies.total
                crossings += sim.wall_crossings()
                res.add(L, n, f"force_vs_-dE/dh h={h:g}", st["force"], -(e_out - e_in) / (2 * dh), tolerance=0.02)
            res.add(L, n, f"wall_crossings h={h:g}", crossings, 0, tolerance=0, error_kind="absolute")
            res.series.setdefault("states", []).append({**st, "level": L, "cmc": cmc})
    return res


def case_confinement_fast(levels=None, overrides=()):
    """The fast rows of the default ``cellenv validate``: one plate gap (CMC force, radius, pressure,
    crossings) at level 3."""
    res = case_plates(levels, overrides, gaps=(14.0,), energy_check=False)
    res.case = "confinement-fast"
    for r in res.rows:
        r["case"] = res.case
    return res


def case_confinement(levels=None, overrides=()):
    """``cellenv validate confinement``: plates (a, c), adhesion (b), channel (d, e)."""
    out = CaseResult("confinement")
    for part in (case_plates(levels, overrides), case_plates_moving(levels, overrides),
                 case_adhesion(levels, overrides), case_channel(levels, overrides)):
        for r in part.rows:
            r["case"] = "confinement"
            r["quantity"] = f"{part.case}: {r['quantity']}"
        out.rows.extend(part.rows)
        out.series[part.case] = part.series
    return out


def channel_scene(channel_radius=8.0, level=3, radius=10.0, wall_range=0.5, wall_friction=0.5, gamma1=0.4,
                  **kw) -> Scene:
    """A polarized cell (p̂ = x̂) in a cylindrical channel along x; the channel starts at the cell's
    radius + x₀δ and :func:`narrow` brings it to ``channel_radius``."""
    kw = {"dt_control": "displacement", "xi": 0.5, "mesh_motion": "ale", **kw}
    return Scene(name="channel", radius=radius, level=level, gamma1=gamma1, polarity=(1.0, 0.0, 0.0),
                 wall_range=wall_range, wall_friction=wall_friction,
                 walls=(Cylinder(radius + WELL_POSITION * wall_range, (1, 0, 0)),), **kw)


def narrow(sim: Simulation, channel_radius: float, rate: float = 0.2, chunk: int = 5) -> None:
    """Shrink the channel of ``sim`` to ``channel_radius`` at ``rate`` [l/τ] (each move at most a third
    of the smallest vertex–wall gap)."""
    wall = sim.scene.walls[0]
    r = wall.radius
    if channel_radius > r:                       # widening is always allowed
        sim.set_walls((Cylinder(channel_radius, wall.axis, wall.point, wall.inside),))
    while r > channel_radius + 1e-12:
        t0 = sim.time
        sim.step(chunk)
        gap = float(sim._wall_term().distances(np.asarray(sim.vertices)).min())
        r = max(channel_radius, r - min(rate * (sim.time - t0), gap / 3.0))
        sim.set_walls((Cylinder(r, wall.axis, wall.point, wall.inside),))


def channel_speed(scene, channel_radius, t_settle=30.0, t_measure=20.0):
    """(speed along x̂ [l/τ], force-balance figures, sim) of a cell migrating in a channel."""
    sim = Simulation(scene)
    narrow(sim, channel_radius)
    sim.run(t_end=sim.time + t_settle)
    c0, t0 = sim.centroid, sim.time
    sim.run(t_end=sim.time + t_measure)
    speed = float((sim.centroid - c0)[0] / (sim.time - t0))
    v = sim.velocities
    zeta = sim._state_friction()
    zeta = scene.xi * sim.vertex_areas if zeta is None else zeta
    fr = zeta[:, None] * v                          # friction force of each vertex (no flow)
    scale = float(np.linalg.norm(fr, axis=1).sum())
    net = fr.sum(axis=0)
    return speed, dict(net_axial=abs(float(net[0])) / scale, net=float(np.linalg.norm(net)) / scale,
                       contact_area=float(sim.contact_area()[0]), crossings=sim.wall_crossings()), sim


def case_channel(levels=None, overrides=(), radii=(8.0, 9.0), frictions=(0.0, 0.5, 2.0)):
    """(d) force-free migration in a channel; (e) speed vs channel radius and ξ_w/ξ (module docstring)."""
    from solver.validation import analytic
    levels = levels or [3]
    res = CaseResult("channel")
    for L in levels:
        base = channel_scene(level=L).with_overrides(list(overrides))
        free = analytic.migration_speed(base.gamma1, base.xi, base.radius, base.zeta_s)
        rows = []
        for rc in radii:
            for xw in frictions:
                scene = base.replace(wall_friction=xw)
                speed, bal, sim = channel_speed(scene, rc)
                n = sim.mesh.n_vertices
                tag = f"R_c={rc:g} xi_w/xi={xw / base.xi:g}"
                res.add(L, n, f"net_axial_friction {tag}", bal["net_axial"], 0.0, tolerance=1e-9,
                        error_kind="absolute")
                res.add(L, n, f"wall_crossings {tag}", bal["crossings"], 0, tolerance=0, error_kind="absolute")
                res.add(L, n, f"speed/free {tag}", speed / free, 1.0)
                rows.append(dict(channel_radius=rc, xi_w=xw, speed=speed, **bal))
        # a channel wider than the cell: the free cell's closed form
        wide = base.replace(walls=(Cylinder(base.radius + 3.0, (1, 0, 0)),))
        speed, bal, sim = channel_speed(wide, base.radius + 3.0, t_settle=5.0)
        res.add(L, sim.mesh.n_vertices, "speed wide channel (no contact)", speed, free, tolerance=0.02)
        res.series.setdefault("runs", []).extend(rows)
        res.series["free_speed"] = free
    return res


def case_plates_moving(levels=None, overrides=(), t_end=40.0):
    """The ``plates`` preset (plates driven in to h = 0.7·2R by Scene.wall_motion, then held) relaxed
    to ``t_end``: plate force, equator radius and pressure vs the CMC squeeze at the final gap and
    the measured volume; wall crossings counted at every step (0)."""
    from solver.scene import preset
    levels = levels or [3]
    res = CaseResult("plates-moving")
    for L in levels:
        scene = preset("plates", level=L).with_overrides(list(overrides))
        sim = Simulation(scene)
        crossings = [0]

        def count(s):
            crossings[0] += s.wall_crossings()

        sim.run(t_end=t_end, observer=count, every=1)
        st = _plate_state(sim)
        cmc = plate_squeeze(st["h_eff"], st["volume"], scene.gamma0)
        n = sim.mesh.n_vertices
        h = st["h"]
        res.add(L, n, f"plate_force h={h:g} (moved in)", st["force"], cmc["force"], tolerance=0.05)
        res.add(L, n, f"equator_radius h={h:g} (moved in)", st["r_m"], cmc["r_m"], tolerance=0.01)
        res.add(L, n, f"pressure h={h:g} (moved in)", st["pressure"], cmc["pressure"], tolerance=0.01)
        res.add(L, n, f"wall_crossings h={h:g} (moved in, every step)", crossings[0], 0, tolerance=0,
                error_kind="absolute")
        res.series.setdefault("states", []).append({**st, "level": L, "cmc": cmc, "steps": sim.step_count})
    return res
