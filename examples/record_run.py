"""Record a scripted solver run to rerun (.rrd) and MCAP files, then read it back.

    python examples/record_run.py [OUT_DIR]

Open the results with ``rerun OUT_DIR/run.rrd`` or in Foxglove (open ``OUT_DIR/run.mcap``).
"""
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

import solver  # noqa: E402
from cellenv.recording import Recorder, RecordingObserver, load_trajectory  # noqa: E402

out = sys.argv[1] if len(sys.argv) > 1 else "runs/example"
scene = solver.preset("migration", level=3)
sim = solver.Simulation(scene)

# every 5th step, the full solver diagnostics every 4th recorded frame
with Recorder(rrd=f"{out}/run.rrd", mcap=f"{out}/run.mcap", scene=scene, metadata={"dt": sim.dt}) as rec:
    sim.run(t_end=20.0, observer=RecordingObserver(rec, diagnostics_every=4), every=5)

traj = load_trajectory(f"{out}/run.mcap")          # float64, bitwise as simulated
print(f"{len(traj)} frames, t = {traj.time[0]:g} .. {traj.time[-1]:.4g} τ, {traj.vertices[0].shape[0]} vertices")
v = traj.distance_travelled() / traj.duration()
print(f"mean speed {v:.4f} (closed form {2 * scene.gamma1 / (scene.xi * scene.radius):.4f})")
print("volume drift", np.ptp([d["volume"] for d in traj.diagnostics if "volume" in d]))
