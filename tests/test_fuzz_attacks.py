"""Attacks on what cellenv reads and on how it runs, counted: every attack must hold.

The attack classes of the second data-safety round (docs/guide/data-safety.md): metadata-directed
writes, header tampering of every checkpoint field and array, group signals at random moments,
concurrent runs on one directory, decompression bombs, full disks (a small tmpfs where one can be
mounted, skipped otherwise, and RLIMIT_FSIZE) and planted symlinks.  Each test prints
``<class>: attacks N, held N`` (``pytest -s``) and fails unless every attack held.  The default run
is a few minutes; ``pytest -m slow`` repeats the signal and size-limit attacks at more moments.
"""
import json
import os
import resource
import signal
import time
import zipfile

import numpy as np
import pytest

from cellenv import cli
from cellenv.recording import RecordingFormatError, load_trajectory
from solver import Simulation
from solver.checkpoint import CheckpointError, CheckpointVersionWarning

from safety_helpers import (leftovers, mcap_declaring, mcap_zstd_bomb, mount_tmpfs, npz_deflate_bomb,
                            npz_lying_header, one_line_error, rewrite_mcap, run_cellenv, start_cellenv, umount)
from test_data_safety import SMALL, _run, check_failed_on_io, check_interrupted

SEED = 25


def _report(name, results):
    held = sum(bool(ok) for _, ok in results)
    print(f"\n{name}: attacks {len(results)}, held {held}")
    failed = [what for what, ok in results if not ok]
    assert not failed, f"{name}: {len(failed)} attacks not held: {failed[:5]}"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("attacks") / "run"
    assert _run(d) == 0
    return d


# -- metadata-directed writes ---------------------------------------------------------------------

def test_metadata_directed_writes(run_dir, tmp_path, monkeypatch):
    import cellenv.recording.rerun_sink as rs
    from cellenv.cli.replay import to_rerun
    spawned = []
    real = rs.RerunSink

    class Spy(real):
        def __init__(self, path, meta, **kw):
            spawned.append(kw.get("viewer"))
            super().__init__(path, meta, **kw)
    monkeypatch.setattr(rs, "RerunSink", Spy)
    victim = tmp_path / "victim.bin"
    src = run_dir / "run.mcap"
    original = src.read_bytes()
    directions = [("view", {"mcap": "VICTIM"}), ("view", {"rrd": "VICTIM"}), ("view", {"viewer": True}),
                  ("view", {"mcap": "SOURCE"}), ("view", {"mcap": "VICTIM", "rrd": "VICTIM", "viewer": True}),
                  ("view", {"flush_interval": 0.0, "fsync": True, "mcap": "VICTIM"}),
                  ("mcap", "VICTIM"), ("rrd", "VICTIM"), ("viewer", True), ("config", {"mcap": "VICTIM"})]
    results = []
    for k, (key, value) in enumerate(directions):
        victim.write_bytes(b"precious")
        text = json.dumps(value).replace('"VICTIM"', json.dumps(str(victim))).replace('"SOURCE"', json.dumps(str(src)))
        value = json.loads(text)

        def edit(m):
            m = dict(m)
            m[key] = {**m.get(key, {}), **value} if isinstance(value, dict) and isinstance(m.get(key), dict) else value
            return m
        attack = rewrite_mcap(src, tmp_path / f"attack{k}.mcap", metadata=edit)
        out = tmp_path / f"out{k}.rrd"
        spawned.clear()
        try:
            to_rerun(attack, out)
            wrote = out.exists() and len(load_trajectory(out)) == 4
        except (ValueError, RecordingFormatError):
            wrote = True                                  # refusing the file is holding too
        ok = (wrote and victim.read_bytes() == b"precious" and src.read_bytes() == original
              and not any(spawned) and not [p for p in tmp_path.iterdir() if ".cellenv-tmp" in p.name])
        results.append((f"{key}={value}", ok))
    _report("metadata-directed writes", results)


# -- header tampering of every field --------------------------------------------------------------

