"""``cellenv replay FILE [--to-rerun OUT.rrd] [--verify]``: inspect, convert and re-check recordings.

* summary: frames, simulated duration, distance travelled by the centroid, mean speed;
* ``--to-rerun OUT.rrd``: convert an MCAP recording to a rerun file (same layout as recorded);
* ``--verify``: re-simulate from the stored scene (and, for env recordings, the stored seed
  and actions) and report the largest deviation of the vertex positions from the stored
  ones.  The solver is deterministic, so an MCAP recording replays to 0 on the same machine;
  an ``.rrd`` file stores float32 positions, so expect ~1e-6 there.
"""
from __future__ import annotations

import errno
import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from cellenv.recording import RecordingFormatError, load_trajectory
from cellenv.recording.errors import RecordingError
from cellenv.recording.loaders import sniff


def summarize(traj) -> dict:
    dist = traj.distance_travelled()
    dur = traj.duration()
    nv = traj.n_vertices
    return {"file": str(traj.path), "format": traj.format, "frames": len(traj),
            "start_time": float(traj.time[0]) if len(traj) else None,
            "end_time": float(traj.time[-1]) if len(traj) else None, "duration": dur,
            "steps": [int(traj.step[0]), int(traj.step[-1])] if len(traj) else None,
            "distance_travelled": dist, "mean_speed": dist / dur if dur > 0 else 0.0,
            "n_vertices": [int(nv.min()), int(nv.max())] if len(traj) else None,
            "topologies": int(len(np.unique(traj.topology_id))) if len(traj) else 0,
            "scene": (traj.metadata.get("scene") or {}).get("name"), "version": traj.metadata.get("version"),
            "source": (traj.metadata.get("source") or {}).get("kind"),
            "failure": traj.failure, "recovered": traj.recovered,
            "complete": bool(traj.summary) if traj.format == "mcap" else None}


def _same_file(a, b) -> bool:
    a, b = Path(a), Path(b)
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _loader(path):
    """``load_population`` for a population's MCAP recording (its ``cellenv`` metadata names one), else
    ``load_trajectory`` (which also names any problem of the file)."""
    from cellenv.recording import load_population
    from cellenv.recording.loaders import sniff
    try:
        if sniff(path) == "mcap":
            from mcap.reader import make_reader
            with open(path, "rb") as f:
                for m in make_reader(f).iter_metadata():
                    if m.name == "cellenv" and m.metadata.get("population") not in (None, "null"):
                        return load_population
    except Exception:                     # noqa: BLE001 - a broken file: load_trajectory says what is wrong
        pass
    return load_trajectory


def to_rerun(src, out, *, overwrite: bool = False) -> dict:
    """Convert an MCAP recording ``src`` into the rerun file ``out`` (never onto ``src``; an existing
    ``out`` only with ``overwrite``).

    The output path is the caller's alone: nothing read from ``src`` chooses a path, a process or
    a port (its ``metadata.view`` gives only colours, arrows and the target,
    :func:`cellenv.recording.metadata.view_settings`).  The file is written to an exclusive
    temporary name beside ``out`` and renamed when complete, so ``out`` is either the old file
    or the whole new one."""
    from mcap.reader import make_reader

    from cellenv.files import removed_on_failure, temp_path
    from cellenv.recording.mcap_sink import STATE_TOPIC
    from cellenv.recording.writer import FrameWriter
    if str(out).strip() == "":
        raise ValueError("--to-rerun '' is invalid: allowed is the path of a new .rrd file")
    if _same_file(src, out):
        raise ValueError(f"--to-rerun {out} is the input recording itself: allowed is another file "
                         f"(the source is never written)")
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--to-rerun {out} is a directory: allowed is the path of an .rrd file")
    if os.path.lexists(out) and not overwrite:
        raise ValueError(f"--to-rerun {out} already exists: allowed is a new file, or --overwrite to replace it")
    load = _loader(src)
    traj = load(src)                                  # validates the file, gives metadata
    if traj.format != "mcap":
        raise RecordingFormatError(src, "is already a rerun recording; --to-rerun converts MCAP files")
    if not out.parent.is_dir():
        what = "is not a folder" if os.path.lexists(out.parent) else "does not exist"
        raise ValueError(f"--to-rerun {out} is invalid: its folder {out.parent} {what}")
    tmp = temp_path(out, suffix=".rrd")
    try:
        with removed_on_failure(tmp, out):
            # the whole configuration is written here: rrd = the temporary file, no MCAP, no viewer
            writer = FrameWriter({"rrd": str(tmp), "mcap": None, "viewer": False, "metadata": traj.metadata,
                                  "recording_id": traj.metadata.get("recording_id")})
            try:
                with open(src, "rb") as f:
                    for _, _, msg in make_reader(f).iter_messages(topics=[STATE_TOPIC]):
                        writer.write(msg.data)
            finally:
                result = writer.close(traj.summary)
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
            try:                                          # rerun writes from its own thread: check it did
                written = len(load(tmp))
            except RecordingFormatError as e:
                raise OSError(errno.EIO, f"the rerun file written is incomplete ({e.problem})", str(out)) from None
            if written != result["frames"]:
                raise OSError(errno.EIO, f"the rerun file written holds {written} of {result['frames']} frames "
                                         f"(disk full?)", str(out))
            os.replace(tmp, out)
    except RuntimeError as e:                     # rerun's writer (e.g. disk full)
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
    return {"out": str(out), "frames": result["frames"]}


