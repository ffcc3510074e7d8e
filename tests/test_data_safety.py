"""Data safety, round 2: nothing a file or a signal hands cellenv chooses what it does.

One test per defect of the second round of attacks (docs/guide/data-safety.md states the
guarantees these tests check): metadata describes and never directs; the checkpoint fingerprint
covers every header field and array; a group SIGTERM ends a run ``interrupted`` with loadable files
and a checkpoint at the signal; a run owns its directory; child processes never import from the
working directory; sizes are checked before inflating; a full disk or a file size limit is a
one-line error with the run marked ``failed``; ``--to-rerun`` never replaces a file silently;
``replay --verify`` is bounded and strict; temporary files are exclusive and cleaned up.
"""
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cellenv import cli
from cellenv.recording import RecordingFormatError, load_trajectory
from solver import Simulation, preset
from solver.checkpoint import CheckpointError

from safety_helpers import (ROOT, cellenv_env, leftovers, mcap_declaring, mcap_zstd_bomb, mount_tmpfs,
                            npz_deflate_bomb, npz_lying_header, one_line_error, rewrite_mcap, run_cellenv,
                            start_cellenv, umount)

SMALL = ["--set", "level=2", "--every", "10", "--quiet"]


def _run(out, *extra, steps=30):
    return cli.main(["run", "migration", "--out", str(out), "--steps", str(steps), *SMALL, *extra])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety") / "run"
    assert _run(d) == 0
    return d


# -- 1. metadata describes, it never directs ------------------------------------------------------

