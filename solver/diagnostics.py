"""Diagnostics of a simulation state: the numbers validation, recorders and the env read.

All quantities are in the scene's units (length l, time τ, energy Γ₀l²).
"""
from __future__ import annotations

import numpy as np

from solver.mesh import geometry as geo


def angular_velocity(x: np.ndarray, v: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Area-weighted angular velocity Ω = I_A⁻¹ Σ A_i r_i × v_i, r_i about the area centroid.

    I_A = Σ A_i (|r_i|² I − r_i r_iᵀ).  For a rigid rotation v = ω × x this returns ω exactly.
    """
    c = (A[:, None] * x).sum(axis=0) / A.sum()
    r = x - c
    L = (A[:, None] * np.cross(r, v)).sum(axis=0)
    r2 = np.einsum("ij,ij->i", r, r)
    inertia = (A * r2).sum() * np.eye(3) - np.einsum("i,ij,ik->jk", A, r, r)
    return np.linalg.solve(inertia, L)


def mesh_quality(sim) -> dict:
    x, faces = sim.vertices, sim.faces
    if sim.mesh.is_periodic:
        p = sim.mesh.corner_positions(np.asarray(x))
        ang = []
        for c in range(3):
            u = p[:, (c + 1) % 3] - p[:, c]
            w = p[:, (c + 2) % 3] - p[:, c]
            ang.append(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), np.einsum("ij,ij->i", u, w)))
        amin, amax = float(np.min(ang)), float(np.max(ang))
    else:
        amin, amax = geo.face_angle_extrema(np.ascontiguousarray(x), faces)
    lengths = sim.mesh.edge_lengths(np.asarray(x))
    val = sim.topology.valence()
    return {"min_angle_deg": float(np.degrees(amin)), "max_angle_deg": float(np.degrees(amax)),
            "edge_length_min": float(lengths.min()), "edge_length_max": float(lengths.max()),
            "edge_length_mean": float(lengths.mean()), "valence_min": int(val.min()),
            "valence_max": int(val.max())}


def compute(sim) -> dict:
    """Diagnostics dictionary of ``sim``'s current state.

    Keys: time, step, n_vertices, volume, area, total_mean_curvature, energy (total) and its
    parts energy_<name> for every entry of ``sim.energies`` (energy_osmotic / energy_tension /
    energy_bending always, then one per :class:`~solver.physics.term.Term`), centroid (volume centroid; the area
    centroid for a periodic patch), angular_velocity, max_speed, net_friction_force and
    net_friction_torque (Σ ξA_i(v_i − u_e), Σ ξA_i x_i × (v_i − u_e); zero to round-off),
    solve_iterations, dt (the current step [τ]; the whole history is ``sim.dt_history``), stepper,
    stabilizer_iterations (semi-implicit CG), regulator_total / _min / _max (∫c dA, min and max c;
    only with ``Scene.regulator``), wall_forces (n_walls × 3, the force on each wall [Γ₀ l]) and
    contact_area (n_walls, [l²]) only with ``Scene.walls``, and the mesh-quality figures of :func:`mesh_quality`.
    """
    v = sim.velocities
    x = np.asarray(sim.vertices)
    A = sim.vertex_areas
    en = sim.energies
    g = sim._geom
    mt = en.total_mean_curvature
    if not np.isfinite(mt) and not sim.mesh.is_periodic:
        mt = sim.force_model.total_mean_curvature(np.ascontiguousarray(x))
    s = sim.scene
    ue = sim.flow.velocity(x) if not sim.flow.is_zero else np.zeros_like(x)
    rel = s.xi * A[:, None] * (v - ue)
    out = {
        "time": sim.time, "step": sim.step_count, "n_vertices": int(x.shape[0]),
        "volume": g["volume"], "area": g["area"], "total_mean_curvature": float(mt),
        "energy": en.total, **{"energy_" + k: e for k, e in en.items()}, "centroid": np.asarray(g["centroid"]).tolist(),
        "angular_velocity": angular_velocity(x, v, A).tolist() if not sim.mesh.is_periodic else [0.0] * 3,
        "max_speed": float(np.sqrt(np.einsum("ij,ij->i", v, v).max())),
        "net_friction_force": rel.sum(axis=0).tolist(),
        "net_friction_torque": np.cross(x, rel).sum(axis=0).tolist(),
        "solve_iterations": sim.last_solve_iterations,
        "dt": float(sim.dt), "stepper": s.stepper,
        "stabilizer_iterations": sim._stabilizer.last_iterations if sim._stabilizer is not None else 0,
    }
    reg = sim._regulator
    if reg is not None:
        out.update(regulator_total=float(reg.n.sum()), regulator_min=float(reg.c.min()),
                   regulator_max=float(reg.c.max()))
    if s.walls:
        out.update(wall_forces=sim.wall_forces().tolist(), contact_area=sim.contact_area().tolist())
    out.update(mesh_quality(sim))
    return out
