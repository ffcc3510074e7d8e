"""The command line as a newcomer meets it: --version, help that lists every case and preset, an info
page with the envs, validate rows as they finish, warnings that point at the user's own line."""
import subprocess
import sys
import warnings

import pytest

import solver
from cellenv import cli
from solver.scene import PRESETS
from solver.validation import registry


def _help(capsys, *argv):
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"cellenv {solver.__version__}"


def test_top_level_help_has_no_rest_markup(capsys):
    out = _help(capsys)
    assert "``" not in out and ":func:" not in out and ":mod:" not in out
    for command in ("run", "replay", "validate", "bench", "info"):
        assert f"cellenv {command}" in out


def test_validate_help_lists_every_case_fast_and_slow(capsys):
    out = " ".join(_help(capsys, "validate").split())
    for name in [*registry.CASES, *registry.SLOW_CASES]:
        assert name in out, name
    assert "extremes" in out


def test_run_help_lists_the_presets(capsys):
    out = " ".join(_help(capsys, "run").split())
    for name in PRESETS:
        assert name in out
    assert "--overwrite" in out and "--checkpoint-every" in out


def test_info_shows_envs_and_their_presets(capsys):
    from cellenv.envs import ENV_ID, ENV_PRESETS
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    assert ENV_ID in out
    for env_id in ("cellenv/FlowNavigation-v0", "cellenv/ShapeControl-v0", "cellenv/SelfPolarizingCell-v0"):
        assert env_id in out
    assert "semi-implicit" in out                      # the accurate preset's stepper
    for name in (*ENV_PRESETS, *PRESETS):
        assert name in out
    assert "642 vertices" in out and "2562 vertices" in out


def test_validate_prints_each_case_as_it_finishes(monkeypatch, capsys):
    from solver.validation.result import CaseResult
    seen = {}

    def first(levels=None, overrides=()):
        r = CaseResult("first")
        r.add(2, 162, "area", 1.0, 1.0, tolerance=1e-3)
        return r

    def second(levels=None, overrides=()):
        seen["before second"] = capsys.readouterr().out     # what the user saw while this case ran
        r = CaseResult("second")
        r.add(2, 162, "volume", 2.0, 2.0, tolerance=1e-3)
        return r

    monkeypatch.setattr(registry, "CASES", {"first": first, "second": second})
    assert cli.main(["validate"]) == 0
    assert "first" in seen["before second"] and "area" in seen["before second"]
    assert "second" not in seen["before second"]
    assert "volume" in capsys.readouterr().out


def test_validate_json_streams_too(monkeypatch, capsys):
    from solver.validation.result import CaseResult
    seen = {}

    def first(levels=None, overrides=()):
        r = CaseResult("first")
        r.add(2, 162, "area", 1.0, 1.0, tolerance=1e-3)
        return r

    def second(levels=None, overrides=()):
        seen["out"] = capsys.readouterr().out
        return CaseResult("second")

    monkeypatch.setattr(registry, "CASES", {"first": first, "second": second})
    assert cli.main(["validate", "--json"]) == 0
    assert '"case": "first"' in seen["out"]


def test_unknown_case_is_refused_before_any_case_runs(monkeypatch, capsys):
    ran = []
    monkeypatch.setattr(registry, "CASES", {"sphere": lambda levels=None, overrides=(): ran.append(1)})
    assert cli.main(["validate", "sphere", "nope"]) == 2
    assert not ran and "nope" in capsys.readouterr().err


def test_stability_warning_points_at_the_callers_line(tmp_path):
    from cellenv.cli.run import run_scene
    from solver.stepping.integrate import StabilityWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_scene("migration", tmp_path / "o", steps=1, overrides=["level=2", "dt=1"], progress=False,
                  handle_signals=False)
    w = [c for c in caught if issubclass(c.category, StabilityWarning)]
    assert w and w[0].filename == __file__


def test_the_command_line_shows_the_warning_without_a_source_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "cellenv", "run", "--out", str(tmp_path / "o"), "--quiet",
                        "--steps", "1", "--set", "level=2", "--set", "dt=1"], capture_output=True, text=True,
                       timeout=300)
    assert "cellenv: StabilityWarning: Scene.dt = 1 exceeds" in r.stderr
    assert "run.py" not in r.stderr and "warnings.warn" not in r.stderr
