"""Population validation (``cellenv validate population-fast`` and ``population``;
docs/theory/many_cells.md §7 and §11).

Rows:

* ``doublet``   (a) a symmetric doublet of equal cells adhering with energy W per contact area: the
                contact angle φ (a sphere fitted to each cell's free membrane) against Young–Dupré
                cos φ = 1 − W/(2Γ), the contact-disc radius against ρ sin φ and the doublet's length
                against 2ρ(1 + cos φ), ρ from each cell's measured volume; vertices inside the other
                cell and edge crossings (0).  The cells start as two truncated spheres at another
                angle (:func:`doublet_start`), so that the contact line has to move to the
                Young–Dupré angle, and relax for ``t_end``.
* ``newton``    (b) the contact forces of every pair sum to zero to round-off; for an unequal pair
                (radii 1 and 0.8, different tensions) the summed friction force of the two cells,
                Σ ζ_i v_i = Σ F_i, vanishes relative to Σ |ζ_i v_i| (no external force: the contact
                forces cancel pair by pair, each cell's own forces sum to zero); a mirror-symmetric
                pair does not move its common centroid.
* ``cluster``   (c) three equal adhering cells placed unevenly relax to the equilateral triangle:
                the spread (max − min)/mean of the centre distances ends at most 0.01 and has stopped
                changing (≤ 0.002 over the last 0.5 τ), with a contact range beyond the mesh's
                pinning range (:data:`CLUSTER_RANGE`); ``population`` runs it for 4 τ.  (Four
                cells, the regular tetrahedron, are not a row: many_cells.md §11.)
"""
from __future__ import annotations

import math

import numpy as np

from solver.errors import SolverError
from solver.mesh.mesh import icosphere
from solver.physics.doublet import doublet_shape
from solver.population import Population
from solver.scene import Scene
from solver.simulation import Simulation
from solver.validation.result import CaseResult
from solver.walls.law import WELL_POSITION


def cell_scene(level=3, kappa=0.002, **kw) -> Scene:
    """An ALE cell of radius 1 (Γ₀ = 1, ξ = 0.5, small bending: √(κ/Γ₀) ≪ R)."""
    base = dict(radius=1.0, level=level, gamma0=1.0, gamma1=0.0, kappa=kappa, xi=0.5, mesh_motion="ale")
    base.update(kw)
    return Scene(**base)


def lens_mesh(level: int, cos_phi: float, radius: float = 1.0):
    """(vertices, faces) of a truncated sphere of the volume of a sphere of ``radius``: a sphere of
    radius ρ(φ) (:func:`solver.physics.doublet.doublet_shape`) centred at (−ρ cos φ, 0, 0), cut by the
    contact plane x = 0 (facing +x).  The icosphere's vertices are mapped area-proportionally, keeping
    their azimuth about x: the cap around +x holding the disc's share of the area onto the disc, the
    rest onto the free sphere, so that no triangle degenerates at the contact line."""
    c = float(cos_phi)
    s = math.sqrt(max(0.0, 1.0 - c * c))
    rho = radius * (4.0 / (2.0 + 3.0 * c - c ** 3)) ** (1.0 / 3.0)
    m = icosphere(level, 1.0)
    u = m.vertices
    cos_t = np.clip(u[:, 0], -1.0, 1.0)
    az = np.arctan2(u[:, 2], u[:, 1])
    frac = s * s / (s * s + 2.0 * (1.0 + c))            # the disc's share of the area
    cos_c = 1.0 - 2.0 * frac                            # the cap of the unit sphere with that share
    x = np.empty_like(u)
    disc = cos_t >= cos_c
    r = rho * s * np.sqrt((1.0 - cos_t[disc]) / (1.0 - cos_c))          # area ∝ r²
    x[disc, 0] = 0.0
    x[disc, 1], x[disc, 2] = r * np.cos(az[disc]), r * np.sin(az[disc])
    free = ~disc
    # (c − cos ψ)/(1 + c) = (cos_c − cos θ)/(1 + cos_c): area on the free sphere ∝ area on the unit one
    cos_p = c - (1.0 + c) * (cos_c - cos_t[free]) / (1.0 + cos_c)
    sin_p = np.sqrt(np.clip(1.0 - cos_p ** 2, 0.0, None))
    x[free, 0] = rho * (cos_p - c)
    x[free, 1], x[free, 2] = rho * sin_p * np.cos(az[free]), rho * sin_p * np.sin(az[free])
    return x, m.faces


