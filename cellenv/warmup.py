"""Build numba's on-disk cache of the solver kernels ahead of use: ``python -m cellenv.warmup``.

Every solver kernel is ``@njit(cache=True)``: the first process compiles them (about 1–2 min on
one core of the development machine) and writes the machine code next to the sources
(``solver/**/__pycache__/*.nbi, *.nbc``, or ``NUMBA_CACHE_DIR`` if set); later processes load
it.  This module runs one tiny scene of every code path (explicit, semi-implicit, viscous, ξ = 0,
remeshing, the env) so that the cache is complete, and :func:`announce_if_cold` prints one line
to stderr when a process is about to compile because the cache is cold.
"""
from __future__ import annotations

import sys
import time
import warnings

_announced = False


def _representative_kernels():
    """One kernel of each solver module that a run always compiles."""
    from solver.mesh import geometry
    from solver.physics import dissipation
    from solver.stepping import semi_implicit
    return [geometry.face_pass, geometry.dihedral_pass, dissipation._pcg_block, semi_implicit._pcg_normal]


def cache_is_cold() -> bool | None:
    """True if a representative kernel has no cache index on disk (None: cannot tell)."""
    import os
    try:
        return any(not os.path.exists(k._cache._cache_file._index_path) for k in _representative_kernels())
    except AttributeError:                      # a numba version with another cache layout
        return None


def announce_if_cold(stream=None) -> bool:
    """Print one line to ``stream`` (stderr) if the numba cache is cold, once per process."""
    global _announced
    if _announced or not cache_is_cold():
        return False
    _announced = True
    print("cellenv: numba cache is cold: compiling the solver kernels once (about 1-2 min on one core; "
          "cached for later runs; `python -m cellenv.warmup` builds the cache ahead)",
          file=sys.stderr if stream is None else stream, flush=True)
    return True


def warm_up(verbose: bool = True) -> float:
    """Compile (or load) every solver kernel by running tiny scenes; returns the seconds it took."""
    import numpy as np
    import solver

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for over in (dict(), dict(stepper="semi-implicit"), dict(eta_s=1.0, zeta_s=1.0),
                     dict(eta_s=1.0, zeta_s=1.0, stepper="semi-implicit"), dict(xi=0.0, eta_s=1.0, zeta_s=1.0),
                     dict(mesh_motion="lagrangian", remesh=True, remesh_every=1)):
            sim = solver.Simulation(solver.preset("migration", level=1, **over))
            sim.step(3)
            sim.diagnostics()
        sim = solver.Simulation(solver.preset("poiseuille", level=1))
        sim.step(2)
        # the icosphere multigrid (used from 20000 vertices, or 2000 at xi = 0): one tiny solve
        from solver.physics.dissipation import VelocitySolver, ViscousOperator
        m = solver.icosphere(2)
        op = ViscousOperator(m.topology, 1.0, 1.0)
        op.assemble_from_vertices(m.vertices)
        a = op.vertex_areas()
        VelocitySolver(op, preconditioner="mg").solve(a[:, None] * m.vertices ** 2, 0.5 * a)
        import gymnasium as gym
        import cellenv  # noqa: F401  (registers the env)
        for preset in ("fast", "accurate"):
            env = gym.make("cellenv/CellMigration-v0", preset=preset, level=1)
            env.reset(seed=0)
            env.step(np.ones(3, np.float32))
            env.close()
    dt = time.perf_counter() - t0
    if verbose:
        print(f"cellenv: numba kernels compiled or loaded in {dt:.1f} s; cache complete: "
              f"{not cache_is_cold()}")
    return dt


if __name__ == "__main__":
    warm_up()
