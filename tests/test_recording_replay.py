"""``cellenv run`` → recordings → ``cellenv replay`` (summary, --to-rerun, --verify)."""
import json
import subprocess
import sys

import numpy as np
import pytest

import solver
from cellenv import cli
from cellenv.recording import Recorder, load_trajectory


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert cli.main(["run", "migration", "--out", str(out), "--steps", "40", "--every", "5", "--quiet",
                     "--set", "level=2"]) == 0
    return out


def replay_json(capsys, *args):
    rc = cli.main(["replay", *map(str, args), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_summary(run_dir, capsys):
    rc, out = replay_json(capsys, run_dir / "run.mcap")
    s = out["summary"]
    assert rc == 0 and s["frames"] == 9 and s["steps"] == [0, 40] and s["complete"]
    sim = solver.Simulation(solver.preset("migration", level=2))
    assert s["duration"] == pytest.approx(40 * sim.dt)
    assert s["mean_speed"] == pytest.approx(2 * 0.4 / (0.5 * 10), rel=0.3)      # the closed-form speed
    rc, out2 = replay_json(capsys, run_dir / "run.rrd")
    assert out2["summary"]["frames"] == 9
    assert out2["summary"]["distance_travelled"] == pytest.approx(s["distance_travelled"], rel=1e-5)
    assert cli.main(["replay", str(run_dir / "run.mcap")]) == 0
    text = capsys.readouterr().out
    assert "frames 9" in text and "distance travelled" in text and "mean speed" in text


def test_verify_deterministic_run(run_dir, capsys):
    rc, out = replay_json(capsys, run_dir / "run.mcap", "--verify")
    v = out["verify"]
    assert rc == 0 and v["ok"] and v["frames_compared"] == 9 and v["max_deviation"] <= 1e-12
    rc, out = replay_json(capsys, run_dir / "run.rrd", "--verify")
    assert rc == 0 and 0 < out["verify"]["max_deviation"] < 1e-5                 # float32 storage


def test_verify_catches_a_deviation(tmp_path, capsys):
    sim = solver.Simulation(solver.preset("migration", level=2))
    rec = Recorder(mcap=tmp_path / "t.mcap", scene=sim.scene, metadata={"dt": sim.dt}, backend="thread")
    for k in range(4):
        x = np.array(sim.vertices)
        if k == 2:
            x[5, 0] += 1e-9
        rec.record(time=sim.time, step=sim.step_count, vertices=x, faces=sim.faces)
        sim.step(3)
    rec.close()
    rc, out = replay_json(capsys, tmp_path / "t.mcap", "--verify")
    assert rc == 1 and not out["verify"]["ok"] and out["verify"]["worst_frame"] == 2
    assert out["verify"]["max_deviation"] == pytest.approx(1e-9, rel=1e-3)


def test_to_rerun(run_dir, tmp_path, capsys):
    out_rrd = tmp_path / "conv.rrd"
    rc, out = replay_json(capsys, run_dir / "run.mcap", "--to-rerun", out_rrd)
    assert rc == 0 and out["to_rerun"]["frames"] == 9
    proc = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(out_rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    a, b = load_trajectory(run_dir / "run.mcap"), load_trajectory(out_rrd)
    assert len(a) == len(b) and all(np.array_equal(x.astype(np.float32), y) for x, y in zip(a.vertices, b.vertices))
    assert b.metadata["scene"] == a.metadata["scene"]
    assert cli.main(["replay", str(run_dir / "run.rrd"), "--to-rerun", str(tmp_path / "x.rrd")]) == 2
    assert "already a rerun recording" in capsys.readouterr().err


def test_bad_files(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "missing.mcap" in capsys.readouterr().err
    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 100)
    assert cli.main(["replay", str(tmp_path / "junk.mcap")]) == 2
    assert "junk.mcap" in capsys.readouterr().err


def test_recover_flag_reads_a_torn_file(tmp_path, capsys):
    sim = solver.Simulation(solver.preset("migration", level=2))
    rec = Recorder(mcap=tmp_path / "r.mcap", scene=sim.scene, metadata={"dt": sim.dt}, backend="thread")
    for k in range(31):
        rec.record_simulation(sim)
        sim.step(1)
        if k % 5 == 4:
            rec.flush()                        # one chunk per flush
    rec.close()
    data = (tmp_path / "r.mcap").read_bytes()
    (tmp_path / "torn.mcap").write_bytes(data[: int(len(data) * 0.7)])
    assert cli.main(["replay", str(tmp_path / "torn.mcap")]) == 2
    assert "truncated" in capsys.readouterr().err
    rc, out = replay_json(capsys, tmp_path / "torn.mcap", "--recover", "--verify")
    assert out["summary"]["recovered"] and 0 < out["summary"]["frames"] < 31
    assert rc == 0 and out["verify"]["ok"] and out["verify"]["max_deviation"] <= 1e-12   # fewer frames, all exact
