"""The adhesion row of ``cellenv validate confinement`` and ``cellenv validate adhesion``
(docs/theory/confinement.md §5–6): a cell spread on an adhesive plane, its apparent contact angle against
Young–Dupré cos θ = W/Γ − 1.

The cell is Lagrangian with remeshing (the remesher keeps new vertices off the wall:
:mod:`solver.remesh.walls`).  It starts as a spherical cap whose angle is
``start_offset_deg`` above Young–Dupré's (less spread than the equilibrium), its base disc in the adhesion
well, so that the contact line has to *advance* to equilibrium; the osmotic reference (V_ref, Π₀) is the
initial sphere's, and the cap's volume balances its Laplace pressure against the osmotic one.  It
relaxes for ``t_relax`` τ (the angle approaches its equilibrium with a time constant of about 40–60 τ at
level 3) and the angle is averaged over the last ``window`` τ.

The apparent angle (§5.1): the sphere fitted to the free cap's vertices, met with the plane of the
adhered membrane, z_wall + d₀ (d₀ the barrier's resting distance under the measured pressure).  At a
finite range δ its continuum value is not Young–Dupré's: it is the angle of the axisymmetric soft-law
equilibrium at the measured pressure, :func:`solver.validation.adhesion_profile.soft_contact_angle`
(§5.4), which tends to Young–Dupré at first order in δ.  The contact energy is carried by vertex areas,
so the mesh resolves the band of width δ only when the edge length l is well below δ (§5.2: at l/δ ≥
0.75 the angle stays 4–6° above the continuum); the row runs at δ = 3 (l/δ = 0.5 and 0.25 at levels 3
and 4), compares each level's angle with the soft-law continuum and the fine one, corrected by the continuum's
finite-δ shift θ_YD − θ_soft(δ), with Young–Dupré, reports the two levels' errors (and their order when
they share a sign), and counts wall crossings (0).
"""
from __future__ import annotations

import math

import numpy as np

from solver.mesh.mesh import icosphere, icosphere_mean_edge
from solver.scene import Scene
from solver.simulation import Simulation
from solver.validation.adhesion_profile import soft_contact_angle
from solver.validation.confinement_analytic import cap_cos_angle, young_dupre_cos
from solver.validation.result import CaseResult
from solver.walls.law import WELL_POSITION, equilibrium_distance, evaluate
from solver.walls.shapes import Plane


def adhesion_scene(adhesion, level=3, radius=10.0, wall_range=1.0, kappa=0.1, **kw) -> Scene:
    """A cell resting on an adhesive plane, its lowest vertex at the bottom of the well (d = x₀δ);
    Lagrangian vertices with remeshing at the initial mesh's edge length and the remesher's tangential
    relaxation λ_r = 0.3 per pass (docs §5.2: with the default 0.01 the level-3 angle is 2–3° further
    from Young–Dupré)."""
    zmin = float(icosphere(level, radius).vertices[:, 2].min())
    kw = {"dt_control": "displacement", "xi": 0.5, "remesh": True, "l_d": icosphere_mean_edge(level, radius),
          "remesh_lambda": 0.3, **kw}
    return Scene(name="adhesion", radius=radius, level=level, kappa=kappa, gamma0=1.0,
                 wall_range=wall_range, wall_adhesion=adhesion,
                 walls=(Plane((0, 0, zmin - WELL_POSITION * wall_range), (0, 0, 1)),), **kw)


