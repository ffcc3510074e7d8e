"""Crash safety: a recording process killed with SIGKILL keeps everything up to its last flush."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cellenv.recording import RecordingFormatError, load_trajectory, recover_mcap, recover_rrd

FRAMES = '''
import numpy as np, solver
MESH = solver.icosphere(3, 10.0)
def frame(k):
    X = MESH.vertices * (1.0 + 1e-3 * k) + np.array([0.01 * k, 0.0, 0.0])
    return dict(time=0.1 * k, step=k, vertices=X, faces=MESH.faces, tension=X[:, 0].copy(),
                velocities=np.sin(X + k))
'''

SCRIPT = FRAMES + '''
import sys, time
from cellenv.recording import Recorder
out, backend = sys.argv[1], sys.argv[2]
rec = Recorder(rrd=out + ".rrd", mcap=out + ".mcap", backend=backend, flush_interval=0.2)
print("ready", flush=True)
last = -1
for k in range(100000):
    rec.record(**frame(k))
    if rec.flushed_frames != last:
        last = rec.flushed_frames
        print("flushed", last, flush=True)
    time.sleep(0.005)
'''

ns = {}
exec(FRAMES, ns)
frame = ns["frame"]


def run_until_flushed(tmp_path, backend, min_flushed=30):
    script = tmp_path / "record.py"
    script.write_text(SCRIPT)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [os.getcwd(), os.environ.get("PYTHONPATH")])))
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "run"), backend], stdout=subprocess.PIPE,
                            text=True, start_new_session=True, env=env)
    flushed, deadline = 0, time.monotonic() + 120
    for line in proc.stdout:
        if line.startswith("flushed"):
            flushed = int(line.split()[1])
            if flushed >= min_flushed:
                break
        assert time.monotonic() < deadline, "the recording subprocess never flushed"
    return proc, flushed


def check_frames(traj, at_least):
    assert len(traj) >= at_least
    for k in range(len(traj)):
        f = frame(k)
        assert traj.step[k] == k
        assert traj.vertices[k].tobytes() == f["vertices"].tobytes() if traj.format == "mcap" else \
            np.array_equal(traj.vertices[k], f["vertices"].astype(np.float32))


def test_sigkill_of_recorder_and_writer_keeps_flushed_frames(tmp_path):
    proc, flushed = run_until_flushed(tmp_path, "process")
    # the writer is in a process group of its own (a group signal never reaches it): kill both
    children = [int(c) for c in open(f"/proc/{proc.pid}/task/{proc.pid}/children").read().split()]
    assert children, "the process backend runs a writer child"
    for pid in children:
        os.kill(pid, signal.SIGKILL)
    os.killpg(proc.pid, signal.SIGKILL)                 # the simulation
    proc.wait(30)
    time.sleep(0.2)
    mcap, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    with pytest.raises(RecordingFormatError, match="run.mcap.*truncated"):
        load_trajectory(mcap)
    res = recover_mcap(mcap)
    assert not res["complete"] and res["messages"] >= flushed
    fixed = load_trajectory(res["path"])
    check_frames(fixed, flushed)
    assert fixed.metadata["version"] and not fixed.summary            # the summary was never written
    torn = load_trajectory(rrd)                                        # the footer-less .rrd still loads
    check_frames(torn, flushed)
    out = recover_rrd(rrd)
    proc2 = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", out["path"]],
                           capture_output=True, text=True, timeout=120)
    assert proc2.returncode == 0, proc2.stdout + proc2.stderr
    check_frames(load_trajectory(out["path"]), flushed)


def test_sigkill_of_the_simulation_only_leaves_complete_files(tmp_path):
    proc, flushed = run_until_flushed(tmp_path, "process")
    proc.send_signal(signal.SIGKILL)                    # the writer process survives and finishes
    proc.wait(30)
    mcap = tmp_path / "run.mcap"
    deadline = time.monotonic() + 60
    while True:
        try:
            traj = load_trajectory(mcap)
            break
        except RecordingFormatError:
            assert time.monotonic() < deadline, "the writer never finished the files"
            time.sleep(0.2)
    check_frames(traj, flushed)
    assert "exited without closing" in traj.summary["ended"]
    time.sleep(0.5)
    check_frames(load_trajectory(tmp_path / "run.rrd"), flushed)
    os.killpg(proc.pid, signal.SIGKILL) if _group_alive(proc.pid) else None


def test_sigkill_with_thread_backend(tmp_path):
    proc, flushed = run_until_flushed(tmp_path, "thread", min_flushed=20)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    res = recover_mcap(tmp_path / "run.mcap", tmp_path / "fixed.mcap")
    check_frames(load_trajectory(tmp_path / "fixed.mcap"), flushed)
    assert res["messages"] >= flushed


def _group_alive(pgid):
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
