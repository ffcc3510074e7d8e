"""The numba cold-cache message and ``python -m cellenv.warmup``.

The message is true: it appears when numba compiles a solver kernel that its cache lacks (an empty
cache), and never in a new process once ``python -m cellenv.warmup`` has built the cache — neither
for the envs nor for ``cellenv run``.  The warm-up ends without warnings and reports a complete cache.
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap

import solver
from cellenv import numba_cache

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COLD = "numba is compiling solver kernels"


def _env(**extra):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", OMP_NUM_THREADS="1", **extra)
    env["PYTHONPATH"] = os.pathsep.join([REPO] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def _python(*args, timeout=600, **extra):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=REPO, env=_env(**extra),
                          timeout=timeout)


def test_cache_is_warm_once_the_kernels_have_run():
    solver.Simulation(solver.preset("migration", level=1, eta_s=1.0, zeta_s=1.0, stepper="semi-implicit")).step(2)
    assert numba_cache.cache_is_cold() is False


def test_an_empty_cache_is_announced_in_one_line_when_a_kernel_compiles(tmp_path):
    """With an empty cache the line appears once, when numba starts compiling (not before, not twice)."""
    code = textwrap.dedent("""
        import io
        import numpy as np
        from cellenv import numba_cache
        from solver.stepping.mesh_motion import normalise_sums
        s = io.StringIO()
        print(numba_cache.cache_is_cold(), numba_cache.announce_if_cold(s), numba_cache.announce_if_cold(s),
              repr(s.getvalue()))
        v = np.ones((4, 3)); out = np.empty_like(v)
        normalise_sums(v, out)                      # a cache miss: numba compiles it
        normalise_sums(v, out)
        print(len(numba_cache.compiled_kernels()) >= 1)
        print(s.getvalue(), end="")
    """)
    r = _python("-c", code, timeout=300, NUMBA_CACHE_DIR=str(tmp_path / "empty-cache"))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["True", "True", "False", "''"]          # nothing printed before compiling
    assert lines[1] == "True"
    assert len(lines) == 3 and COLD in lines[2] and "cellenv.warmup" in lines[2]


def test_no_message_when_nothing_compiles():
    solver.Simulation(solver.preset("migration", level=1)).step(2)     # the kernels are in the cache
    stream = io.StringIO()
    numba_cache.announce_if_cold(stream)
    solver.Simulation(solver.preset("migration", level=1)).step(2)
    assert stream.getvalue() == ""


def test_warm_up_then_a_new_process_prints_no_cold_message(tmp_path):
    """`python -m cellenv.warmup` ends without warnings (no runpy RuntimeWarning) and reports a complete
    cache; then neither an env nor `cellenv run` announces a cold cache."""
    r = _python("-W", "error::RuntimeWarning", "-W", "default", "-m", "cellenv.warmup")
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr, r.stderr
    assert "cache complete: True" in r.stdout, r.stdout
    env_code = textwrap.dedent("""
        import numpy as np, gymnasium as gym, cellenv
        for preset in ("fast", "accurate"):
            e = gym.make("cellenv/CellMigration-v0", preset=preset, level=1)
            e.reset(seed=0)
            e.step(np.ones(3, np.float32))
    """)
    r = _python("-c", env_code)
    assert r.returncode == 0, r.stderr
    assert COLD not in r.stderr, r.stderr
    r = _python("-m", "cellenv", "run", "migration", "--out", str(tmp_path / "run"), "--steps", "3", "--quiet")
    assert r.returncode == 0, r.stderr
    assert COLD not in r.stderr, r.stderr