def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list) and obj and not isinstance(obj[0], (dict, list)):
        yield path + (0,), obj[0]
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            yield from _leaves(v, path + (i,))
    else:
        yield path, obj


def _mutated(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * (1 + 1e-6) if value else 1e-6
    if isinstance(value, str):
        return value + "x"
    return 0.5                                           # None → a number


def _set(obj, path, value):
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


@pytest.fixture(scope="module")
def checkpoint_parts(run_dir):
    with np.load(run_dir / "checkpoint.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(str(arrays.pop("meta"))), arrays


def test_header_tampering_of_every_field(checkpoint_parts, tmp_path):
    meta, arrays = checkpoint_parts
    results = []
    for path, value in _leaves(meta):
        if path[0] in ("package_version", "fingerprint", "arrays"):
            continue                 # package_version only warns (below); the digests themselves; the listing
        m = json.loads(json.dumps(meta))
        _set(m, path, _mutated(value))
        p = tmp_path / "t.npz"
        np.savez(p, **arrays, meta=np.array(json.dumps(m)))
        try:
            Simulation.from_checkpoint(p)
            ok = False
        except CheckpointError:
            ok = True
        results.append((".".join(map(str, path)), ok))
    for name in sorted(arrays):                          # every array, one element changed
        a = arrays[name].copy()
        if a.size == 0:
            continue
        flat = a.reshape(-1)
        flat[0] = flat[0] + (1 if a.dtype.kind in "iu" else 1e-9 * (abs(flat[0]) + 1))
        p = tmp_path / "a.npz"
        np.savez(p, **{**arrays, name: a}, meta=np.array(json.dumps(meta)))
        try:
            Simulation.from_checkpoint(p)
            ok = False
        except CheckpointError:
            ok = True
        results.append((f"arrays.{name}", ok))
    m = {**meta, "package_version": "0.0.0-other"}
    np.savez(tmp_path / "v.npz", **arrays, meta=np.array(json.dumps(m)))
    with pytest.warns(CheckpointVersionWarning):
        Simulation.from_checkpoint(tmp_path / "v.npz")
    assert len(results) > 60
    _report("header tampering", results)


# -- group signals at random moments --------------------------------------------------------------

def _signal_at_random_moments(tmp_path, trials, rng):
    results = []
    for k in range(trials):
        out = tmp_path / f"sig{k}"
        sig = [signal.SIGTERM, signal.SIGINT][k % 2]
        startup = k % 3 == 0                  # during start-up (imports, JIT), else while recording
        delay = float(rng.uniform(0.0, 4.0))
        proc = start_cellenv(["run", "migration", "--out", out, "--steps", "100000", *SMALL,
                              "--checkpoint-every", "3"])
        if not startup:
            deadline = time.monotonic() + 120
            while not (out / "scene.json").exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        time.sleep(delay)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=300)
        rc = proc.returncode
        meta = json.loads((out / "scene.json").read_text()) if (out / "scene.json").exists() else None
        try:
            if meta is None:                                  # before the handler: nothing was written
                ok = rc != 0 and not out.exists()
            elif meta["status"] == "finished":                # after the last frame: a complete run
                ok = rc == 0 and len(load_trajectory(out / "run.mcap")) > 0
            else:
                if rc == 128 + signal.SIGINT:
                    rc = 128 + signal.SIGTERM                 # check_interrupted's code for either signal
                check_interrupted(out, rc)
                ok = "Traceback" not in err
        except AssertionError as e:
            ok = False
            err = f"{err}\n{e}"
        results.append((f"{signal.Signals(sig).name} {delay:.2f} s after {'start' if startup else 'scene.json'}: rc {rc}, "
                        f"{None if meta is None else meta['status']}", ok))
    return results


def test_group_signals_at_random_moments(tmp_path):
    _report("group signals", _signal_at_random_moments(tmp_path, 2, np.random.default_rng(SEED)))


@pytest.mark.slow
def test_group_signals_at_many_random_moments(tmp_path):
    _report("group signals (slow)", _signal_at_random_moments(tmp_path, 16, np.random.default_rng(SEED + 1)))


# -- concurrent runs ------------------------------------------------------------------------------

def test_concurrent_runs_on_one_directory(tmp_path):
    results = []
    for k in range(1):
        out = tmp_path / f"c{k}"
        procs = [start_cellenv(["run", "migration", "--out", out, "--steps", "40", *SMALL]) for _ in range(3)]
        done = [(p.wait(300), p.communicate()[1]) for p in procs]
        codes = sorted(rc for rc, _ in done)
        refused = [e for rc, e in done if rc == 2]
        meta = json.loads((out / "scene.json").read_text())
        traj = load_trajectory(out / "run.mcap")
        ok = (codes == [0, 2, 2] and all(one_line_error(e) for e in refused) and meta["status"] == "finished"
              and load_trajectory(out / "run.rrd").metadata["recording_id"] == traj.metadata["recording_id"]
              and Simulation.from_checkpoint(out / "checkpoint.npz").step_count == int(traj.step[-1]))
        results.append((f"3 runs: {codes}", ok))
    _report("concurrent runs", results)


# -- bombs ----------------------------------------------------------------------------------------

def test_decompression_bombs(run_dir, tmp_path):
    results = []

    def refused(fn, error):
        t0 = time.process_time()
        try:
            fn()
            return False
        except error:
            return time.process_time() - t0 < 30
    results.append(("npz deflated zeros", refused(lambda: Simulation.from_checkpoint(
        npz_deflate_bomb(tmp_path / "b1.npz", 64)), CheckpointError)))
    results.append(("npz lying .npy header", refused(lambda: Simulation.from_checkpoint(
        npz_lying_header(tmp_path / "b2.npz")), CheckpointError)))
    with zipfile.ZipFile(tmp_path / "b3.npz", "w") as zf:
        for i in range(300):
            zf.writestr(f"a{i}.npy", b"")
    results.append(("npz 300 members", refused(lambda: Simulation.from_checkpoint(tmp_path / "b3.npz"),
                                               CheckpointError)))
    data = bytearray((run_dir / "checkpoint.npz").read_bytes())
    i = data.find(b"PK\x01\x02")                          # the first central-directory entry's sizes
    data[i + 20:i + 28] = (1 << 31).to_bytes(4, "little") * 2
    (tmp_path / "b4.npz").write_bytes(bytes(data))
    results.append(("npz member declaring 2 GiB", refused(lambda: Simulation.from_checkpoint(tmp_path / "b4.npz"),
                                                          CheckpointError)))
    bomb = mcap_zstd_bomb(tmp_path / "m1.mcap", 48)
    for recover in (False, True):
        results.append((f"mcap zstd zeros (recover={recover})",
                        refused(lambda: load_trajectory(bomb, recover=recover), RecordingFormatError)))
    huge = mcap_declaring(run_dir / "run.mcap", tmp_path / "m2.mcap", 1 << 40)
    for recover in (False, True):
        results.append((f"mcap chunk declaring 1 TiB (recover={recover})",
                        refused(lambda: load_trajectory(huge, recover=recover), RecordingFormatError)))
    from cellenv.recording import recover_mcap
    results.append(("recover_mcap of a bomb", refused(lambda: recover_mcap(bomb, tmp_path / "r.mcap"),
                                                      RecordingFormatError)))
    _report("bombs", results)


# -- full disks -----------------------------------------------------------------------------------

def _fsize(limit):
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def _full_disk_results(tmp_path, limits):
    results = []
    for k, limit in enumerate(limits):
        out = tmp_path / f"f{k}"
        rc, _, err = run_cellenv(["run", "migration", "--out", out, "--steps", "3000", "--checkpoint-every", "2",
                                  *SMALL], preexec_fn=_fsize(limit))
        try:
            if rc == 0:                                   # the limit was never reached
                ok = json.loads((out / "scene.json").read_text())["status"] == "finished"
            else:
                check_failed_on_io(out, rc, err)
                ok = True
        except (AssertionError, FileNotFoundError, json.JSONDecodeError):
            ok = False
        results.append((f"RLIMIT_FSIZE {limit}: rc {rc}", ok))
    return results


def test_full_disks(tmp_path):
    rng = np.random.default_rng(SEED)
    results = _full_disk_results(tmp_path, [int(v) for v in rng.integers(60_000, 600_000, 1)])
    where = tmp_path / "tmpfs"
    if mount_tmpfs(where, "2m"):
        try:
            out = where / "run"
            rc, _, err = run_cellenv(["run", "migration", "--out", out, "--steps", "100000", "--checkpoint-every",
                                      "5", *SMALL])
            try:
                check_failed_on_io(out, rc, err)
                ok = True
            except AssertionError:
                ok = False
            results.append(("tmpfs 2 MB", ok))
        finally:
            umount(where)
    else:
        print("\nfull disks: no tmpfs (needs root): RLIMIT_FSIZE only")
    _report("full disks", results)


@pytest.mark.slow
def test_full_disks_at_many_sizes(tmp_path):
    rng = np.random.default_rng(SEED + 1)
    _report("full disks (slow)", _full_disk_results(tmp_path, [int(v) for v in rng.integers(20_000, 900_000, 10)]))


# -- planted symlinks -----------------------------------------------------------------------------

PLANTS = [("scene.json.tmp", False, False), (".partial", True, True), ("failed-run", True, True),
          ("interrupted-run", True, True), ("paraview", True, True), ("checkpoint.npz", False, True),
          ("run.mcap", False, True), ("run.rrd", False, True), (".cellenv.lock", False, True),
          (".checkpoint-x.npz", False, True), (".run.rrd.compact.rrd", False, True)]
#: the default run's plants (the slow run plants all of PLANTS)
QUICK_PLANTS = (".partial", "paraview", "run.mcap", ".cellenv.lock", ".checkpoint-x.npz")


def test_planted_symlinks(run_dir, tmp_path, capsys):
    _planted_symlinks(run_dir, tmp_path, capsys, [p for p in PLANTS if p[0] in QUICK_PLANTS])


@pytest.mark.slow
def test_planted_symlinks_everywhere(run_dir, tmp_path, capsys):
    _planted_symlinks(run_dir, tmp_path, capsys, PLANTS)


def _planted_symlinks(run_dir, tmp_path, capsys, plants):
    victim = tmp_path / "victim"
    vdir = tmp_path / "victim_dir"
    vdir.mkdir()
    results = []

    def intact():
        return victim.read_bytes() == b"precious" and sorted(os.listdir(vdir)) == ["keep"] \
            and (vdir / "keep").read_text() == "keep"
    for k, (name, is_dir, over) in enumerate(plants):
        victim.write_bytes(b"precious")
        (vdir / "keep").write_text("keep")
        out = tmp_path / f"s{k}"
        if over:
            import shutil
            shutil.copytree(run_dir, out, symlinks=True)        # an existing run to --overwrite
        out.mkdir(exist_ok=True)
        link = out / name
        if link.is_symlink() or link.exists():
            import shutil
            shutil.rmtree(link) if link.is_dir() and not link.is_symlink() else link.unlink()
        link.symlink_to(vdir if is_dir else victim, target_is_directory=is_dir)
        rc = _run(out, *(["--overwrite"] if over else []), *(["--paraview"] if name == "paraview" else []))
        err = capsys.readouterr().err
        ok = intact() and (rc == 0 or (rc == 2 and one_line_error(err)))
        results.append((f"{name}: rc {rc}", ok))
    for k in range(2):                                    # --to-rerun onto a symlink, with --overwrite
        victim.write_bytes(b"precious")
        link = tmp_path / f"link{k}.rrd"
        link.symlink_to(victim)
        rc = cli.main(["replay", str(run_dir / "run.mcap"), "--to-rerun", str(link),
                       *(["--overwrite"] if k else [])])
        capsys.readouterr()
        results.append((f"--to-rerun onto a symlink (overwrite={bool(k)}): rc {rc}", intact() and rc in (0, 2)))
    _report(f"planted symlinks ({len(plants)} plants)", results)
