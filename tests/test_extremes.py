"""Numerically extreme regimes (docs/theory/model.md §6, issue #6): the extremes matrix of solver.validation.extremes.

Each row runs and meets its closed form or invariant, or stops with a named SolverError (truncated
in the env) whose kept state is finite and untangled, or is rejected with a ValueError naming the
parameter.  The matrix runs once per module (about 10 s); each row is its own test.  Rows listed in
``solver.validation.extremes.KNOWN_GAPS`` fail today and are xfail(strict=True), so fixing one flips its test.
The env and recording rows live in ``cellenv.extremes_rows`` (imported here, as ``cellenv validate``
does), since ``solver`` never imports cellenv.
"""
import subprocess
import sys

import numpy as np
import pytest

from cellenv import cli, extremes_rows
from solver import Simulation, icosphere, preset
from solver.validation import extremes

CELLENV_ROWS = {"env-absurd-dt", "env-dt-1", "recording-dt-2x", "recording-nan-tension"}


@pytest.fixture(scope="module")
def report():
    """The whole matrix, run once by the report runner."""
    return {r.row: r for r in extremes.run_extremes()}


def _row_param(name):
    gap = extremes.KNOWN_GAPS.get(name)
    return pytest.param(name, id=name, marks=[pytest.mark.xfail(strict=True, reason=gap)] if gap else [])


def _explain(r):
    bad = "; ".join(c.describe() + (f" [{c.note}]" if c.note else "") for c in r.failed_checks)
    return f"{r.row} ({r.run}): {r.outcome}; failing: {bad}"


@pytest.mark.parametrize("name", [_row_param(n) for n in extremes.ROWS])
def test_extremes_row(report, name):
    r = report[name]
    assert r.passed, _explain(r)


def test_report_runner_every_row_passes_except_the_known_gaps(report):
    assert list(report) == list(extremes.ROWS)
    failing = {name for name, r in report.items() if not r.passed}
    assert failing == set(extremes.KNOWN_GAPS), [_explain(report[n]) for n in failing - set(extremes.KNOWN_GAPS)]
    assert all(r.wall_s > 0 and r.run and r.outcome for r in report.values())


def test_matrix_covers_the_issue_rows():
    issue_rows = {"mu0", "xi0-viscous", "xi0-poiseuille", "kappa0", "gamma1-0.9", "gamma1-1.2", "level5-10242",
                  "dt-0.5x", "dt-2x", "zeta-1000", "shear-Ca-0.3", "shear-Ca-1", "env-absurd-dt", "recording-dt-2x",
                  "semi-implicit-2x", "semi-implicit-10x"}
    assert issue_rows <= set(extremes.ROWS)
    assert {r.expected for r in extremes.ROWS.values()} <= {"closed form", "invariant", "named error", "rejected"}


def test_stopping_rows_check_the_error_and_the_kept_state(report):
    """A named-error row is only a pass if it also checked the error's fields and the state kept."""
    for r in report.values():
        if r.expected_outcome != "named error":
            continue
        quantities = " / ".join(c.quantity for c in r.checks)
        assert "defects" in quantities and "non-finite" in quantities, (r.row, quantities)
        assert "stopped with a named SolverError" in quantities or "info['failure']" in quantities, r.row


def test_closed_form_rows_compare_with_a_closed_form(report):
    for r in report.values():
        if r.expected_outcome == "closed form":
            assert r.checks[0].kind == "relative" and r.checks[0].tolerance <= 0.01, r.row


# -- the row machinery can fail ------------------------------------------------------------------

def test_state_defects_finds_nan_and_folded_faces():
    m = icosphere(2, 10.0)
    assert extremes.state_defects(m.vertices, m.faces) == []
    x = m.vertices.copy()
    x[5, 1] = np.nan
    assert "non-finite" in extremes.state_defects(x, m.faces)[0]
    x = m.vertices.copy()
    i = m.faces[0, 0]
    ring = m.topology.neighbor_idx[m.topology.neighbor_ptr[i]:m.topology.neighbor_ptr[i + 1]]
    ring = ring[ring != i]
    c = x[ring].mean(axis=0)
    x[i] = c + 1.6 * (x[ring[0]] - c)                      # drag a vertex across its one-ring
    assert "inverted" in extremes.state_defects(x, m.faces)[0]


def test_a_run_that_does_not_stop_fails_a_named_error_row():
    res = extremes.RowResult("probe", "stable run", "", "named error")
    sim = Simulation(preset("migration", level=2))
    extremes._expect_stop(res, sim, lambda: sim.step(3))
    assert not res.passed and "without stopping" in res.outcome


