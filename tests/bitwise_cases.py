"""Runs whose bits the solver kernels must keep (tests/test_kernel_bits.py compares them).

Each case is a short deterministic run through one kernel path (explicit friction, viscous CG with
each preconditioner, the multigrid, the semi-implicit stabilizer with each preconditioner, the
remesher's sweeps); :func:`fingerprints` returns a SHA-256 of the bytes of every array it produces.
The recorded fingerprints (tests/data/kernel_bits.json) come from the code before the per-vertex
friction API and the kernel bundles; regenerate them, from a checkout of that code, with

    PYTHONPATH=<checkout> python tests/bitwise_cases.py tests/data/kernel_bits.json

The file runs under both APIs (``VelocitySolver.solve(b, areas, xi)`` before, ``solve(b, zeta)`` after).
"""
from __future__ import annotations

import hashlib
import inspect
import json
import sys
import warnings

import numpy as np

SIM_CASES = {
    "explicit": (dict(level=3), 20),
    "explicit_flow": (dict(level=3, flow="uniform", flow_velocity=(0.1, 0.0, 0.0)), 20),
    "viscous_ssor": (dict(level=3, eta_s=1.0, zeta_s=1.0), 20),
    "viscous_flow": (dict(level=3, eta_s=1.0, zeta_s=1.0, flow="shear", shear_rate=0.01), 20),
    "viscous_xi0": (dict(level=3, eta_s=1.0, zeta_s=1.0, xi=0.0), 20),
    "viscous_mg_xi0": (dict(level=4, eta_s=1.0, zeta_s=1.0, xi=0.0), 4),
    "semi_factor": (dict(level=3, stepper="semi-implicit", dt=2.0), 20),
    "semi_viscous": (dict(level=3, stepper="semi-implicit", dt=2.0, eta_s=1.0, zeta_s=1.0), 10),
    "remesh": (dict(level=3, mesh_motion="lagrangian", remesh=True, l_d=1.5, remesh_lambda=0.1), 200),
}


def _digest(a) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def probe() -> str:
    """Bits of a kernel this work does not touch (the face pass, fastmath reductions): if they differ,
    this CPU / numba rounds differently from the machine that recorded the fingerprints."""
    from solver.mesh.geometry import face_pass
    from solver.mesh.mesh import icosphere
    m = icosphere(3, 10.0)
    x = m.vertices * (1.0 + 1e-2 * np.sin(np.arange(m.vertices.shape[0]) * 0.7))[:, None]
    f = np.ascontiguousarray(m.faces, dtype=np.int64)
    n, nf = x.shape[0], f.shape[0]
    A, nrm, dbl, vsum = np.empty(n), np.empty((nf, 3)), np.empty(nf), np.empty((n, 3))
    out = face_pass(x, f, A, nrm, nrm.copy(), False, dbl, vsum)
    return _digest(np.concatenate([A, nrm.ravel(), dbl, vsum.ravel(), np.asarray(out[:3], dtype=np.float64).ravel()]))


def _solve(solver_, b, areas, xi, **kw):
    if "zeta" in inspect.signature(solver_.solve).parameters:
        return solver_.solve(b, xi * areas, areas=areas, **kw)
    return solver_.solve(b, areas, xi, **kw)


def _viscous_cases(out):
    from solver.mesh.mesh import icosphere
    from solver.physics.dissipation import VelocitySolver, ViscousOperator
    for level, pre, xi in ((3, "ssor", 0.5), (3, "jacobi", 0.5), (3, "jacobi", 0.0), (4, "mg", 0.5), (4, "mg", 0.0)):
        m = icosphere(level, 10.0)
        x = m.vertices * (1.0 + 1e-3 * np.cos(np.arange(m.vertices.shape[0]) * 1.3))[:, None]
        op = ViscousOperator(m.topology, 1.0, 0.7)
        op.assemble_from_vertices(x)
        a = op.vertex_areas()
        b = a[:, None] * np.stack([np.sin(x[:, 1] / 3), x[:, 0] * x[:, 2] / 100, np.cos(x[:, 0] / 4)], axis=1)
        if xi == 0.0:
            b -= b.mean(axis=0)
        s = VelocitySolver(op, preconditioner=pre)
        kw = dict(gauge="rigid", positions=x) if xi == 0.0 else {}
        r1 = _solve(s, b, a, xi, **kw)
        r2 = _solve(s, 1.01 * b, a, xi, x0=r1.v, **kw)         # warm start, reused buffers
        out[f"solve_{pre}_{level}_{xi}"] = [_digest(r1.v), r1.iterations, _digest(r2.v), r2.iterations]


def _stabilizer_cases(out):
    from solver import Simulation, preset
    from solver.stepping.semi_implicit import NormalStabilizer
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(preset("migration", level=3, stepper="semi-implicit", dt=2.0))
    sim.step(3)
    v = np.asarray(sim.velocities)
    n = sim._vertex_normals
    d = sim.scene.xi * sim._A * (1.0 + 0.2 * np.sin(np.arange(sim._A.shape[0])))
    for pre in ("factor", "jacobi"):
        st = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-10, preconditioner=pre)
        w1 = st.correct(sim._x, sim.faces, sim._A, v, d, 1.3, 2.0, normals=n)
        w2 = st.correct(sim._x, sim.faces, sim._A, 1.1 * v, d, 1.3, 2.0, normals=n)
        out[f"stabilizer_{pre}"] = [_digest(w1), _digest(w2), st.last_iterations]


def _remesh_cases(out):
    from solver.mesh.mesh import icosphere
    from solver.remesh.remesher import remesh_to_target
    m = icosphere(3, 10.0)
    x = m.vertices + 0.8 * np.sin(0.3 * m.vertices[:, [1, 2, 0]])
    X, F, _, reps = remesh_to_target(x, m.faces, 1.2, kappa=1.0, max_passes=8)
    out["remesh_to_target"] = [_digest(np.asarray(X)), _digest(np.asarray(F, dtype=np.int64)), len(reps)]


def fingerprints(names=None) -> dict:
    """{case: fingerprint list} of the cases (all if ``names`` is None)."""
    from solver import Simulation, preset
    out = {}
    for name, (kw, steps) in SIM_CASES.items():
        if names is not None and name not in names:
            continue
        sim = Simulation(preset("migration", **kw))
        sim.step(steps)
        out[name] = [_digest(np.asarray(sim.vertices)), _digest(np.asarray(sim.velocities)),
                     _digest(np.asarray(sim.faces, dtype=np.int64)), sim.step_count]
    for group, fn in (("solve", _viscous_cases), ("stabilizer", _stabilizer_cases), ("remesh_to_target", _remesh_cases)):
        if names is None or any(k.startswith(group) for k in names):
            part = {}
            fn(part)
            out.update({k: v for k, v in part.items() if names is None or k in names})
    return out


if __name__ == "__main__":
    # one accepted fingerprint per case; merge the records of a cold- and a warm-cache run by hand
    rec = {"probe": probe(), "cases": {k: [v] for k, v in fingerprints().items()}}
    with open(sys.argv[1], "w") as fh:
        json.dump(rec, fh, indent=1, sort_keys=True)
        fh.write("\n")
