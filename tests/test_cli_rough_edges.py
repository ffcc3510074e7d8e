"""Rough edges a new user hit, each given a clear behaviour (#26): a mistyped option is reported by
its subcommand with the nearest option; ``--steps 0`` is refused before anything is written;
``cellenv bench`` alone says what to choose; the help gives each preset's own duration and lists every
subcommand; ``Simulation.run(t_end=...)`` stops where its docstring says."""
from __future__ import annotations

import math

import pytest

import solver
from cellenv import cli
from solver.scene import PRESETS


def _fails(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


def test_a_mistyped_option_gets_the_subcommands_usage_and_the_nearest_option(tmp_path, capsys):
    err = _fails(["run", "--tend", "5", "--out", str(tmp_path / "r")], capsys)
    assert err.startswith("usage: cellenv run ")
    assert "cellenv run: error: unrecognized arguments: --tend" in err and "did you mean --t-end?" in err
    assert not (tmp_path / "r").exists()
    err = _fails(["validate", "--jsn"], capsys)
    assert err.startswith("usage: cellenv validate ") and "did you mean --json?" in err
    err = _fails(["bench", "tradeoff", "--quik"], capsys)
    assert err.startswith("usage: cellenv bench tradeoff ") and "did you mean --quick?" in err


def test_unknown_words_without_a_near_option_still_name_the_subcommand(capsys):
    err = _fails(["info", "--zzzzzz"], capsys)
    assert err.startswith("usage: cellenv info") and "unrecognized arguments: --zzzzzz" in err
    assert "did you mean" not in err


@pytest.mark.parametrize("steps", ["0", "-3", "2.5"])
def test_steps_below_one_is_refused_before_anything_is_written(steps, tmp_path, capsys):
    err = _fails(["run", "migration", "--out", str(tmp_path / "r"), "--steps", steps], capsys)
    assert "argument --steps" in err and "allowed is an integer >= 1" in err
    assert not (tmp_path / "r").exists()


def test_bench_alone_lists_the_benchmarks(capsys):
    assert cli.main(["bench"]) == 2
    err = capsys.readouterr().err
    assert "usage: cellenv bench" in err and "cellenv bench step" in err and "cellenv bench tradeoff" in err
    assert "required" not in err


def test_run_help_gives_every_presets_own_duration():
    parser = cli.build_parser()
    run = parser._subcommand_parser(parser.parse_args(["run", "--out", "x"]))
    text = " ".join(run.format_help().split())
    for name, scene in PRESETS.items():
        assert f"{name} {scene.duration:g} τ" in text, name


def test_top_level_help_lists_every_subcommand():
    parser = cli.build_parser()
    first_line = cli.__doc__.splitlines()[0]
    import argparse
    names = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)][0].choices
    for name in names:
        assert name in first_line, name
        assert f"cellenv {name}" in parser.format_help(), name


def test_run_to_a_time_with_a_fixed_dt_stops_at_the_first_step_past_it():
    sim = solver.Simulation(solver.preset("migration", level=1))
    dt = sim.dt
    sim.run(t_end=5.0)
    assert sim.step_count == math.ceil(5.0 / dt - 1e-9)
    assert 5.0 <= sim.time < 5.0 + dt
    assert sim.time == pytest.approx(sim.step_count * dt, rel=1e-12)


def test_run_to_a_time_with_an_adaptive_dt_lands_on_it():
    sim = solver.Simulation(solver.preset("migration", level=1, dt_control="displacement"))
    sim.run(t_end=5.0)
    assert sim.time == pytest.approx(5.0, abs=1e-9)
