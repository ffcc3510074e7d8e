"""Build numba's on-disk cache of the solver kernels ahead of use: ``python -m cellenv.warmup``.

Every solver kernel is ``@njit(cache=True)``: the first process compiles them (about 1–2 min on
one core of the development machine) and writes the machine code next to the sources
(``solver/**/__pycache__/*.nbi, *.nbc``, or ``NUMBA_CACHE_DIR`` if set); later processes load
it.  This module runs a tiny scene of every code path that the envs and ``cellenv run`` use
(explicit, semi-implicit, viscous, ξ = 0, remeshing, every preset, every env's physics) so that the
cache is complete; afterwards no process prints the cold-cache line of
:func:`cellenv.numba_cache.announce_if_cold`.  It ends with one line, ``cache complete: True`` when
every kernel it compiled is in the cache.  Nothing in the package imports this module (only
``python -m`` runs it), so running it raises no runpy warning.
"""
from __future__ import annotations

import sys
import time
import warnings

from cellenv.numba_cache import (announce_if_cold, cache_is_cold, compiled_kernels,  # noqa: F401  (API)
                                 kernel_is_cached)


def warm_up(verbose: bool = True) -> float:
    """Compile (or load) every solver kernel by running tiny scenes; returns the seconds it took."""
    import numpy as np
    import solver

    t0 = time.perf_counter()
    announce_if_cold()                          # one line on stderr if something must compile
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for over in (dict(), dict(stepper="semi-implicit"), dict(eta_s=1.0, zeta_s=1.0),
                     dict(eta_s=1.0, zeta_s=1.0, stepper="semi-implicit"), dict(xi=0.0, eta_s=1.0, zeta_s=1.0),
                     dict(mesh_motion="lagrangian", remesh=True, remesh_every=1),
                     dict(flow="uniform", flow_velocity=(0.01, 0.0, 0.0)),
                     dict(stepper="semi-implicit", dt_control="displacement", dt=0.5)):
            sim = solver.Simulation(solver.preset("migration", level=1, **over))
            sim.step(3)
            sim.diagnostics()
        for name in ("poiseuille", "shear", "self-polarization"):          # every `cellenv run` preset
            over = {} if name == "poiseuille" else {"level": 1}
            sim = solver.Simulation(solver.preset(name, **over))
            sim.step(3)
            sim.diagnostics()
        sim = solver.Simulation(solver.preset("self-polarization", level=1, stepper="semi-implicit"))
        sim.step(2)
        # the icosphere multigrid (used from 20000 vertices, or 2000 at xi = 0): one tiny solve
        from solver.physics.dissipation import VelocitySolver, ViscousOperator
        m = solver.icosphere(2)
        op = ViscousOperator(m.topology, 1.0, 1.0)
        op.assemble_from_vertices(m.vertices)
        a = op.vertex_areas()
        VelocitySolver(op, preconditioner="mg").solve(a[:, None] * m.vertices ** 2, 0.5 * a)
        import gymnasium as gym
        import cellenv  # noqa: F401  (registers the envs)
        envs = [("cellenv/CellMigration-v0", dict(preset="fast", level=1)),
                ("cellenv/CellMigration-v0", dict(preset="accurate", level=1)),
                ("cellenv/FlowNavigation-v0", dict(preset="fast", level=1)),
                ("cellenv/ShapeControl-v0", dict(preset="fast", level=2))]
        for env_id, kwargs in envs:
            try:
                env = gym.make(env_id, **kwargs)
            except (TypeError, ValueError):                  # an env without a level keyword
                env = gym.make(env_id, preset=kwargs["preset"])
            env.reset(seed=0)
            for _ in range(2):
                env.step(np.full(env.action_space.shape, 0.5, dtype=np.float32))
            env.close()
    dt = time.perf_counter() - t0
    if verbose:
        print(f"cellenv: numba kernels compiled or loaded in {dt:.1f} s; cache complete: {cache_complete()}")
    return dt


def cache_complete() -> bool:
    """True when every kernel compiled in this process (since the cold-cache listener started) is in
    numba's on-disk cache and the kernels every step calls are too."""
    cached = [kernel_is_cached(k) for k in compiled_kernels()]
    return cache_is_cold() is False and all(c is not False for c in cached)


if __name__ == "__main__":
    warm_up()
