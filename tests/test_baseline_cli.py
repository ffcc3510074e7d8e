"""The four baseline command lines: one seed syntax, --help lists the controllers, bad values give
argparse's one-line error (exit 2, no traceback), worker processes give the same per-seed results."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from cellenv.envs import baseline, flow_baseline, selfpol_baseline, shape_baseline
from cellenv.envs.baseline_cli import parse_seeds

MODULES = {"cellenv.envs.baseline": baseline, "cellenv.envs.flow_baseline": flow_baseline,
           "cellenv.envs.shape_baseline": shape_baseline, "cellenv.envs.selfpol_baseline": selfpol_baseline}


def test_seed_syntax():
    assert parse_seeds("10000:10020") == range(10000, 10020)
    assert parse_seeds("20") == range(20)
    for bad in ("0", "-3", "5:3", "5:5", "a:b", "1:2:3", "", "2.5", "-1:4"):
        with pytest.raises(argparse.ArgumentTypeError, match="allowed is A:B"):
            parse_seeds(bad)


@pytest.mark.parametrize("module", MODULES)
def test_help_lists_the_controllers(module, capsys):
    with pytest.raises(SystemExit) as e:
        MODULES[module].main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert f"python -m {module}" in text
    for name in MODULES[module].CONTROLLERS:
        assert f"{name}:" in text
    assert "A:B" in text and "count N" in text


@pytest.mark.parametrize("module", MODULES)
@pytest.mark.parametrize("argv,flag", [(["--seeds", "5:3"], "--seeds"), (["--seeds", "x"], "--seeds"),
                                       (["--controllers", "foo"], "--controllers"),
                                       (["--workers", "0"], "--workers"), (["--preset", "slow"], "--preset")])
def test_bad_values_are_one_line_errors(module, argv, flag, capsys):
    with pytest.raises(SystemExit) as e:
        MODULES[module].main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {flag}" in err and "Traceback" not in err
    assert "allowed" in err or "invalid choice" in err


@pytest.mark.parametrize("argv", [["--flow-fraction", "2"], ["--flow-fraction", "0.8:0.5"],
                                  ["--shear-fraction", "x"], ["--shear-fraction", "1.5"]])
def test_flow_baseline_fraction_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        flow_baseline.main(argv)
    assert e.value.code == 2 and f"error: argument {argv[0]}" in capsys.readouterr().err


def test_bad_value_from_the_command_line_has_no_traceback():
    r = subprocess.run([sys.executable, "-m", "cellenv.envs.flow_baseline", "--controllers", "foo"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "allowed are random, aim, compensating" in r.stderr


def test_workers_give_the_same_per_seed_results(tmp_path):
    out = {}
    for k in (1, 2):
        path = tmp_path / f"w{k}.json"
        assert baseline.main(["--seeds", "10000:10002", "--workers", str(k), "--json", str(path)]) == 0
        out[k] = json.loads(path.read_text())["polarity"]["episodes"]
    strip = [[{k: v for k, v in e.items() if k != "wall_s"} for e in eps] for eps in out.values()]
    assert strip[0] == strip[1] and [e["seed"] for e in strip[0]] == [10000, 10001]