def cap_mesh(level: int, volume: float, angle_deg: float, base_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a spherical cap of ``volume`` [l³] meeting the plane z = ``base_z`` at the
    contact angle ``angle_deg`` (inside the cap), closed by a flat disc on that plane: the level-``level``
    icosphere's lowest quarter of polar angle is mapped on the disc (radius linear in the polar angle), the
    rest on the cap (its polar angle stretched linearly)."""
    th = math.radians(angle_deg)
    if not 0 < th < math.pi:
        raise ValueError(f"cap_mesh: angle_deg = {angle_deg!r} is invalid: allowed is (0, 180)")
    c = math.cos(th)
    rho = (3.0 * volume / (math.pi * (1.0 - c) ** 2 * (2.0 + c))) ** (1.0 / 3.0)
    a = rho * math.sin(th)
    m = icosphere(level, 1.0)
    u = m.vertices
    psi = np.arccos(np.clip(-u[:, 2], -1.0, 1.0))          # polar angle from the lowest point
    az = np.arctan2(u[:, 1], u[:, 0])
    cut = 0.25 * math.pi
    pc = math.pi - th                                      # the rim, seen from the cap's centre
    zc = base_z + rho * math.cos(pc)
    X = np.empty_like(u)
    low = psi < cut
    r = a * psi[low] / cut
    X[low] = np.c_[r * np.cos(az[low]), r * np.sin(az[low]), np.full(int(low.sum()), base_z)]
    up = ~low
    s = pc + (psi[up] - cut) / (math.pi - cut) * (math.pi - pc)
    X[up] = np.c_[rho * np.sin(s) * np.cos(az[up]), rho * np.sin(s) * np.sin(az[up]), zc - rho * np.cos(s)]
    return X, m.faces


def spread_cell(scene: Scene, start_angle_deg: float, *, t_relax=300.0, window=60.0, sample=10.0,
                quality_passes=5) -> tuple[Simulation, list, float]:
    """A cell of ``scene`` (an :func:`adhesion_scene`) started as the cap of :func:`cap_mesh` at
    ``start_angle_deg`` with the sphere's osmotic reference (V_ref, Π₀) and the volume at which that cap's
    Laplace pressure 2Γ/ρ equals the osmotic pressure Π₀V_ref/V (so that only the contact line has to move),
    relaxed for ``t_relax`` τ; returns
    the simulation, the (time, apparent angle) history every ``sample`` τ, and the mean angle over the last
    ``window`` τ (the angle's step-to-step noise is a few tenths of a degree)."""
    sphere = Simulation(scene)
    scene = scene.replace(v_ref=sphere.v_ref, pi0=sphere.pi0)
    base = scene.walls[0].point[2] + WELL_POSITION * scene.wall_range
    c = math.cos(math.radians(start_angle_deg))
    shape = math.pi * (1.0 - c) ** 2 * (2.0 + c) / 3.0           # V = shape · ρ³
    k = sphere.pi0 * sphere.v_ref / (2.0 * scene.gamma0)          # V/ρ at the osmotic–Laplace balance
    volume = k * math.sqrt(k / shape)
    sim = Simulation(scene, cap_mesh(scene.level, volume, start_angle_deg, base))
    for _ in range(quality_passes):          # the mapped cap's triangles to the remesher's quality
        sim.remesh()
    history = []
    while sim.time < t_relax - 1e-9:
        sim.run(t_end=min(t_relax, sim.time + sample))
        history.append((sim.time, apparent_angle(sim)["angle_deg"]))
    last = [a for t, a in history if t >= sim.time - window + 1e-9]
    return sim, history, float(np.mean(last))


def apparent_angle(sim: Simulation, clearance: float = 3.0) -> dict:
    """The apparent contact angle of a cell on the plane ``sim.scene.walls[0]`` (module docstring): the
    least-squares sphere through the vertices more than ``clearance`` · δ above the wall (the free cap;
    the vertices of the polyhedral cap lie on it, unlike its volume, which falls short by O(l²/ρ²)), met
    with the plane z_wall + d₀ of the adhered membrane: cos θ = −(z_centre − z_base)/ρ.  A dict of
    ``angle_deg``, ``cos``, ``radius`` ρ, ``angle_hv_deg`` (the cap through the top with the cell's
    volume: ρ = (3V/(πH²) + H)/3, cos θ = 1 − H/ρ), ``height``, ``volume``, ``base``, ``pressure``,
    ``w_eff`` = −φ(d₀), ``expected_deg`` (Young–Dupré with W_eff, §5.1), ``contact_area`` and
    ``crossings``."""
    x = np.asarray(sim.vertices)
    s = sim.scene
    dp = sim.pi0 * sim.v_ref / sim.volume
    d0 = equilibrium_distance(dp, s.wall_range, s.wall_adhesion)
    base = s.walls[0].point[2] + d0
    free = x[x[:, 2] > s.walls[0].point[2] + clearance * s.wall_range]
    A = np.c_[2.0 * free, np.ones(len(free))]
    sol = np.linalg.lstsq(A, (free * free).sum(axis=1), rcond=None)[0]
    centre = sol[:3]
    rho = math.sqrt(sol[3] + centre @ centre)
    cos = -(centre[2] - base) / rho
    height = float(x[:, 2].max()) - base
    cos_hv = cap_cos_angle(height, sim.volume)
    w_eff = -float(evaluate(np.array([d0]), s.wall_range, s.wall_adhesion)[0][0])
    deg = lambda c: math.degrees(math.acos(max(-1.0, min(1.0, c))))      # noqa: E731
    return dict(angle_deg=deg(cos), cos=cos, radius=rho, angle_hv_deg=deg(cos_hv), height=height,
                volume=sim.volume, base=base, pressure=dp, w_eff=w_eff,
                expected_deg=deg(young_dupre_cos(w_eff, s.gamma0)),
                contact_area=float(sim.contact_area()[0]), crossings=sim.wall_crossings())


def case_adhesion(levels=None, overrides=(), adhesions=(0.4, 0.7), wall_range=3.0, start_offset_deg=10.0,
                  tolerance_deg=2.0, **relax):
    """(b) the spread cell's apparent contact angle at each adhesion energy W (``adhesions``) and range
    δ = ``wall_range`` at two levels (``levels``, default 3 and 4).  Rows per W: the angle at each level
    against the soft-law continuum θ_soft(δ) at the measured pressure (§5.4; within ``tolerance_deg``), the continuum's own δ → 0 limit (θ_soft at δ/4, δ/8 and δ/16 extrapolated with its
    measured order, against Young–Dupré, 0.1°), the fine level's angle shifted by θ_YD − θ_soft(δ)
    against Young–Dupré (``tolerance_deg``), the fine level's error beside the coarse one's (informational;
    their order in the row's ``order`` when both have the same sign, else None), and the wall crossings
    (0)."""
    levels = sorted(levels) if levels and len(levels) >= 2 else [3, 4]
    coarse, fine = levels[-2], levels[-1]
    res = CaseResult("adhesion")
    for W in adhesions:
        err = {}
        for L in (coarse, fine):
            scene = adhesion_scene(W, level=L, wall_range=wall_range).with_overrides(list(overrides))
            young = math.degrees(math.acos(young_dupre_cos(scene.wall_adhesion, scene.gamma0)))
            sim, history, angle = spread_cell(scene, young + start_offset_deg, **relax)
            st = apparent_angle(sim)
            soft = soft_contact_angle(st["pressure"], scene.wall_range, scene.wall_adhesion, scene.gamma0)
            n = sim.mesh.n_vertices
            err[L] = (angle - soft["angle_deg"], n)
            res.add(L, n, f"contact_angle_deg vs soft-law continuum δ={scene.wall_range:g} W={W:g}", angle,
                    soft["angle_deg"], tolerance=tolerance_deg, error_kind="absolute")
            res.add(L, n, f"wall_crossings W={W:g}", st["crossings"], 0, tolerance=0, error_kind="absolute")
            res.series.setdefault("states", []).append({**st, "mean_angle_deg": angle, "level": L, "adhesion": W,
                                                        "young_deg": young, "soft_deg": soft["angle_deg"],
                                                        "wall_range": scene.wall_range,
                                                        "time": sim.time, "history": history, "n_vertices": n})
        (e_c, _), (e_f, n_f) = err[coarse], err[fine]
        delta, p = scene.wall_range, st["pressure"]
        ladder = [soft_contact_angle(p, delta / 2 ** j, scene.wall_adhesion, scene.gamma0)["angle_deg"]
                  for j in (2, 3, 4)]
        q = math.log2(abs(ladder[0] - ladder[1]) / abs(ladder[1] - ladder[2]))
        limit = ladder[2] + (ladder[2] - ladder[1]) / (2 ** q - 1)
        res.add(fine, n_f, f"soft-law continuum δ→0 (from δ/4, δ/8, δ/16) vs Young–Dupré W={W:g}", limit, young,
                tolerance=0.1, order=q, error_kind="absolute")
        res.add(fine, n_f, f"contact_angle_deg L{fine} + (θ_YD − θ_soft(δ={delta:g})) vs Young–Dupré W={W:g}",
                young + e_f, young, tolerance=tolerance_deg, error_kind="absolute")
        # informational: the level-4 error against level 3's, with an order only where the two errors share
        # a sign (a power law); at δ = 3 both are at the measurement's floor (docs §6 (b))
        order = math.log2(e_c / e_f) / (fine - coarse) if e_c * e_f > 0 else None
        res.add(fine, n_f, f"angle error L{fine} (L{coarse}: {e_c:+.2f}°) vs soft-law W={W:g}", e_f, 0.0,
                order=order, error_kind="absolute")
    return res
