"""The command line as a user runs it: `cellenv validate`, `cellenv run`, `cellenv info`."""
import json
import subprocess
import sys

import numpy as np
import pytest

from cellenv import cli


def test_validate_json_rows_have_the_documented_fields(capsys):
    assert cli.main(["validate", "sphere", "--levels", "2", "3", "4", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 12
    for r in rows:
        assert {"case", "level", "n_vertices", "quantity", "simulated", "expected", "rel_error"} <= set(r)
    area = [r for r in rows if r["quantity"] == "area"]
    assert [r["n_vertices"] for r in area] == [162, 642, 2562]
    assert abs(area[-1]["order"] - 2) < 0.1


def test_validate_set_recomputes_the_closed_form(capsys):
    assert cli.main(["validate", "migration", "--level", "3", "--set", "gamma1=0.2", "--set", "xi=1.0",
                     "--json"]) == 0
    row = [json.loads(l) for l in capsys.readouterr().out.splitlines()][0]
    assert row["expected"] == pytest.approx(2 * 0.2 / (1.0 * 10.0))
    assert row["rel_error"] < 0.03


def test_validate_exits_1_when_a_case_misses(monkeypatch, capsys):
    from solver.validation import registry as validation
    from solver.validation.result import CaseResult

    def failing(levels=None, overrides=()):
        r = CaseResult("sphere")
        r.add(2, 162, "area", 1.0, 2.0, tolerance=1e-3)
        return r

    monkeypatch.setitem(validation.CASES, "sphere", failing)
    assert cli.main(["validate", "sphere"]) == 1
    out = capsys.readouterr()
    assert "FAIL" in out.out and "FAILED: sphere" in out.err


def test_validate_rejects_unknown_case_and_bad_set(capsys):
    assert cli.main(["validate", "nope"]) == 2
    assert "unknown validation case" in capsys.readouterr().err
    assert cli.main(["validate", "sphere", "--set", "xi=-1"]) == 2
    assert "Scene.xi" in capsys.readouterr().err


def test_validate_writes_plots(tmp_path, capsys):
    assert cli.main(["validate", "sphere", "--levels", "2", "3", "--plots", str(tmp_path)]) == 0
    png = tmp_path / "sphere.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_run_writes_a_loadable_trajectory(tmp_path):
    from cellenv.recording import load_trajectory
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "cellenv", "run", "migration", "--out", str(out),
                           "--steps", "30", "--every", "10", "--quiet", "--set", "level=2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["frames"] == 4 and summary["failure"] is None
    assert summary["files"] == ["scene.json", "run.rrd", "run.mcap", "checkpoint.npz"]
    for name in ("run.mcap", "run.rrd"):
        traj = load_trajectory(out / name)
        assert len(traj) == 4 and traj.vertices[0].shape == (162, 3) and traj.faces[0].shape == (320, 3)
        assert np.all(np.diff(traj.centroid[:, 0]) > 0)            # migrating along +x
        assert traj.metadata["scene"]["gamma1"] == 0.4 and traj.metadata["version"]
    traj = load_trajectory(out / "run.mcap")
    assert list(traj.step) == [0, 10, 20, 30] and "min_angle_deg" in traj.diagnostics[-1]
    meta = json.loads((out / "scene.json").read_text())
    assert meta["scene"]["gamma1"] == 0.4 and meta["version"]
    assert not list(out.glob("*.tmp"))


def test_info_lists_presets(capsys):
    assert cli.main(["info"]) == 0
    assert "migration" in capsys.readouterr().out


def test_run_resumes_from_its_checkpoint_bitwise(tmp_path):
    """`cellenv run --resume DIR/checkpoint.npz` continues exactly where the first run stopped."""
    from cellenv.recording import load_trajectory
    common = ["--every", "10", "--quiet"]
    assert cli.main(["run", "migration", "--out", str(tmp_path / "a"), "--steps", "30", "--set", "level=2",
                     *common]) == 0
    assert cli.main(["run", "--resume", str(tmp_path / "a" / "checkpoint.npz"), "--out", str(tmp_path / "b"),
                     "--steps", "20", *common]) == 0
    assert cli.main(["run", "migration", "--out", str(tmp_path / "c"), "--steps", "50", "--set", "level=2",
                     *common]) == 0
    b, c = load_trajectory(tmp_path / "b" / "run.mcap"), load_trajectory(tmp_path / "c" / "run.mcap")
    assert b.step[-1] == c.step[-1] == 50 and b.time[-1] == c.time[-1]
    assert np.array_equal(b.vertices[-1], c.vertices[-1])
    meta = json.loads((tmp_path / "b" / "scene.json").read_text())
    assert meta["resumed_from"]["step"] == 30


def test_run_resume_rejects_a_bad_checkpoint_and_set(tmp_path, capsys):
    (tmp_path / "bad.npz").write_text("nope")
    assert cli.main(["run", "--resume", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "bad.npz" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
