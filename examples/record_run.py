"""Record a scripted solver run to rerun (.rrd) and MCAP files, then read it back.

    python examples/record_run.py [OUT_DIR] [--t-end 20] [--level 3]

Open the results with ``rerun OUT_DIR/run.rrd`` or in Foxglove (open ``OUT_DIR/run.mcap``).
Prints the frames read back, the mean centroid speed [l/τ] next to the closed form 2Γ₁/(ξR),
and the relative volume drift over the run.
"""
import argparse
import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

import solver  # noqa: E402
from cellenv.recording import Recorder, RecordingObserver, load_trajectory  # noqa: E402

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("out", nargs="?", default="runs/example", help="output directory (default runs/example)")
p.add_argument("--t-end", type=float, default=20.0, help="simulated time [τ] (default 20)")
p.add_argument("--level", type=int, default=3, help="icosphere level (default 3: 642 vertices)")
a = p.parse_args()
if not a.t_end > 0:
    p.error(f"--t-end {a.t_end} is invalid: allowed is a time > 0")
out = a.out
scene = solver.preset("migration", level=a.level)
sim = solver.Simulation(scene)

# every 5th step, the full solver diagnostics every 4th recorded frame
with Recorder(rrd=f"{out}/run.rrd", mcap=f"{out}/run.mcap", scene=scene, metadata={"dt": sim.dt}) as rec:
    sim.run(t_end=a.t_end, observer=RecordingObserver(rec, diagnostics_every=4), every=5)

traj = load_trajectory(f"{out}/run.mcap")          # float64, bitwise as simulated
print(f"{len(traj)} frames, t = {traj.time[0]:g} .. {traj.time[-1]:.4g} τ, {traj.vertices[0].shape[0]} vertices")
v = traj.distance_travelled() / traj.duration()
print(f"mean speed {v:.4f} (closed form {2 * scene.gamma1 / (scene.xi * scene.radius):.4f})")
vol = np.array([d["volume"] for d in traj.diagnostics if "volume" in d])
print(f"relative volume drift {np.ptp(vol) / vol[0]:.2e} over {len(vol)} frames with diagnostics")