def test_a_row_that_raises_is_reported_as_a_failure(monkeypatch):
    def broken(res):
        raise KeyError("missing")
    monkeypatch.setitem(extremes.ROWS, "broken", extremes.Row("broken", "probe", "closed form", broken))
    r = extremes.run_row("broken")
    assert not r.passed and "KeyError" in r.outcome
    with pytest.raises(ValueError, match="unknown extremes row"):
        extremes.run_extremes(["nope"])


# -- how a user runs it ----------------------------------------------------------------------------

def test_cellenv_validate_extremes_prints_rows_and_json(capsys):
    import json
    assert cli.main(["validate", "extremes", "--set", "rows=dt-2x,xi0-inviscid-rejected", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {r["case"] for r in rows} == {"extremes:dt-2x", "extremes:xi0-inviscid-rejected"}
    assert all(r["passed"] for r in rows)
    assert {"quantity", "simulated", "expected", "expected_outcome", "outcome", "wall_s"} <= set(rows[0])
    assert "OscillationError" in rows[0]["outcome"] or "InvertedFaceError" in rows[0]["outcome"]
    assert cli.main(["validate", "extremes", "--set", "rows=xi0-inviscid-rejected"]) == 0
    out = capsys.readouterr().out
    assert "extremes:xi0-inviscid-rejected" in out and "outcome: Scene.xi = 0" in out


def test_cellenv_validate_extremes_rejects_levels_and_other_overrides(capsys):
    assert cli.main(["validate", "extremes", "--level", "3"]) == 2
    assert "--level" in capsys.readouterr().err
    assert cli.main(["validate", "extremes", "--set", "gamma1=2"]) == 2
    assert "rows=NAME" in capsys.readouterr().err
    assert cli.main(["validate", "extremes", "--set", "rows=nope"]) == 2
    assert "unknown extremes row" in capsys.readouterr().err


def test_extremes_is_not_in_the_default_validate_set():
    from solver.validation import registry as validation
    assert "extremes" in validation.SLOW_CASES and "extremes" not in validation.CASES


def test_markdown_report_and_module_entry_point(capsys):
    assert extremes.main(["xi0-inviscid-rejected"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| row | regime | expected | measured | outcome |") and "| xi0-inviscid-rejected |" in out


def test_importing_the_matrix_imports_no_env_or_recording_library():
    code = ("import sys, solver.validation.extremes, solver.validation.cases; "
            "print(sorted(m for m in ('gymnasium', 'rerun', 'mcap', 'cellenv') if m in sys.modules)); "
            "print(sorted(n for n, r in solver.validation.extremes.ROWS.items() if r.needs != 'solver')); "
            "import cellenv.extremes_rows; "
            "print(sorted(n for n, r in solver.validation.extremes.ROWS.items() if r.needs == 'cellenv'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:3] == ["[]", "[]", str(sorted(CELLENV_ROWS))]


def test_the_env_and_recording_rows_come_from_cellenv():
    assert set(extremes_rows.ROW_NAMES) == CELLENV_ROWS <= set(extremes.ROWS)
    for name in CELLENV_ROWS:
        row = extremes.ROWS[name]
        assert row.needs == "cellenv" and row.fn.__module__ == "cellenv.extremes_rows", name
    assert {n for n, r in extremes.ROWS.items() if r.fn.__module__ != "solver.validation.extremes"} == CELLENV_ROWS
    assert list(extremes.ROWS)[-4:] == list(extremes_rows.ROW_NAMES)      # after the solver rows, as before


def test_a_cellenv_row_asked_of_the_bare_solver_matrix_names_where_it_lives():
    code = "import solver.validation.extremes as e; e.run_extremes(['env-dt-1'])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "unknown extremes row(s) ['env-dt-1']" in r.stderr and "cellenv.extremes_rows" in r.stderr


def test_cellenv_validate_extremes_runs_the_cellenv_rows_in_a_fresh_process():
    """cmd_validate imports cellenv.extremes_rows itself (this module's import does not count)."""
    import json
    r = subprocess.run([sys.executable, "-m", "cellenv", "validate", "extremes", "--set",
                        "rows=env-dt-1,recording-nan-tension", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert {row["case"] for row in rows} == {"extremes:env-dt-1", "extremes:recording-nan-tension"}
    assert all(row["passed"] for row in rows)
    nan_rows = [row for row in rows if row["case"] == "extremes:recording-nan-tension"]
    assert nan_rows[0]["outcome"].startswith("non_finite at step")
    assert {"non-finite values in the mcap frames", "non-finite values in the rrd frames",
            "mcap summary stores the failure"} <= {row["quantity"] for row in nan_rows}