def doublet_start(scene: Scene, cos_phi: float, gap: float):
    """The meshes of a symmetric doublet of truncated spheres at ``cos_phi``, their contact faces
    ``gap`` apart about x = 0 (cell 1 is cell 0 turned by π about z)."""
    x, f = lens_mesh(scene.level, cos_phi, scene.radius)
    a = x.copy()
    a[:, 0] -= 0.5 * gap
    b = x * np.array([-1.0, -1.0, 1.0])
    b[:, 0] += 0.5 * gap
    return [(a, f), (b, f.copy())]


def sphere_osmotics(scene: Scene) -> Scene:
    """``scene`` with π₀ and V_ref of its own sphere fixed, so that a cell started in another shape
    keeps the sphere's osmotic law."""
    sim = Simulation(scene)
    return scene.replace(pi0=float(sim.pi0), v_ref=float(sim.v_ref))


def measure_doublet(pop: Population) -> dict:
    """The doublet's shape: per cell the fitted sphere (``rho``), ``cos_phi`` = (distance of its
    centre to the mid-plane − half the median gap)/ρ, the contact-disc radius √(A_flat/π) (A_flat the
    membrane area closer to the other cell than the median gap g + (δ − g)/4), the volume; the doublet's
    length along its axis less the median gap."""
    delta = pop.cell_range
    c = pop.centroids
    e = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    mid = c.mean(axis=0)
    st = pop.field.state()
    rp, rd = st.records[0], st.records[3]
    cells = []
    for a in range(2):
        sim = pop.cells[a]
        X = np.asarray(sim.vertices)
        o = st.offsets[a]
        mine = (rp >= o) & (rp < o + len(X))
        dist = np.full(len(X), np.inf)
        np.minimum.at(dist, rp[mine] - o, rd[mine])
        free = ~np.isfinite(dist) & (np.abs((X - mid) @ e) > 3 * delta)
        P = X[free]
        sol = np.linalg.lstsq(np.c_[2 * P, np.ones(len(P))], (P ** 2).sum(1), rcond=None)[0]
        centre, rho = sol[:3], float(np.sqrt(sol[3] + sol[:3] @ sol[:3]))
        gap = float(np.median(dist[np.isfinite(dist)])) if np.isfinite(dist).any() else 0.0
        flat = dist <= gap + 0.25 * (delta - gap)
        area = float(np.asarray(sim.vertex_areas)[flat].sum())
        cells.append(dict(rho=rho, gap=gap, cos_phi=(abs((mid - centre) @ e) - 0.5 * gap) / rho,
                          disc=math.sqrt(area / math.pi), volume=float(sim.volume)))
    z = np.concatenate([(np.asarray(pop.cells[a].vertices) - mid) @ e for a in range(2)])
    gap = 0.5 * (cells[0]["gap"] + cells[1]["gap"])
    return dict(cells=cells, gap=gap, length=float(z.max() - z.min()) - gap,
                cos_phi=0.5 * (cells[0]["cos_phi"] + cells[1]["cos_phi"]),
                inside=int(pop.interpenetrations().sum()), crossings=int(pop.edge_crossings().sum()))


def doublet_population(adhesion, level=3, cell_range=0.25, start_cos=None, kappa=0.002):
    """The doublet of the ``doublet`` row: two truncated spheres started at ``start_cos`` (default:
    the Young–Dupré angle of W/2) a barrier's rest distance x₀δ apart."""
    scene = sphere_osmotics(cell_scene(level=level, kappa=kappa))
    if start_cos is None:
        start_cos = doublet_shape(0.5 * adhesion)["cos_phi"]
    meshes = doublet_start(scene, start_cos, WELL_POSITION * cell_range)
    return Population(scene, np.zeros((2, 3)), cell_adhesion=adhesion, cell_range=cell_range, meshes=meshes)


def relax_doublet(adhesion, start_factor, level=3, cell_range=0.25, t_end=2.0):
    """(angle [deg], measurement, population) of a doublet started at the Young–Dupré lens of
    ``start_factor``·W (< 1: the contact line advances; > 1: it recedes) and relaxed for ``t_end``."""
    ws = min(start_factor * adhesion, 1.9)
    pop = doublet_population(adhesion, level=level, cell_range=cell_range, start_cos=doublet_shape(ws)["cos_phi"])
    pop.run(t_end=t_end)
    m = measure_doublet(pop)
    return math.degrees(math.acos(max(-1.0, min(1.0, m["cos_phi"])))), m, pop