def _initial_sim(scene, traj, resume=None):
    """The scene's own initial mesh if the first frame is it (exactly; within float32 rounding for
    an .rrd file), else the first frame's mesh.  A resumed run (``resume``: the state ``cellenv run
    --resume`` recorded) restarts from its first frame with the resumed run's dt, reference volume,
    Π₀ and length scale, and its time and step count."""
    import solver
    if resume is not None:
        from solver.schema import SchemaError, check
        try:
            check(resume, _RESUME, "metadata.resume")
        except SchemaError as e:
            raise RecordingFormatError(traj.path, str(e)) from None
        x0, f0 = traj.vertices[0], traj.faces[0]
        r = dict(resume)
        r["v_ref"] = math.nan if r["v_ref"] is None else r["v_ref"]
        sim = solver.Simulation(scene, mesh=(x0.copy(), f0.copy()), check_stability=False, _restore=r)
        sim.time, sim.step_count = r["time"], r["step"]
        if int(traj.step[0]) != sim.step_count:
            raise RecordingFormatError(traj.path, f"frame 0 is step {int(traj.step[0])}, the resume state "
                                                  f"step {sim.step_count}")
        return sim
    sim = solver.Simulation(scene)
    x0, f0 = traj.vertices[0], traj.faces[0]
    atol = 0.0 if traj.format == "mcap" else 1e-6 * max(1.0, float(np.max(np.abs(x0))))
    same = (sim.vertices.shape == x0.shape and np.array_equal(sim.faces, f0)
            and float(np.max(np.abs(sim.vertices - x0))) <= atol)
    if not same:
        _check_scene_mesh(traj, scene, np.asarray(sim.vertices), x0)
        sim = solver.Simulation(scene, mesh=(x0.copy(), f0.copy()))
    return sim


def _check_scene_mesh(traj, scene, X, x0):
    """Frame 0 is not the scene's own initial mesh: it must at least be one of the same size (a
    jittered or rotated sphere of ``metadata.scene.level`` and ``radius``), else the metadata
    disagrees with the frames and re-simulating frame 0's mesh would not test the scene stored."""
    if len(X) != len(x0):
        raise RecordingFormatError(traj.path, f"metadata.scene.level = {scene.level} gives a mesh of {len(X)} "
                                              f"vertices, frame 0 has {len(x0)}: the metadata disagrees with the frames")
    if scene.geometry != "periodic_patch":
        r_scene = float(np.mean(np.linalg.norm(X - X.mean(axis=0), axis=1)))
        r_frame = float(np.mean(np.linalg.norm(x0 - x0.mean(axis=0), axis=1)))
        if not abs(r_frame - r_scene) <= 1e-3 * r_scene:
            raise RecordingFormatError(traj.path, f"metadata.scene.radius = {scene.radius!r} gives a sphere of mean "
                                                  f"radius {r_scene:.6g}, frame 0 has {r_frame:.6g}: the metadata "
                                                  f"disagrees with the frames")


def _resume_schema():
    from solver import schema as s
    pos = s.Num(gt=0)
    return s.Obj({"time": s.Num(ge=0), "step": s.Int(ge=0), "dt": pos, "dt_max": pos,
                  "dt_stability": s.Num(gt=0, finite=False, nullable=True), "length_scale": pos,
                  "v_ref": s.Num(gt=0, nullable=True), "pi0": s.Num(ge=0), "l_d": s.Num(gt=0, nullable=True)})


_RESUME = _resume_schema()


