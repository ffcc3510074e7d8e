"""The numba cold-cache message and ``python -m cellenv.warmup``."""
from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap

import solver
from cellenv import warmup

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_cache_is_warm_once_the_kernels_have_run():
    solver.Simulation(solver.preset("migration", level=1, eta_s=1.0, zeta_s=1.0, stepper="semi-implicit")).step(2)
    assert warmup.cache_is_cold() is False
    stream = io.StringIO()
    assert warmup.announce_if_cold(stream) is False and stream.getvalue() == ""


def test_an_empty_cache_is_detected_and_announced_in_one_line_once(tmp_path):
    code = textwrap.dedent("""
        import io
        from cellenv import warmup
        s = io.StringIO()
        print(warmup.cache_is_cold(), warmup.announce_if_cold(s), warmup.announce_if_cold(s))
        print(s.getvalue(), end="")
    """)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "empty-cache"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["True", "True", "False"]
    assert len(lines) == 2 and "compiling" in lines[1] and "cellenv.warmup" in lines[1]


def test_warm_up_runs_every_code_path():
    assert warmup.warm_up(verbose=False) > 0
    assert warmup.cache_is_cold() is False