def case_doublet(levels=None, overrides=(), adhesions=(1.0,), t_end=2.0, cell_range=0.25, midpoint_tolerance_deg=3.0):
    """(a) the doublet against Young–Dupré at each W (module docstring).

    The contact line moves over the mesh in jumps of one vertex ring, so a relaxed doublet stops
    anywhere in a band of angles around the equilibrium (contact-angle hysteresis, narrowing with
    the edge length; docs/theory/many_cells.md §7).  The row relaxes one doublet from below (started
    at the lens of W/2: the contact disc grows) and one from above (the lens of 1.5 W: it shrinks)
    and checks that the Young–Dupré angle lies in the band [advancing, receding], that the band's
    midpoint is within ``midpoint_tolerance_deg`` of it, and that each relaxed shape is two
    truncated spheres: length 2ρ(1 + cos φ) and disc radius ρ sin φ at the measured φ, ρ from the
    measured volume."""
    if overrides:
        raise ValueError("the population cases take no --set overrides (their cells are fixed)")
    levels = levels or [3]
    res = CaseResult("doublet")
    for L in levels:
        for W in adhesions:
            exp = doublet_shape(W)
            tag = f"W={W:g}"
            angles = {}
            for side, factor in (("advancing", 0.5), ("receding", 1.5)):
                try:
                    phi, m, pop = relax_doublet(W, factor, level=L, cell_range=cell_range, t_end=t_end)
                except SolverError as e:
                    res.add(L, 0, f"contact_angle_deg {tag} {side}", float("nan"), exp["phi_deg"], tolerance=0.0,
                            error_kind="absolute")
                    res.rows[-1]["passed"] = False
                    res.rows[-1]["note"] = f"{tag} {side}: {type(e).__name__}: {e}"
                    continue
                n = pop.cells[0].mesh.n_vertices
                angles[side] = phi
                res.add(L, n, f"contact_angle_deg {tag} {side} (reported)", phi, exp["phi_deg"], error_kind="absolute")
                R = (3.0 * np.mean([c["volume"] for c in m["cells"]]) / (4.0 * math.pi)) ** (1.0 / 3.0)
                c = m["cos_phi"]
                rho = R * (4.0 / (2.0 + 3.0 * c - c ** 3)) ** (1.0 / 3.0)
                res.add(L, n, f"length vs 2ρ(1+cos φ) {tag} {side}", m["length"], 2 * rho * (1 + c), tolerance=0.02)
                res.add(L, n, f"disc radius vs ρ sin φ {tag} {side}", np.mean([x["disc"] for x in m["cells"]]),
                        rho * math.sqrt(max(0.0, 1 - c * c)), tolerance=0.05)
                res.add(L, n, f"inside+crossings {tag} {side}", m["inside"] + m["crossings"], 0, tolerance=0,
                        error_kind="absolute")
                res.series.setdefault("doublets", []).append(dict(level=L, adhesion=W, side=side, t_end=pop.time,
                                                                  phi_deg=phi, expected_deg=exp["phi_deg"],
                                                                  **{k: v for k, v in m.items() if k != "cells"}))
            if len(angles) == 2:
                adv, rec = angles["advancing"], angles["receding"]
                outside = max(0.0, adv - exp["phi_deg"], exp["phi_deg"] - rec)
                res.add(L, n, f"Young–Dupré φ={exp['phi_deg']:.2f}° outside [advancing, receding] [deg] {tag}",
                        outside, 0.0, tolerance=0.0, error_kind="absolute")
                res.add(L, n, f"band midpoint [deg] {tag} (band {adv:.1f}–{rec:.1f})", 0.5 * (adv + rec),
                        exp["phi_deg"], tolerance=midpoint_tolerance_deg, error_kind="absolute")
    return res


def _friction_force(pop):
    """(Σ ζ_i v_i over all cells, Σ |ζ_i v_i|): the summed friction force and its scale."""
    net, scale = np.zeros(3), 0.0
    for c in pop.cells:
        v = c._velocity()
        zeta = c._state_friction()
        zeta = c.scene.xi * c._A if zeta is None else zeta
        fr = zeta[:, None] * v
        net += fr.sum(axis=0)
        scale += float(np.linalg.norm(fr, axis=1).sum())
    return net, scale