def verify(path, *, tolerance: float = 1e-12, recover: bool = False, env_ids=()) -> dict:
    """Re-simulate a recording; returns the largest deviation and whether it is within
    ``tolerance`` (a ``.rrd`` file is compared within float32 rounding instead).

    An env recording is re-simulated only if its ``source.env_id`` is one cellenv registered, or
    one of ``env_ids`` (ids the caller trusts): ``gymnasium.make`` imports whatever module an id
    names, and a recording must never choose what gets imported."""
    import solver
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance = {tolerance!r} is invalid: allowed is a finite number >= 0")
    traj = load_trajectory(path, recover=recover)
    scene = traj.scene
    if scene is None:
        raise RecordingFormatError(path, "holds no scene in its metadata: nothing to re-simulate")
    if len(traj) == 0:
        raise RecordingFormatError(path, "holds no frames")
    source = traj.metadata.get("source") or {"kind": "solver"}
    cmp = _Comparison(path, traj)
    failure = None
    try:
        if source.get("kind") == "env":
            failure = _verify_env(path, traj, source, cmp, set(env_ids))
        else:
            failure = _verify_solver(path, traj, scene, source, cmp)
    except RecordingFormatError:
        raise
    except (ValueError, TypeError, OverflowError, IndexError, KeyError) as e:   # what the file made the solver refuse
        raise RecordingFormatError(path, f"cannot be re-simulated: {type(e).__name__}: {e}") from None
    worst, worst_frame, compared = cmp.worst, cmp.worst_frame, cmp.compared
    tol = tolerance if traj.format == "mcap" else max(tolerance, 1e-6 * max(1.0, _scale(traj)))
    return {"file": str(traj.path), "format": traj.format, "frames_compared": compared, "frames": len(traj),
            "max_deviation": worst, "worst_frame": worst_frame, "tolerance": tol,
            "ok": compared == len(traj) and worst <= tol, "failure": failure}


class _Comparison:
    """Largest |re-simulated − recorded| vertex coordinate over the frames compared."""

    def __init__(self, path, traj):
        self.path, self.traj = path, traj
        self.worst, self.worst_frame, self.compared = 0.0, None, 0

    def __call__(self, i, X):
        ref = self.traj.vertices[i]
        if X.shape != ref.shape:
            raise RecordingFormatError(self.path, f"frame {i}: the re-simulated mesh has {len(X)} vertices, "
                                                  f"the recording {len(ref)}")
        d = float(np.max(np.abs(X - ref))) if X.size else 0.0
        if not math.isfinite(d) or d > self.worst:
            self.worst, self.worst_frame = d, i
        self.compared += 1


#: steps between two frames that --verify re-simulates when the metadata gives no ``every``
MAX_STEP_GAP = 100_000


def _step_gaps(path, traj, first: int, every) -> None:
    """Refuse frame step counts the recording's own stride cannot have made, before stepping:
    frame 0 at ``first``, then at most ``every`` (metadata.source.every) steps a frame."""
    limit = int(every) if isinstance(every, int) and every >= 1 else MAX_STEP_GAP
    if int(traj.step[0]) != first:
        raise RecordingFormatError(path, f"frame 0 is step {int(traj.step[0])}: allowed is the run's first step "
                                         f"{first}")
    gaps = np.diff(np.asarray(traj.step, dtype=np.int64))
    bad = np.flatnonzero((gaps < 0) | (gaps > limit))
    if len(bad):
        i = int(bad[0]) + 1
        raise RecordingFormatError(path, f"frame {i} is step {int(traj.step[i])}, {int(gaps[i - 1])} steps after frame "
                                         f"{i - 1}: allowed are 0 to {limit} (the recording's every)")


def _verify_solver(path, traj, scene, source, cmp):
    import solver
    resume = traj.metadata.get("resume")
    if resume is not None:
        from solver.schema import SchemaError, check
        try:
            check(resume, _RESUME, "metadata.resume")
        except SchemaError as e:
            raise RecordingFormatError(path, str(e)) from None
    first = 0 if resume is None else resume["step"]
    if resume is None and int(traj.step[0]) != 0:
        first = int(traj.step[0])            # a run recorded from a later state: frame 0 is its start
    _step_gaps(path, traj, first, source.get("every"))
    sim = _initial_sim(scene, traj, resume)
    dt = traj.metadata.get("dt")
    if dt is not None and sim.dt != dt:
        raise RecordingFormatError(path, f"re-simulation chose dt = {sim.dt!r}, the recording used {dt!r} "
                                         f"(different machine or solver version?)")
    for i in range(len(traj)):
        target = int(traj.step[i])
        if target < sim.step_count:
            raise RecordingFormatError(path, f"frame {i} goes back in steps ({target} < {sim.step_count})")
        try:
            sim.step(target - sim.step_count)
        except solver.SolverError as e:
            return e.as_dict()
        cmp(i, np.asarray(sim.vertices))
    return None


def _scale(traj) -> float:
    return float(max(np.max(np.abs(x)) for x in traj.vertices))


