"""The env and recording rows of the extremes matrix (:mod:`solver.validation.extremes`, docs/theory/model.md §6).

``solver`` never imports gymnasium, rerun, mcap or cellenv, so the rows that exercise the env
and the recorder live here and join the matrix through :func:`solver.validation.extremes.register_row`
when this module is imported (``cellenv validate`` imports it before running any case):

=====================  ===========  ================================================================
row                    expected     what is run
=====================  ===========  ================================================================
env-absurd-dt          named error  CellMigration-v0 with dt = 5 τ: truncated, info["failure"], clean state
env-dt-1               named error  the same with dt = 1 τ
recording-dt-2x        named error  a recorded run that fails (dt = 2 × the limit): every frame finite,
                                    the failure stored in the MCAP summary
recording-nan-tension  named error  a tension field turning NaN mid-run: no NaN in the files
=====================  ===========  ================================================================

Run: ``cellenv validate extremes --set rows=env-absurd-dt,recording-nan-tension`` or
``python -m cellenv.extremes_rows [--json] [ROW ...]`` (the whole matrix, these rows included).
"""
from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path

import numpy as np

from solver.validation import extremes
from solver.validation.extremes import INSTABILITY_REASONS, SOLVER_REASONS, register_row, state_defects

#: the rows this module adds to :data:`solver.validation.extremes.ROWS`
ROW_NAMES = ("env-absurd-dt", "env-dt-1", "recording-dt-2x", "recording-nan-tension")


def _nonfinite(*arrays) -> int:
    """Number of NaN/inf entries over ``arrays`` (None entries are skipped)."""
    return int(sum(np.count_nonzero(~np.isfinite(np.asarray(a, dtype=np.float64))) for a in arrays
                   if a is not None))


def _explicit_limit(scene) -> float:
    """The explicit stability estimate [τ] of ``scene``'s initial state."""
    from solver import Simulation
    return Simulation(scene).dt_stability


# ----------------------------------------------------------------------------------------------
# env rows
# ----------------------------------------------------------------------------------------------

def _env_row(res, dt, max_steps=50):
    """``gymnasium.make('cellenv/CellMigration-v0', dt=dt)`` stepped until it truncates: the
    failure is named, the last observation, reward and info are finite, the mesh untangled,
    and a further step raises ResetNeeded."""
    import gymnasium as gym

    import cellenv  # noqa: F401  (registers the env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")           # the StabilityWarning is the point of the row
        env = gym.make("cellenv/CellMigration-v0", dt=dt, info_arrays=True)
        res.run = (f"gymnasium.make('cellenv/CellMigration-v0', dt={dt:g}) (= {dt / env.unwrapped.dt_stability:.0f} × "
                   f"its stability estimate), action p = (1, 0, 0), ≤ {max_steps} actions")
        obs, info = env.reset(seed=0)
        res.level, res.n_vertices = env.unwrapped.scene.level, int(info["vertices"].shape[0])
        action = np.array([1.0, 0.0, 0.0], np.float32)
        truncated = terminated = False
        k = 0
        for k in range(1, max_steps + 1):
            obs, reward, terminated, truncated, info = env.step(action)
            if truncated or terminated:
                break
        after = None
        if truncated:
            try:
                env.step(action)
            except gym.error.ResetNeeded as e:
                after = e
        env.close()
    f = info.get("failure")
    res.outcome = (f"truncated after {k} actions: {f['reason']} at solver step {f['step']}" if f
                   else f"not truncated after {k} actions")
    res.flag("truncated (not terminated)", truncated and not terminated)
    res.flag("info['failure'] has reason, message, step, time, diagnostics",
             bool(f) and f.get("reason") in SOLVER_REASONS and {"message", "step", "time", "diagnostics"} <= set(f))
    res.add("non-finite in the last observation and reward",
            _nonfinite(*obs.values(), reward) if isinstance(obs, dict) else _nonfinite(obs, reward), 0, "<=")
    res.flag("last observation inside observation_space", env.observation_space.contains(obs))
    res.add("non-finite in info vertices/velocities/tension/centroid",
            _nonfinite(info["vertices"], info["velocities"], info["tension"], info["centroid"]), 0, "<=")
    defects = state_defects(info["vertices"], info["faces"])
    res.add("defects of the last state (info vertices, faces)", len(defects), 0, "<=", note="; ".join(defects) or None)
    res.flag("step() after the failure raises ResetNeeded", after is not None)


@register_row("env-absurd-dt", "env: an absurd dt = 5 τ", "named error", needs="cellenv")
def row_env_absurd_dt(res):
    _env_row(res, 5.0)