def case_newton(levels=None, overrides=(), steps=300):
    """(b) Newton's third law (module docstring)."""
    levels = levels or [3]
    res = CaseResult("newton")
    for L in levels:
        big, small = cell_scene(level=L, gamma0=1.0), cell_scene(level=L, radius=0.8, gamma0=1.3)
        pop = Population([big, small], [[0, 0, 0], [1.8 + 0.12, 0.05, 0.03]], cell_adhesion=0.6, cell_range=0.2)
        n = pop.cells[0].mesh.n_vertices
        worst_pair, worst_net = 0.0, 0.0
        for _ in range(6):
            pop.step(steps // 6)
            F = pop.contact_forces()
            worst_pair = max(worst_pair, float(np.abs(F + F.transpose(1, 0, 2)).max() / np.abs(F).max()))
            net, scale = _friction_force(pop)
            worst_net = max(worst_net, float(np.linalg.norm(net)) / scale)
        res.add(L, n, "pair forces |F_ab + F_ba| / max|F|", worst_pair, 0.0, tolerance=1e-12, error_kind="absolute")
        res.add(L, n, "unequal pair |Σ ζ_i v_i| / Σ |ζ_i v_i|", worst_net, 0.0, tolerance=1e-10, error_kind="absolute")
        res.add(L, n, "unequal pair inside+crossings", int(pop.interpenetrations().sum() + pop.edge_crossings().sum()),
                0, tolerance=0, error_kind="absolute")
        # a mirror-symmetric pair: its common centroid stays where it was, to round-off
        s = cell_scene(level=L)
        sym = Population(s, [[-1.06, 0, 0], [1.06, 0, 0]], cell_adhesion=0.6, cell_range=0.2,
                         meshes=[(icosphere(L).vertices + [-1.06, 0, 0], icosphere(L).faces),
                                 (icosphere(L).vertices * [-1, -1, 1] + [1.06, 0, 0], icosphere(L).faces)])
        c0 = sym.centroids
        sym.step(steps)
        moved = float(np.abs(sym.centroids - c0).max())
        drift = float(np.linalg.norm(sym.centroids.mean(axis=0) - c0.mean(axis=0)))
        res.add(L, n, "symmetric pair: common-centroid drift / cell displacement", drift / moved, 0.0,
                tolerance=1e-9, error_kind="absolute")
        res.series["newton"] = dict(pair=worst_pair, net=worst_net, moved=moved, drift=drift)
    return res


def contact_balance(pop: Population, a: int) -> dict:
    """Cell ``a``'s force balance (docs/theory/many_cells.md §4.5), each a (3,) array [Γ₀ l]:
    ``contact`` Σ_b contact_forces()[a, b]; ``forces`` Σ_i F_i, the cell's whole net force (its own
    forces, the contact's point and area parts); ``friction`` Σ_i ζ_i v_i; ``normal`` Σ_i ζ_i v_n,i n_i;
    ``slip_near`` / ``slip_far`` the tangential Σ_i ζ_i (v_i − v_n,i n_i) over the vertices within
    δ of another cell / the rest; ``scale`` Σ_i |F_i| (a float)."""
    c = pop.cells[a]
    v = c._velocity()
    st = pop.field.state()
    o, n = int(st.offsets[a]), c._x.shape[0]
    zeta = c._zeta if c._zeta is not None else c.scene.xi * c._A
    nrm = c._vertex_normals
    vn = np.einsum("ij,ij->i", v, nrm)
    near = st.cap[o:o + n] < pop.cell_range
    slip = zeta[:, None] * (v - vn[:, None] * nrm)
    return dict(contact=pop.contact_forces()[a].sum(axis=0), forces=c._forces.sum(axis=0),
                friction=(zeta[:, None] * v).sum(axis=0), normal=((zeta * vn)[:, None] * nrm).sum(axis=0),
                slip_near=slip[near].sum(axis=0), slip_far=slip[~near].sum(axis=0),
                scale=float(np.abs(c._forces).sum()))


def _spread(c):
    d = np.linalg.norm(c[:, None] - c[None], axis=2)[np.triu_indices(len(c), 1)]
    return float((d.max() - d.min()) / d.mean())


#: uneven starts: centre distances 2.02, 2.05, 2.22 (triangle; spread 0.095) and a fourth cell above
CLUSTER_STARTS = {3: [[0.0, 0.0, 0.0], [2.02, 0.0, 0.0], [0.8303, 1.8743, 0.0]],
                  4: [[0.0, 0.0, 0.0], [2.02, 0.0, 0.0], [0.8303, 1.8743, 0.0], [1.0, 0.62, 1.78]]}


#: the contact range per level for the cluster rows: wide enough that no contact line is pinned by
#: the mesh (δ − g ≳ 2h sin φ, g ≈ 0.4δ the barrier gap, h the edge length; many_cells.md §8, §11)
CLUSTER_RANGE = {2: 0.8, 3: 0.5}


def case_cluster(levels=None, overrides=(), ks=(3,), t_end=1.5, adhesion=0.6, cell_range=None, tolerance=0.01,
                 settle=0.5, stationary=0.002):
    """(c) three (four) equal adhering cells placed unevenly (:data:`CLUSTER_STARTS`, spread 0.095
    (0.094)) relax to the equilateral triangle (the regular tetrahedron), the symmetric arrangement:
    "symmetric" means the spread (max − min)/mean of the centre distances is at most ``tolerance``
    at ``t_end``, and the arrangement has stopped changing: the spread moved by at most
    ``stationary`` over the last ``settle`` τ.  ``cell_range`` (default :data:`CLUSTER_RANGE` of the
    level) must exceed the mesh's pinning range, or each contact line stops inside the doublet's
    hysteresis band and the spread stalls at about 0.4 of its start (docs/theory/many_cells.md §11)."""
    levels = levels or [2]
    res = CaseResult("cluster")
    for L in levels:
        s = cell_scene(level=L, kappa=0.005)
        delta = cell_range if cell_range is not None else CLUSTER_RANGE.get(L)
        if delta is None:
            raise ValueError(f"case_cluster(levels=[{L}]) has no default cell_range: allowed levels are "
                             f"{sorted(CLUSTER_RANGE)}, or give cell_range")
        for k in ks:
            if k not in CLUSTER_STARTS:
                raise ValueError(f"case_cluster(ks=...) has k = {k!r}: allowed are {sorted(CLUSTER_STARTS)}")
            pop = Population(s, np.array(CLUSTER_STARTS[k]), cell_adhesion=adhesion, cell_range=delta)
            n = pop.cells[0].mesh.n_vertices
            before = _spread(pop.centroids)
            pop.run(t_end=t_end - settle)
            mid = _spread(pop.centroids)
            pop.run(t_end=t_end)
            after = _spread(pop.centroids)
            shape = "triangle" if k == 3 else "tetrahedron"
            res.add(L, n, f"k={k} {shape} (δ={delta:g}): spread of centre distances at {t_end:g} τ, from "
                          f"{before:.3f} (≤ {tolerance:g})", after, 0.0, tolerance=tolerance, error_kind="absolute")
            res.add(L, n, f"k={k}: change of the spread over the last {settle:g} τ (≤ {stationary:g})",
                    abs(after - mid), 0.0, tolerance=stationary, error_kind="absolute")
            res.add(L, n, f"k={k} inside+crossings", int(pop.interpenetrations().sum() + pop.edge_crossings().sum()),
                    0, tolerance=0, error_kind="absolute")
            res.series.setdefault("clusters", []).append(dict(level=L, k=k, cell_range=delta, start=before,
                                                              settle=mid, end=after, t_end=pop.time,
                                                              steps=pop.step_count))
    return res


def _merge(name, parts):
    out = CaseResult(name)
    for part in parts:
        for r in part.rows:
            r["case"] = name
            r["quantity"] = f"{part.case}: {r['quantity']}"
        out.rows.extend(part.rows)
        out.series[part.case] = part.series
    return out


def case_population_fast(levels=None, overrides=()):
    """The fast rows of the default ``cellenv validate``: one doublet at level 3, Newton, the triplet
    at level 2."""
    return _merge("population-fast", [case_doublet(levels, overrides), case_newton(levels, overrides),
                                      case_cluster(levels, overrides)])


def case_population(levels=None, overrides=()):
    """``cellenv validate population``: the doublet at two W from both sides over 4 τ, Newton, the
    triplet over 4 τ."""
    return _merge("population", [case_doublet(levels, overrides, adhesions=(0.5, 1.0), t_end=4.0),
                                 case_newton(levels, overrides), case_cluster(levels, overrides, t_end=4.0)])
