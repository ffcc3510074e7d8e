"""Record the main job and one episode of each of the four envs, and screenshot them in rerun's web viewer.

    python examples/recording_screenshots.py [--out runs/screenshots] [--recordings runs/screenshots/rec]
        [--t-end 250] [--max-steps 120] [--only main rl flow shape selfpol] [--screenshot-tool rrd-screenshot]
        [--wait 40]

1. the main job, ``cellenv run migration`` (to ``REC/demo/run.rrd``, ``run.mcap``);
2. one episode (seed 0) of each env, steered by its scripted baseline controller and recorded by
   ``RecordTrajectory`` (to ``REC/<name>/``), cut at ``--max-steps`` actions: ``rl``
   CellMigration-v0 (polarity controller; 120 actions = 24 τ, about half the way: the viewer opens on
   the last frame, and at the end of a full episode the target lies inside the cell), ``flow``
   FlowNavigation-v0 (drift-compensating controller, flow arrows), ``shape`` ShapeControl-v0 (PI shape
   controller, the translucent target shape and the shape error), ``selfpol`` SelfPolarizingCell-v0
   (steering controller, coloured by the regulator);
3. with an ``rrd-screenshot`` tool (``FILE.rrd OUT_PREFIX SECONDS``: opens a recording in rerun's
   web viewer in headless Chromium and saves a PNG), each recording as a user sees it:
   ``OUT/recording-<name>.png``.  Without the tool the screenshots are skipped (said so on stdout).

The PNGs go under ``runs/`` by default; ``--out docs`` regenerates the committed
``docs/recording-*.png`` (the recordings stay under ``runs/`` either way).

Prints, per recording, what a viewer will show: the colour map and its range, the share of
vertices at an end colour on the last frame, the target, the longest arrow / R and the chunk
count against its lower bound (:func:`cellenv.recording.view_check.view_summary`).
"""
import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import gymnasium as gym  # noqa: E402

import cellenv  # noqa: E402,F401  (registers the env)
from cellenv.cli.run import run_scene  # noqa: E402
from cellenv.recording import RecordTrajectory  # noqa: E402
from cellenv.recording.view_check import view_summary  # noqa: E402

NAMES = ("main", "rl", "flow", "shape", "selfpol")


def record_main_job(out: Path, t_end: float | None) -> Path:
    run_scene("migration", out / "demo", t_end=t_end, progress=False)
    return out / "demo" / "run.rrd"


def controller_for(name: str, env):
    """(env id, controller, RecordTrajectory options) of an env's scripted baseline."""
    base = env.unwrapped
    if name == "rl":
        from cellenv.envs.baseline import PolarityController
        return PolarityController(), {}
    if name == "flow":
        from cellenv.envs.flow_baseline import DriftCompensatingController
        return DriftCompensatingController(base.top_speed), {}
    if name == "shape":
        from cellenv.envs.shape_baseline import ShapeController
        return ShapeController(dim=env.action_space.shape[0], radius=base.radius), {}
    from cellenv.envs.selfpol_baseline import SteerController
    return SteerController(base.shape_descriptor.directions), {"color_by": "regulator"}


ENV_IDS = {"rl": "cellenv/CellMigration-v0", "flow": "cellenv/FlowNavigation-v0",
           "shape": "cellenv/ShapeControl-v0", "selfpol": "cellenv/SelfPolarizingCell-v0"}


def record_episode(name: str, out: Path, max_steps: int, seed: int = 0) -> Path:
    env = gym.make(ENV_IDS[name], max_episode_steps=max_steps)
    controller, options = controller_for(name, env)
    env = RecordTrajectory(env, out / name, instance="screenshot", **options)
    try:
        if hasattr(controller, "reset"):
            controller.reset(seed)
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(controller(obs))
            done = terminated or truncated
    finally:
        env.close()
    return next(p for p in map(Path, env.files) if p.suffix == ".rrd")


def screenshot(tool: str, rrd: Path, png: Path, wait: float) -> bool:
    prefix = png.with_suffix("")
    res = subprocess.run([tool, str(rrd), str(prefix), f"{wait:g}"], capture_output=True, text=True)
    shot = Path(f"{prefix}_{wait:g}s.png")
    if res.returncode != 0 or not shot.exists():
        print(f"screenshot of {rrd} failed: {res.stderr.strip() or res.stdout.strip()}", file=sys.stderr)
        return False
    shot.replace(png)
    return True


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/screenshots", help="the PNGs go here (default runs/screenshots; "
                   "--out docs regenerates the committed screenshots)")
    p.add_argument("--recordings", default="runs/screenshots/rec", help="the recordings go here "
                   "(default runs/screenshots/rec)")
    p.add_argument("--t-end", type=float, default=None, help="main job's simulated time [τ] (default: the "
                   "preset's 250)")
    p.add_argument("--max-steps", type=int, default=120, help="each episode's action limit (default 120)")
    p.add_argument("--only", nargs="+", choices=NAMES, default=list(NAMES), help="which recordings (default all)")
    p.add_argument("--screenshot-tool", default="rrd-screenshot", help="the rrd-screenshot command (default: "
                   "rrd-screenshot on PATH); 'none' skips the screenshots")
    p.add_argument("--wait", type=float, default=40.0, help="seconds the viewer plays before the screenshot")
    a = p.parse_args(argv)
    if a.max_steps < 1:
        p.error(f"--max-steps {a.max_steps} is invalid: allowed is an integer >= 1")
    out = Path(a.out)
    rec = Path(a.recordings)
    recordings = {}
    for name in a.only:
        recordings[name] = record_main_job(rec, a.t_end) if name == "main" else record_episode(name, rec, a.max_steps)
    for name, rrd in recordings.items():
        s = view_summary(rrd)
        print(f"{name}: {rrd}: {s['frames']} frames; colour {s['field']} on {s['colormap']} over "
              f"[{s['range'][0]:.3g}, {s['range'][1]:.3g}], {100 * s['end_colour_fraction']:.1f} % of vertices at an "
              f"end colour (last frame); target {'shown' if s['target'] else 'none'}; longest arrow "
              f"{s['longest_arrow_over_R']:.3f} R (limit {s['arrow_fraction']:g} R); {s['chunks']} chunks, lower "
              f"bound {s['chunk_lower_bound']}; view origin {s['view_origin']}")
    tool = None if a.screenshot_tool == "none" else shutil.which(a.screenshot_tool)
    if tool is None:
        print("screenshots skipped: no rrd-screenshot tool")
        return
    out.mkdir(parents=True, exist_ok=True)
    for name, rrd in recordings.items():
        png = out / f"recording-{name}.png"
        if screenshot(tool, rrd, png, a.wait):
            print(f"screenshot: {png}")


if __name__ == "__main__":
    main()
