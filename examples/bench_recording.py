"""Recording overhead and file sizes: every step of a 2562-vertex migration run recorded.

    python examples/bench_recording.py [--level 4] [--steps 400] [--repeats 3] [--json] [--writer-cpu]

For each configuration (MCAP only, rerun only, both; default options and "lean" ones) the run
is timed end to end, closing the files included (the writer's queue drained), against the
same number of un-recorded steps, alternating so that machine load affects both alike; the
median over ``--repeats``; 200 recorded steps before the timed ones bring the writer to its
steady state (a long run is dominated by it).  Reports ms per step, the overhead in % of the un-recorded step
time, the writer process's CPU time per frame (its start-up excluded; it must stay below the
step time for the writer to keep up on a free core) and bytes per frame.  "main thread only"
encodes every frame and discards it: the cost no background writer can hide.  A control row times un-recorded steps beside a busy pure-Python
process: on a 2-vCPU machine whose vCPUs share a physical core, any CPU-bound neighbour (a
background writer included) slows the solver by itself.  ``--writer-cpu`` reports instead the
writer's CPU time per frame against the solver's per step, both measured in this process,
alternating (:func:`writer_cpu_in_process`): the writer keeps up when the ratio is below 1.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import solver  # noqa: E402
from cellenv.recording import Recorder, RecordingObserver  # noqa: E402


def timed_plain(scene, steps):
    sim = solver.Simulation(scene)
    sim.step(2)
    t0 = time.perf_counter()
    sim.run(steps=steps)
    return (time.perf_counter() - t0) / steps


class DiscardTransport:
    """Takes the encoded frames and drops them: what the simulation's thread pays by itself."""
    flushed_frames = 0

    def open(self, config):
        return {}

    def send(self, parts):
        pass

    def flush(self, wait=True):
        return 0

    def close_recording(self, summary):
        return {"frames": 0, "files": []}

    def shutdown(self):
        pass


def children_cpu():
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_recorded(scene, steps, out: Path, sinks, warmup=200, **opts):
    """(s per step, bytes per frame per sink, frames, writer CPU s per frame or None)."""
    sim = solver.Simulation(scene)
    sim.step(2)
    paths = {k: out / f"bench.{k}" for k in sinks}
    discard = opts.pop("discard", False)
    if discard:
        opts["transport"] = DiscardTransport()
    if not discard and opts.get("backend", "process") == "process":          # the writer's fixed start-up cost
        c0 = children_cpu()
        Recorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), scene=scene, **opts).close()
        startup = children_cpu() - c0
    c0 = children_cpu()
    rec = Recorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), scene=scene, **opts)
    obs = RecordingObserver(rec)
    for _ in range(warmup):           # steady state: writer started, files open, buffers grown
        obs(sim)
        sim.step(1)
    obs(sim)
    rec.flush()
    t0 = time.perf_counter()
    sim.step(1)
    for _ in range(steps - 1):        # = sim.run(steps=steps, observer=obs, every=1) minus its first call
        obs(sim)
        sim.step(1)
    obs(sim)
    rec.close()                       # drains the writer's queue: included
    dt = (time.perf_counter() - t0) / steps
    if discard:
        return dt, {}, rec.frames, None
    writer_cpu = None
    if opts.get("backend", "process") == "process":
        writer_cpu = (children_cpu() - c0 - startup) / rec.frames        # warm-up frames included
    sizes = {k: p.stat().st_size / rec.frames for k, p in paths.items()}
    return dt, sizes, rec.frames, writer_cpu


def timed_plain_beside_busy_process(scene, steps):
    """Control: un-recorded steps while an unrelated pure-Python loop runs in another process
    (shows what any CPU-bound neighbour, such as a background writer, costs on this machine)."""
    import subprocess
    p = subprocess.Popen([sys.executable, "-c", "x = 0\nwhile True: x += 1"])
    try:
        time.sleep(0.3)
        return timed_plain(scene, steps)
    finally:
        p.kill()
        p.wait()


LEAN = {"preview_every": 20, "store_velocities": False, "mcap_compression": "none"}
CONFIGS = {                      # name: (sinks, Recorder options)
    "mcap": (("mcap",), {}),
    "rrd": (("rrd",), {}),
    "mcap+rrd": (("mcap", "rrd"), {}),
    "mcap+rrd lean": (("mcap", "rrd"), LEAN),
    "mcap lean": (("mcap",), LEAN),
    "rrd lean": (("rrd",), LEAN),
    "main thread only": (("mcap",), {**LEAN, "discard": True}),
}


class CaptureTransport(DiscardTransport):
    """Keeps the encoded frames (for :func:`writer_cpu_in_process`)."""

    def __init__(self):
        self.msgs, self.config = [], None

    def open(self, config):
        self.config = config
        return {}

    def send(self, parts):
        self.msgs.append(b"".join(bytes(p) for p in parts))