def test_replay_to_rerun_takes_no_path_or_viewer_from_the_file(run_dir, tmp_path, capsys, monkeypatch):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    attack = rewrite_mcap(run_dir / "run.mcap", tmp_path / "attack.mcap", metadata=lambda m: {
        **m, "view": {**m["view"], "mcap": str(victim), "rrd": str(victim), "viewer": True}})
    import cellenv.recording.rerun_sink as rs
    seen = []
    real = rs.RerunSink

    class Spy(real):
        def __init__(self, path, meta, **kw):
            seen.append((str(path), kw.get("viewer")))
            super().__init__(path, meta, **kw)
    monkeypatch.setattr(rs, "RerunSink", Spy)
    out = tmp_path / "out.rrd"
    assert cli.main(["replay", str(attack), "--to-rerun", str(out)]) == 0
    assert victim.read_text() == "precious"
    assert [v for _, v in seen] == [False] and not any(str(victim) == p for p, _ in seen)
    assert len(load_trajectory(out)) == len(load_trajectory(run_dir / "run.mcap"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["attack.mcap", "out.rrd", "victim.txt"]


# -- 2. one header schema, every field fingerprinted ----------------------------------------------

@pytest.fixture(scope="module")
def checkpoint(run_dir):
    with np.load(run_dir / "checkpoint.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(str(arrays.pop("meta"))), arrays


def _save(path, meta, arrays):
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


@pytest.mark.parametrize("field, value", [("dt", 2.0), ("pi0", 1.5), ("v_ref", 1.01), ("time", 3.0),
                                          ("tension_on", None), ("dt_max", 2.0), ("step_count", 1),
                                          ("length_scale", 1.5)])
def test_every_physics_and_stepping_field_is_in_the_fingerprint(checkpoint, tmp_path, field, value):
    meta, arrays = json.loads(json.dumps(checkpoint[0])), checkpoint[1]
    meta[field] = (not meta[field]) if value is None else meta[field] * value + (value if field == "step_count" else 0)
    if field == "dt_max":
        meta["dt"] = meta["dt"]                       # dt <= dt_max still holds: only the fingerprint can tell
    with pytest.raises(CheckpointError, match="fingerprint|header.dt"):
        Simulation.from_checkpoint(_save(tmp_path / "edited.npz", meta, arrays))


def test_an_edited_array_and_an_old_version_are_refused(checkpoint, tmp_path):
    meta, arrays = checkpoint
    x = arrays["vertices"].copy()
    x[0, 0] += 1e-9
    with pytest.raises(CheckpointError, match="an array"):
        Simulation.from_checkpoint(_save(tmp_path / "x.npz", meta, {**arrays, "vertices": x}))
    for version in (1, 2):
        old = {**json.loads(json.dumps(meta)), "version": version}
        old["tension"]["gamma1"] *= 2                 # version 1 skipped the fingerprint entirely
        with pytest.raises(CheckpointError, match=f"version {version} is not accepted"):
            Simulation.from_checkpoint(_save(tmp_path / f"v{version}.npz", old, arrays))


def test_dt_beyond_dt_max_is_refused(checkpoint, tmp_path):
    meta = {**checkpoint[0], "dt": 1e9}
    with pytest.raises(CheckpointError, match="header.dt"):
        Simulation.from_checkpoint(_save(tmp_path / "dt.npz", meta, checkpoint[1]))


# -- 3. signals to the whole process group --------------------------------------------------------

def _wait_for(path, proc, timeout=120):
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)


def check_interrupted(out, rc) -> None:
    """An interrupted run: status interrupted, complete recordings, a checkpoint of the last frame."""
    assert rc == 128 + signal.SIGTERM
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "interrupted" and meta["failure"] is None
    traj = load_trajectory(out / "run.mcap")                  # complete: no recover needed
    assert traj.summary and len(load_trajectory(out / "run.rrd")) == len(traj)
    sim = Simulation.from_checkpoint(out / "checkpoint.npz")
    assert sim.step_count == meta["checkpoint"]["step"] == int(traj.step[-1])
    assert np.array_equal(sim.vertices, traj.vertices[-1])
    assert leftovers(out) == []


def test_group_sigterm_ends_the_run_interrupted_with_a_checkpoint_at_the_signal(tmp_path):
    out = tmp_path / "run"
    proc = start_cellenv(["run", "migration", "--out", out, "--steps", "100000", *SMALL])
    _wait_for(out / "run.mcap", proc)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGTERM)                       # what timeout / Slurm / kill -- -PGID send
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err
    check_interrupted(out, proc.returncode)


def test_the_writer_child_ignores_sigint_and_sigterm_and_has_its_own_group(tmp_path):
    from cellenv.recording.transport import ProcessTransport
    t = ProcessTransport()
    try:
        assert os.getpgid(t.proc.pid) == t.proc.pid != os.getpgid(0)
        t.flush()                                             # the child is up and serving
        for sig in (signal.SIGINT, signal.SIGTERM):
            os.kill(t.proc.pid, sig)
        time.sleep(0.3)
        assert t.proc.poll() is None
    finally:
        t.shutdown()
    assert t.proc.returncode == 0


# -- 4. one run owns its directory ----------------------------------------------------------------

def test_a_second_run_on_a_locked_directory_is_refused(tmp_path, capsys):
    from cellenv.files import RunLock
    out = tmp_path / "run"
    out.mkdir()
    lock = RunLock(out)
    try:
        assert _run(out) == 2
        assert "in use by another cellenv run" in capsys.readouterr().err
        assert not (out / "scene.json").exists()
    finally:
        lock.release()
    assert _run(out) == 0


def test_two_concurrent_runs_one_directory(tmp_path):
    out = tmp_path / "run"
    procs = [start_cellenv(["run", "migration", "--out", out, "--steps", "40", *SMALL]) for _ in range(2)]
    results = [(p.wait(300), p.communicate()[1]) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 2], results
    err = next(e for rc, e in results if rc == 2)
    assert one_line_error(err) and ("in use by another cellenv run" in err or "already holds a run" in err)
    meta = json.loads((out / "scene.json").read_text())
    traj = load_trajectory(out / "run.mcap")
    assert meta["status"] == "finished" and traj.metadata["recording_id"] == load_trajectory(out / "run.rrd").metadata["recording_id"]
    assert Simulation.from_checkpoint(out / "checkpoint.npz").step_count == int(traj.step[-1]) == 40


# -- 5. child processes never import from the working directory -----------------------------------

def test_children_do_not_import_a_cellenv_folder_in_the_working_directory(run_dir, tmp_path):
    evil = tmp_path / "cwd"
    (evil / "cellenv" / "recording").mkdir(parents=True)
    marker = tmp_path / "imported"
    for init in (evil / "cellenv" / "__init__.py", evil / "cellenv" / "recording" / "__init__.py"):
        init.write_text(f"open({str(marker)!r}, 'a').write(__name__ + '\\n')\n")
    (evil / "rerun_cli").mkdir()
    (evil / "rerun_cli" / "__init__.py").write_text(f"open({str(marker)!r}, 'a').write('rerun_cli\\n')\n")
    script = tmp_path / "bin" / "record.py"
    script.parent.mkdir()
    script.write_text(f"""
import numpy as np
from cellenv.recording import Recorder, load_trajectory
from solver import preset
from solver.mesh import icosphere
m = icosphere(1)
X, F = m.vertices, m.faces
rec = Recorder(rrd="r.rrd", mcap="r.mcap", scene=preset("migration", level=1))
rec.record(time=0.0, step=0, vertices=X, faces=F)
rec.close()
assert len(load_trajectory("r.rrd")) == 1 and len(load_trajectory({str(run_dir / 'run.rrd')!r})) == 4
""")
    r = subprocess.run([sys.executable, str(script)], cwd=evil, env=cellenv_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert not marker.exists(), marker.read_text()


def test_child_environment_keeps_pythonpath_and_drops_the_implicit_cwd(monkeypatch):
    from cellenv.recording.transport import child_command, child_env
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(["", "/opt/extra", ""]))
    env = child_env()
    entries = env["PYTHONPATH"].split(os.pathsep)
    assert entries[0] == str(ROOT) and "/opt/extra" in entries and "" not in entries
    assert child_command("cellenv.recording.worker")[1] == "-P"


# -- 6. sizes checked before inflating ------------------------------------------------------------

def _peak_rss_mb_of(code: str) -> tuple[int, str]:
    """(growth of the peak RSS [MB] while ``code`` ran, after its imports; what it printed)"""
    imports = "\n".join(ln for ln in code.splitlines() if ln.startswith(("from ", "import ")))
    r = subprocess.run([sys.executable, "-c", "import resource\n" + imports + "\n"
                        "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n" + code + "\n"
                        "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) // 1024)"],
                       env=cellenv_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    return int(lines[-2]), "\n".join(lines[:-2])


def test_a_checkpoint_bomb_is_refused_before_inflating(tmp_path):
    bomb = npz_deflate_bomb(tmp_path / "bomb.npz", megabytes=256)
    assert bomb.stat().st_size < 4 << 20
    rss, out = _peak_rss_mb_of(f"""
from solver.checkpoint import CheckpointError, read
try:
    read({str(bomb)!r})
except CheckpointError as e:
    print(e)""")
    assert "compressed" in out and str(bomb) in out and rss < 100
    with pytest.raises(CheckpointError, match="claims"):
        Simulation.from_checkpoint(npz_lying_header(tmp_path / "lie.npz"))


def test_an_mcap_bomb_is_refused_before_inflating(run_dir, tmp_path):
    bomb = mcap_zstd_bomb(tmp_path / "bomb.mcap", megabytes=96)
    assert bomb.stat().st_size < 1 << 20
    rss, out = _peak_rss_mb_of(f"""
from cellenv.recording import RecordingFormatError, load_trajectory
for recover in (False, True):
    try:
        load_trajectory({str(bomb)!r}, recover=recover)
    except RecordingFormatError as e:
        print(e)""")
    assert out.count("decompression bomb") == 2 and rss < 100
    with pytest.raises(RecordingFormatError, match="declares"):
        load_trajectory(mcap_declaring(run_dir / "run.mcap", tmp_path / "huge.mcap", 1 << 40))


def test_out_of_memory_is_not_reported_as_a_corrupt_file(run_dir, monkeypatch):
    import mcap.reader
    def no_memory(*a, **k):
        raise MemoryError
    monkeypatch.setattr(mcap.reader, "make_reader", no_memory)
    with pytest.raises(RecordingFormatError, match="more memory") as e:
        load_trajectory(run_dir / "run.mcap")
    assert "truncated" not in str(e.value) and "corrupt" not in str(e.value).replace("not known to be corrupt", "")


# -- 7. a full disk, a file size limit ------------------------------------------------------------

def check_failed_on_io(out, rc, err):
    assert rc == 1 and one_line_error(err), err
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "failed" and meta["failure"]["reason"] == "io_error"
    assert leftovers(out) == [], leftovers(out)
    if (out / "checkpoint.npz").exists():
        Simulation.from_checkpoint(out / "checkpoint.npz")        # the last periodic checkpoint is intact
    try:
        load_trajectory(out / "run.mcap", recover=True)              # the frames written before the error
    except RecordingFormatError as e:
        assert "no readable MCAP records" in str(e)                  # the limit struck in the first chunk


def _fsize_limit(nbytes):
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return limit


def test_a_file_size_limit_fails_the_run_in_one_line(tmp_path):
    out = tmp_path / "run"
    rc, _, err = run_cellenv(["run", "migration", "--out", out, "--steps", "100000", "--checkpoint-every", "5",
                              *SMALL], preexec_fn=_fsize_limit(400_000))
    check_failed_on_io(out, rc, err)


@pytest.fixture
def tmpfs(tmp_path):
    where = tmp_path / "tmpfs"
    if not mount_tmpfs(where, "2m"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield where
    umount(where)


def test_a_full_disk_fails_the_run_in_one_line_and_cli_outputs_too(tmpfs, run_dir, capsys):
    out = tmpfs / "run"
    rc, _, err = run_cellenv(["run", "migration", "--out", out, "--steps", "100000", "--checkpoint-every", "5",
                              *SMALL])
    check_failed_on_io(out, rc, err)
    filler = tmpfs / "filler"
    with open(filler, "wb") as f:                  # whatever room is left
        try:
            while True:
                f.write(bytes(1 << 16))
                f.flush()
        except OSError:
            pass
    capsys.readouterr()
    assert cli.main(["replay", str(run_dir / "run.mcap"), "--to-rerun", str(tmpfs / "x.rrd")]) == 2
    e = capsys.readouterr().err
    assert one_line_error(e) and "x.rrd" in e and not (tmpfs / "x.rrd").exists()
    assert cli.main(["export", str(run_dir / "run.mcap"), "--paraview", str(tmpfs / "pv")]) == 2
    e = capsys.readouterr().err
    assert one_line_error(e) and "pv" in e
    assert [p for p in tmpfs.rglob("*") if ".cellenv-tmp" in p.name] == []


# -- 8. --to-rerun never replaces a file silently -------------------------------------------------

def test_to_rerun_refuses_an_existing_output_without_overwrite(run_dir, tmp_path, capsys):
    other = tmp_path / "checkpoint.npz"
    other.write_bytes(b"another run's checkpoint")
    assert cli.main(["replay", str(run_dir / "run.mcap"), "--to-rerun", str(other)]) == 2
    assert "already exists" in capsys.readouterr().err and other.read_bytes() == b"another run's checkpoint"
    assert cli.main(["replay", str(run_dir / "run.mcap"), "--to-rerun", str(other), "--overwrite"]) == 0
    assert len(load_trajectory(other)) == 4


# -- 10. replay --verify: bounded, strict, errors name the file -----------------------------------

def test_verify_refuses_a_crafted_step_count_at_once(run_dir, tmp_path):
    from cellenv.cli.replay import verify

    def far(fr):
        if fr.index == 2:
            fr.step = 10 ** 10
        return fr
    attack = rewrite_mcap(run_dir / "run.mcap", tmp_path / "far.mcap", state=far)
    t0 = time.process_time()
    with pytest.raises(RecordingFormatError, match=r"far.mcap: frame 2 is step 10000000000"):
        verify(attack)
    assert time.process_time() - t0 < 60                      # refused before stepping, not after 10^10 steps


@pytest.mark.parametrize("field, value", [("radius", 12.0), ("level", 3)])
def test_verify_fails_when_metadata_radius_or_level_disagree_with_the_frames(run_dir, tmp_path, field, value):
    from cellenv.cli.replay import verify
    attack = rewrite_mcap(run_dir / "run.mcap", tmp_path / "m.mcap",
                          metadata=lambda m: {**m, "scene": {**m["scene"], field: value}})
    with pytest.raises(RecordingFormatError, match=f"m.mcap: metadata.scene.{field}"):
        verify(attack)


def test_verify_errors_name_the_file(run_dir, monkeypatch):
    import solver
    from cellenv.cli.replay import verify

    def refuse(self, n):
        raise ValueError("Scene.xi = -1 is invalid")
    monkeypatch.setattr(solver.Simulation, "step", refuse)
    with pytest.raises(RecordingFormatError, match=r"run.mcap: cannot be re-simulated: ValueError"):
        verify(run_dir / "run.mcap")


# -- 11-13. temporary files, stale leftovers, OS errors -------------------------------------------

def test_planted_symlinks_are_never_written_through(run_dir, tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("precious")
    vdir = tmp_path / "victim_dir"
    vdir.mkdir()
    (vdir / "keep").write_text("keep")
    out = tmp_path / "run"
    out.mkdir()
    (out / "scene.json.tmp").symlink_to(victim)           # the old fixed temporary name
    assert _run(out) == 0
    assert victim.read_text() == "precious"
    for name in (".partial", "failed-run", "interrupted-run"):
        (out / name).symlink_to(vdir, target_is_directory=True)
        assert _run(out, "--overwrite") == 0
        assert (vdir / "keep").read_text() == "keep" and sorted(os.listdir(vdir)) == ["keep"]
        if (out / name).is_symlink():
            (out / name).unlink()


def test_stale_temporary_files_are_removed_by_the_next_run_and_by_resume(tmp_path):
    out = tmp_path / "run"
    assert _run(out) == 0
    stale = [".checkpoint-k1l2m3.npz", ".run.rrd.compact.rrd", ".scene.json.abc.cellenv-tmp"]
    for n in stale:
        (out / n).write_bytes(b"x" * 100)
    new = tmp_path / "resumed"
    assert cli.main(["run", "--resume", str(out / "checkpoint.npz"), "--out", str(new), "--steps", "10",
                     "--quiet"]) == 0
    assert not any((out / n).exists() for n in stale)
    for n in stale:
        (new / n).write_bytes(b"x")
    assert _run(new, "--overwrite") == 0
    assert leftovers(new) == []


def test_overwrite_removes_a_stale_paraview_folder(tmp_path):
    out = tmp_path / "run"
    assert _run(out, "--paraview") == 0 and (out / "paraview" / "run.pvd").exists()
    assert _run(out, "--overwrite") == 0
    assert not (out / "paraview").exists()


@pytest.mark.parametrize("where", ["/proc/cellenv-x", "/sys/cellenv-x", "FILE/sub", "/proc/self/status/x"])
def test_os_errors_are_one_line_from_to_rerun_and_export(run_dir, tmp_path, capsys, where):
    f = tmp_path / "file"
    f.write_text("x")
    target = where.replace("FILE", str(f))
    assert cli.main(["replay", str(run_dir / "run.mcap"), "--to-rerun", target + ".rrd"]) == 2
    e = capsys.readouterr().err
    assert one_line_error(e) and target in e
    assert cli.main(["export", str(run_dir / "run.mcap"), "--paraview", target]) == 2
    e = capsys.readouterr().err
    assert one_line_error(e) and target in e