@register_row("env-dt-1", "env: dt = 1 τ (far above the explicit limit)", "named error", needs="cellenv")
def row_env_dt_1(res):
    _env_row(res, 1.0)


# ----------------------------------------------------------------------------------------------
# recording rows
# ----------------------------------------------------------------------------------------------

def trajectory_defects(traj) -> tuple[int, list[str]]:
    """Non-finite entries over all frames of a loaded trajectory (vertices, tension, velocities,
    centroid, float diagnostics), and the frames/fields holding them."""
    count, where = 0, []
    for i in range(len(traj)):
        for name in ("vertices", "tension", "velocities"):
            n = _nonfinite(getattr(traj, name)[i])
            if n:
                count += n
                where.append(f"frame {i} {name}")
        n = _nonfinite(traj.centroid[i])
        if n:
            where.append(f"frame {i} centroid")
        for key, val in traj.diagnostics[i].items():
            if isinstance(val, float) and not math.isfinite(val):
                n += 1
                where.append(f"frame {i} diagnostics[{key!r}]")
        count += n
    return count, where


def _recording_row(res, scene, tension=None, reasons=INSTABILITY_REASONS, steps=200):
    """``record_simulation_run`` (rrd + mcap, every step) of a run that fails: the failure is
    named and stored, every frame of both files loads back and is finite, the last mesh clean."""
    from solver import Simulation

    from cellenv.recording import load_trajectory, record_simulation_run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(scene, tension=tension)
    res.level, res.n_vertices = scene.level, sim.mesh.n_vertices
    with tempfile.TemporaryDirectory(prefix="cellenv-extremes-") as tmp:
        out = Path(tmp) / "run"
        with np.errstate(all="ignore"):
            summary = record_simulation_run(sim, out, steps=steps, every=1, diagnostics_every=1,
                                            backend="thread")
        f = summary["failure"]
        res.outcome = (f"{f['reason']} at step {f['step']}; {summary['frames']} frames written" if f
                       else f"no failure in {steps} steps; {summary['frames']} frames written")
        res.flag("run stopped with a named SolverError", bool(f) and f["reason"] in reasons)
        for fmt in ("mcap", "rrd"):
            traj = load_trajectory(out.with_name("run." + fmt))
            count, where = trajectory_defects(traj)
            res.add(f"non-finite values in the {fmt} frames", count, 0, "<=", note=", ".join(where[:6]) or None)
            res.flag(f"{fmt}: all {summary['frames']} frames load back", len(traj) == summary["frames"])
            if fmt == "mcap":
                res.flag("mcap summary stores the failure",
                         bool(traj.failure) and traj.failure.get("reason") == (f or {}).get("reason"))
                defects = state_defects(traj.vertices[-1], traj.faces[-1])
                res.add("defects of the last recorded mesh", len(defects), 0, "<=", note="; ".join(defects) or None)


@register_row("recording-dt-2x", "a recorded run that fails (explicit dt = 2 × the limit)", "named error",
              needs="cellenv")
def row_recording_dt_2x(res):
    from solver import preset
    scene = preset("migration", level=2)
    limit = _explicit_limit(scene)
    res.run = f"record_simulation_run (rrd + mcap, every step), level 2, dt = 2 × {limit:.4g}"
    _recording_row(res, scene.replace(dt=2.0 * limit))


class TensionTurningNaN:
    """Γ = Γ₀ − Γ₁ p̂·r̂ (p̂ = x̂), but NaN on vertex 0 once the centroid has moved ``after`` [l]
    along x: a user tension field that breaks mid-run (solver tension-field protocol)."""

    is_uniform = False

    def __init__(self, gamma0, gamma1, after):
        from solver import PolarizedTension
        self._field = PolarizedTension(gamma0, gamma1, (1.0, 0.0, 0.0))
        self.after = after

    def evaluate(self, X, centroid, out):
        self._field.evaluate(X, centroid, out)
        if centroid[0] > self.after:
            out[0] = np.nan

    def max_tension(self):
        return self._field.max_tension()


@register_row("recording-nan-tension", "a user tension field that turns NaN mid-run, recorded",
              "named error", needs="cellenv")
def row_recording_nan(res):
    from solver import preset
    scene = preset("migration", level=2)
    res.run = "record_simulation_run of a level-2 migrating cell whose tension turns NaN at x_c > 0.3 l"
    _recording_row(res, scene, tension=TensionTurningNaN(scene.gamma0, scene.gamma1, 0.3),
                   reasons=frozenset({"non_finite"}))


if __name__ == "__main__":
    import sys
    sys.exit(extremes.main())