def writer_cpu_in_process(scene, steps, out: Path, sinks, **opts):
    """(solver CPU s per step, writer CPU s per frame): the same frames encoded once, then written by a
    :class:`~cellenv.recording.writer.FrameWriter` in this process (its rerun threads included, the
    compaction subprocess too), alternating with as many un-recorded steps: CPU time of one core,
    less sensitive to machine load than wall time."""
    import resource

    from cellenv.recording.writer import FrameWriter

    def cpu():
        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
    sim = solver.Simulation(scene)
    sim.step(2)
    cap = CaptureTransport()
    paths = {k: out / f"cpu.{k}" for k in sinks}
    rec = Recorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), scene=scene, transport=cap, **opts)
    obs = RecordingObserver(rec)
    for _ in range(steps):
        obs(sim)
        sim.step(1)
    rec.close()
    plain = solver.Simulation(scene)
    plain.step(2)
    w = FrameWriter(cap.config)
    step_cpu = write_cpu = 0.0
    for i in range(0, len(cap.msgs), 20):
        c0 = cpu()
        plain.step(20)
        c1 = cpu()
        for m in cap.msgs[i:i + 20]:
            w.write(m)
            if w.flush_due():
                w.flush()
        write_cpu += cpu() - c1
        step_cpu += c1 - c0
    c0 = cpu()
    w.close({})
    write_cpu += cpu() - c0
    return step_cpu / (20 * -(-len(cap.msgs) // 20)), write_cpu / len(cap.msgs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backend", default="process", choices=["process", "thread"])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--writer-cpu", action="store_true", help="instead: the writer's CPU per frame against the "
                    "solver's CPU per step, both in this process (mcap, rrd, both; default options)")
    a = ap.parse_args(argv)
    scene = solver.preset("migration", level=a.level)
    timed_plain(scene, 20)                    # compile / warm caches
    if a.writer_cpu:
        with tempfile.TemporaryDirectory() as tmp:
            print(f"migration level {a.level} ({10 * 4 ** a.level + 2} vertices), {a.steps} frames (every step), "
                  f"CPU time in one process, median of {a.repeats}")
            print(f"{'configuration':16s} {'solver cpu ms/step':>18s} {'writer cpu ms/frame':>19s} {'ratio':>6s}")
            for cfg in ("mcap", "rrd", "mcap+rrd"):
                sinks, opts = CONFIGS[cfg]
                res = [writer_cpu_in_process(scene, a.steps, Path(tmp), sinks, **opts) for _ in range(a.repeats)]
                st, wr = statistics.median(r[0] for r in res), statistics.median(r[1] for r in res)
                print(f"{cfg:16s} {1e3 * st:18.3f} {1e3 * wr:19.3f} {wr / st:6.2f}")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for cfg in a.configs:
            sinks, opts = CONFIGS[cfg]
            base, rec, sizes, frames, wcpu = [], [], None, 0, []
            for r in range(a.repeats):
                base.append(timed_plain(scene, a.steps))
                d, sizes, frames, w = timed_recorded(scene, a.steps, Path(tmp), sinks, backend=a.backend, **opts)
                rec.append(d)
                if w is not None:
                    wcpu.append(w)
            b, t = statistics.median(base), statistics.median(rec)
            rows.append({"config": cfg, "options": {k: v for k, v in opts.items()},
                         "n_vertices": 10 * 4 ** a.level + 2, "frames": frames,
                         "plain_ms_per_step": 1e3 * b, "recorded_ms_per_step": 1e3 * t,
                         "overhead_percent": 100 * (t - b) / b,
                         "writer_cpu_ms_per_frame": 1e3 * statistics.median(wcpu) if wcpu else None,
                         "bytes_per_frame": {k: round(v) for k, v in sizes.items()}})
        b = statistics.median(timed_plain(scene, a.steps) for _ in range(a.repeats))
        busy = statistics.median(timed_plain_beside_busy_process(scene, a.steps) for _ in range(a.repeats))
        rows.append({"config": "control: busy neighbour", "options": {}, "n_vertices": 10 * 4 ** a.level + 2,
                     "frames": 0, "plain_ms_per_step": 1e3 * b, "recorded_ms_per_step": 1e3 * busy,
                     "overhead_percent": 100 * (busy - b) / b, "writer_cpu_ms_per_frame": None,
                     "bytes_per_frame": {}})
    if a.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"migration level {a.level} ({10 * 4 ** a.level + 2} vertices), {a.steps} steps, every step "
              f"recorded, backend {a.backend}, median of {a.repeats}; lean = {LEAN}")
        print(f"{'configuration':24s} {'plain ms/step':>13s} {'recorded':>9s} {'overhead':>9s} "
              f"{'writer cpu ms/frame':>19s}  bytes per frame")
        for r in rows:
            sz = ", ".join(f"{k} {v / 1024:.1f} KiB" for k, v in r["bytes_per_frame"].items())
            w = "" if r["writer_cpu_ms_per_frame"] is None else f"{r['writer_cpu_ms_per_frame']:.3f}"
            print(f"{r['config']:24s} {r['plain_ms_per_step']:13.3f} {r['recorded_ms_per_step']:9.3f} "
                  f"{r['overhead_percent']:8.1f}% {w:>19s}  {sz}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
