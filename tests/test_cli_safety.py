"""Nothing lost, nothing run: `cellenv run` and `cellenv replay` never destroy a previous run or an
input, a killed or interrupted run resumes from its periodic checkpoint, scene.json tells how a run
ended, and a recording never chooses what gets imported."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cellenv import cli
from cellenv.recording import load_trajectory

SMALL = ["--set", "level=2", "--quiet"]


def _run(out, *extra):
    return cli.main(["run", "migration", "--out", str(out), *SMALL, *extra])


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "a"
    assert _run(out, "--steps", "30") == 0
    return out


def test_an_existing_run_is_not_replaced_without_overwrite(first_run, capsys):
    before = _files(first_run)
    assert _run(first_run, "--steps", "5") == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--overwrite" in err
    assert _files(first_run) == before


def test_overwrite_replaces_a_run_but_a_failed_run_never_does(tmp_path, capsys):
    out = tmp_path / "a"
    assert _run(out, "--steps", "30") == 0
    good = _files(out)
    # dt = 1 is far above the explicit limit: the run fails numerically within a few steps
    with pytest.warns(Warning):
        assert _run(out, "--steps", "40", "--set", "dt=1", "--overwrite") == 1
    assert "the previous run" in capsys.readouterr().err
    assert {k: v for k, v in _files(out).items()} == good
    failed = json.loads((out / "failed-run" / "scene.json").read_text())
    assert failed["status"] == "failed" and failed["failure"]["reason"]
    assert (out / "failed-run" / "failure_state.npz").exists()
    assert _run(out, "--steps", "40", "--overwrite") == 0
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "finished" and meta["steps"] == 40
    assert load_trajectory(out / "run.mcap").step[-1] == 40 and not (out / ".partial").exists()


@pytest.mark.parametrize("out, needle", [("", "--out '' is invalid"), ("/proc/cellenv-x", "cannot create"),
                                         ("FILE", "is an existing file")])
def test_bad_out_paths_are_clear_errors(tmp_path, capsys, out, needle):
    if out == "FILE":
        out = tmp_path / "file.txt"
        out.write_text("keep me")
    assert cli.main(["run", "migration", "--out", str(out), *SMALL, "--steps", "2"]) == 2
    assert needle in capsys.readouterr().err
    if out == tmp_path / "file.txt":
        assert out.read_text() == "keep me"
    assert not list(tmp_path.glob("**/run.mcap"))


def test_steps_with_t_end_is_an_error(tmp_path, capsys):
    assert _run(tmp_path / "o", "--steps", "3", "--t-end", "5") == 2
    assert "--steps 3 and --t-end 5.0 cannot be combined" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_resume_of_a_non_checkpoint_and_a_tiny_radius_are_clear_errors(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("# hello\n")
    assert cli.main(["run", "--resume", str(readme), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is not a checkpoint" in err and "allow_pickle" not in err
    assert cli.main(["run", "migration", "--out", str(tmp_path / "o"), "--quiet", "--set", "radius=1e-300"]) == 2
    assert "Scene.radius = 1e-300" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_validate_plots_into_an_unwritable_place_is_a_clear_error(capsys):
    assert cli.main(["validate", "sphere", "--level", "2", "--plots", "/proc/cellenv-x"]) == 2
    assert "--plots /proc/cellenv-x" in capsys.readouterr().err


def test_periodic_checkpoints_and_status(tmp_path):
    out = tmp_path / "p"
    assert _run(out, "--steps", "60", "--every", "2", "--checkpoint-every", "5") == 0
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "finished" and meta["checkpoint"]["step"] == 60
    assert meta["files"] == ["run.rrd", "run.mcap", "checkpoint.npz"]


def _start(out, steps=100000):
    return subprocess.Popen([sys.executable, "-m", "cellenv", "run", "migration", "--out", str(out), *SMALL,
                             "--steps", str(steps), "--every", "1", "--checkpoint-every", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})


def _wait_for_checkpoint(out, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            meta = json.loads((out / "scene.json").read_text())
            if meta.get("checkpoint") and meta["checkpoint"]["step"] >= 10:
                return meta
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    proc.kill()
    pytest.fail("no checkpoint appeared")


def _resumes_bitwise(tmp_path, checkpoint):
    from solver import Simulation, preset
    resumed = Simulation.from_checkpoint(checkpoint)
    fresh = Simulation(preset("migration", level=2))
    fresh.step(resumed.step_count + 7)
    resumed.step(7)
    assert np.array_equal(np.asarray(fresh.vertices), np.asarray(resumed.vertices))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_run_checkpoints_says_so_and_resumes(tmp_path, sig):
    out = tmp_path / "i"
    proc = _start(out)
    _wait_for_checkpoint(out, proc)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, stderr
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "interrupted" and "--resume" in stderr
    traj = load_trajectory(out / "run.mcap", recover=True)
    assert meta["checkpoint"]["step"] == traj.step[-1]            # the checkpoint is the last frame
    _resumes_bitwise(tmp_path, out / "checkpoint.npz")
    assert cli.main(["run", "--resume", str(out / "checkpoint.npz"), "--out", str(tmp_path / "j"), "--quiet",
                     "--steps", "5"]) == 0


def test_a_killed_run_leaves_a_resumable_checkpoint_and_says_running(tmp_path):
    out = tmp_path / "k"
    proc = _start(out)
    _wait_for_checkpoint(out, proc)
    proc.kill()
    proc.communicate(timeout=60)
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "running" and meta["pid"] == proc.pid    # not finished: it was killed
    _resumes_bitwise(tmp_path, out / meta["checkpoint"]["file"])


def test_replay_to_rerun_never_writes_onto_its_input(first_run, capsys):
    src = first_run / "run.mcap"
    before = src.read_bytes()
    for target in (src, first_run / ".." / first_run.name / "run.mcap"):
        assert cli.main(["replay", str(src), "--to-rerun", str(target)]) == 2
        assert "is the input recording itself" in capsys.readouterr().err
    link = first_run.parent / "link.rrd"
    link.symlink_to(src)
    assert cli.main(["replay", str(src), "--to-rerun", str(link)]) == 2
    assert src.read_bytes() == before


@pytest.mark.parametrize("tol", ["nan", "inf", "-1"])
def test_replay_rejects_a_bad_tolerance(first_run, capsys, tol):
    assert cli.main(["replay", str(first_run / "run.mcap"), "--verify", f"--tolerance={tol}"]) == 2
    assert f"--tolerance {float(tol)} is invalid" in capsys.readouterr().err


def test_replay_verify_of_a_resumed_recording_is_exact(first_run, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["run", "--resume", str(first_run / "checkpoint.npz"), "--out", str(out), "--quiet",
                     "--steps", "20", "--every", "5"]) == 0
    capsys.readouterr()
    assert cli.main(["replay", str(out / "run.mcap"), "--verify", "--json"]) == 0
    v = json.loads(capsys.readouterr().out)["verify"]
    assert v["ok"] and v["max_deviation"] == 0.0 and v["frames_compared"] == 5


def _env_recording(tmp_path, env_id):
    """A real env recording whose source.env_id is then rewritten (an MCAP metadata record)."""
    import gymnasium as gym
    from mcap.reader import make_reader
    from mcap.writer import Writer

    import cellenv  # noqa: F401
    from cellenv.recording import RecordTrajectory
    env = RecordTrajectory(gym.make("cellenv/CellMigration-v0"), tmp_path / "rec", formats=("mcap",))
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    env.close()
    src = next((tmp_path / "rec").glob("*.mcap"))
    dst = tmp_path / "evil.mcap"
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo)
        w.start()
        s = r.get_summary()
        ids = {}
        for sid, sc in s.schemas.items():
            ids[sid] = w.register_schema(sc.name, sc.encoding, sc.data)
        chans = {cid: w.register_channel(c.topic, c.message_encoding, ids.get(c.schema_id, 0), c.metadata)
                 for cid, c in s.channels.items()}
        for m in r.iter_metadata():
            md = dict(m.metadata)
            if m.name == "cellenv" and "source" in md:
                src_meta = json.loads(md["source"])
                src_meta["env_id"] = env_id
                md["source"] = json.dumps(src_meta)
            w.add_metadata(m.name, md)
        for _, ch, msg in r.iter_messages(log_time_order=False):
            w.add_message(chans[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


def test_verify_never_imports_what_a_recording_names(tmp_path, capsys):
    path = _env_recording(tmp_path, "this:Zen-v0")
    sys.modules.pop("this", None)
    assert cli.main(["replay", str(path), "--verify"]) == 2
    out = capsys.readouterr()
    assert "not an environment cellenv registered" in out.err and "Beautiful is better" not in out.out
    assert "this" not in sys.modules


def test_verify_accepts_cellenvs_own_env(tmp_path, capsys):
    path = _env_recording(tmp_path, "cellenv/CellMigration-v0")
    assert cli.main(["replay", str(path), "--verify"]) == 0


@pytest.mark.parametrize("target", [[1e300, 0.0, 0.0], [0.0, -2e6, 0.0]])
def test_a_reset_target_beyond_float32_reach_is_refused(target):
    import gymnasium as gym

    import cellenv  # noqa: F401
    env = gym.make("cellenv/CellMigration-v0")
    with pytest.raises(ValueError, match=r"options\['target'\].*within ±1e\+06 l"):
        env.reset(seed=0, options={"target": target})
    env.close()
    env = gym.make("cellenv/CellMigration-v0")
    obs, _ = env.reset(seed=0, options={"target": [1e6, 0.0, 0.0]})     # the bound itself is fine
    _, reward, *_ = env.step(np.zeros(3, dtype=np.float32))
    assert np.isfinite(obs["target"]).all() and np.isfinite(reward)
    env.close()