def cellenv_env_ids() -> set:
    """The ids of the Gymnasium environments cellenv registers (the only ones --verify makes)."""
    import gymnasium as gym

    from cellenv.envs import register_envs
    register_envs()
    return {k for k, spec in gym.registry.items()
            if isinstance(spec.entry_point, str) and spec.entry_point.startswith("cellenv.")}


def _verify_env(path, traj, source, compare, trusted=frozenset()) -> dict | None:
    import gymnasium as gym
    if int(source.get("stride", 1)) != 1:
        raise RecordingFormatError(path, f"was recorded with stride {source.get('stride')}: the skipped "
                                         f"steps' actions are not stored, so it cannot be re-simulated")
    env_id = source.get("env_id")
    if not env_id:
        raise RecordingFormatError(path, "is an env recording without an env id")
    allowed = cellenv_env_ids() | set(trusted)
    if env_id not in allowed:
        # gym.make("module:Env") imports the module: a recording never chooses what gets imported
        raise RecordingFormatError(path, f"source.env_id = {env_id!r} is not an environment cellenv registered; "
                                         f"allowed for --verify: {', '.join(sorted(allowed))}")
    kwargs = source.get("env_kwargs") or {}
    if not isinstance(kwargs, dict):
        raise RecordingFormatError(path, f"source.env_kwargs is a {type(kwargs).__name__}: allowed is an object")
    try:
        env = gym.make(env_id, **kwargs)
    except (TypeError, ValueError) as e:
        raise RecordingFormatError(path, f"source.env_kwargs are not valid for {env_id}: {e}") from None
    request = getattr(env.unwrapped, "request_info_arrays", None)
    if callable(request):               # cellenv envs put info["vertices"] only when asked
        request(True)
    try:
        _, info = env.reset(seed=source.get("seed"), options=source.get("options"))
        compare(0, np.asarray(info["vertices"], dtype=float))
        failure = None
        for i in range(1, len(traj)):
            a = traj.action[i]
            if a is None:
                raise RecordingFormatError(path, f"frame {i} holds no action")
            space = env.action_space
            if isinstance(space, gym.spaces.Discrete):
                act = int(a.reshape(-1)[0])
            elif isinstance(space, gym.spaces.Box):
                act = a.reshape(space.shape).astype(space.dtype)
            else:
                act = gym.spaces.unflatten(space, a)
            _, _, term, trunc, info = env.step(act)
            compare(i, np.asarray(info["vertices"], dtype=float))
            if info.get("failure") is not None:
                failure = info["failure"]
            if term or trunc:
                break
    finally:
        env.close()
    return failure


def main(args) -> int:
    """Entry of ``cellenv replay`` (``args`` from argparse: file, to_rerun, verify, json, recover, tolerance)."""
    out = {}
    if not (math.isfinite(args.tolerance) and args.tolerance >= 0):
        print(f"cellenv replay: --tolerance {args.tolerance} is invalid: allowed is a finite number >= 0",
              file=sys.stderr)
        return 2
    try:
        sniff(args.file)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traj = load_trajectory(args.file, recover=args.recover)
        out["summary"] = summarize(traj)
        if args.to_rerun:
            out["to_rerun"] = to_rerun(args.file, args.to_rerun, overwrite=getattr(args, "overwrite", False))
        if args.verify:
            out["verify"] = verify(args.file, tolerance=args.tolerance, recover=args.recover)
    except (FileNotFoundError, RecordingFormatError, ValueError) as e:
        print(f"cellenv replay: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        from cellenv.files import os_error_text
        print(f"cellenv replay: {os_error_text(e, args.to_rerun or args.file)}", file=sys.stderr)
        return 2
    except RecordingError as e:               # the writer could not write the output
        print(f"cellenv replay: {args.to_rerun}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        s = out["summary"]
        print(f"{s['file']} ({s['format']}{', recovered from a torn file' if s['recovered'] else ''})")
        print(f"  frames {s['frames']}, steps {s['steps']}, duration {s['duration']:.6g} τ, "
              f"vertices {s['n_vertices']}, topologies {s['topologies']}")
        print(f"  distance travelled {s['distance_travelled']:.6g}, mean speed {s['mean_speed']:.6g}")
        if s["failure"]:
            print(f"  solver failure: {s['failure']}")
        if "to_rerun" in out:
            print(f"  wrote {out['to_rerun']['out']} ({out['to_rerun']['frames']} frames)")
        if "verify" in out:
            v = out["verify"]
            print(f"  verify: {v['frames_compared']}/{v['frames']} frames re-simulated, largest deviation "
                  f"{v['max_deviation']:.3g} (tolerance {v['tolerance']:.0e}): {'ok' if v['ok'] else 'MISMATCH'}")
    if args.verify and not out["verify"]["ok"]:
        return 1
    return 0
