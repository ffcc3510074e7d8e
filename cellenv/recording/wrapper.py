"""``RecordTrajectory``: a Gymnasium wrapper writing one recording per episode.

>>> env = RecordTrajectory(gymnasium.make("cellenv/CellMigration-v0"), "runs/rl")   # doctest: +SKIP

Files: ``DIR/{name_prefix}-{instance}-ep{episode:05d}.rrd`` / ``.mcap``.  ``instance``
defaults to the process id plus a per-process counter, so that the sub-envs of a vector env
(each wrapped by its own ``RecordTrajectory``, in one process or several) never share a file;
pass ``instance=`` for stable names.  One background writer process serves all episodes of a
wrapper.

It asks the env for its per-step arrays (``env.unwrapped.request_info_arrays()``, where the
env has it) and reads the env's ``info`` (``vertices``, ``faces``, ``tension``, ``velocities``, ``time``,
``sim_step``, ``centroid``, ``diagnostics``, ``failure`` and, where the env has them,
``regulator``) on reset and on every step, plus the action and reward, and the external flow of
the simulation (``env.unwrapped.sim.flow``: FlowNavigation-v0's drift + shear, a linear flow);
``env.unwrapped.scene`` goes into the metadata with the env id, its keyword arguments and the
reset seed, which is what ``cellenv replay --verify`` needs.  Unless given, the colour range is
what any action can reach (the env's tension bounds ``env.unwrapped.codec.bounds``, widened by
the regulator's gain Γ_a for a regulator scene) and the target (``env.unwrapped.target``,
``target_radius``) is drawn in both viewers, the flow as teal arrows around the cell; a ShapeControl
env's target shape (``target_axis``, ``target_amplitude``) replaces the target: drawn as a ghost
beside the cell, with ``info["shape_error"]`` plotted every frame.  Every frame carries the energies:
on the steps whose ``info`` has no ``diagnostics`` they come from ``sim.energies`` (:func:`frame_diagnostics`).
``color_by="regulator"`` colours the membrane by the regulator c instead of the tension
(SelfPolarizingCell-v0: the field that polarizes the cell), over a range from the env's steady
profile (``env.unwrapped.profile``, :func:`regulator_colour_range`).
"""
from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

from .arrows import linear_flow_params
from .errors import NonFiniteFrameError
from .recorder import Recorder, positive_int
from .transport import make_transport

_instances = itertools.count()
REQUIRED_INFO = ("vertices", "faces", "time", "sim_step")


def regulator_colour_range(u, c) -> tuple[float, float]:
    """Colour range of the regulator for a steady profile c(u), u = r̂·p̂: from 0.9 × its lowest
    value (the front) to its value at u = −0.5, rounded out to 0.1.  c rises steeply in a narrow
    rear cap: over the whole span the front three quarters of the surface (which the camera, placed
    towards the target, mostly sees) would share the darkest colours; the rear quarter saturates."""
    u, c = np.asarray(u, dtype=float), np.asarray(c, dtype=float)
    lo = math.floor(9 * float(c.min())) / 10
    hi = math.ceil(10 * float(np.interp(-0.5, u, c)) - 1e-9) / 10
    return lo, max(hi, lo + 0.1)


#: scalars of an env's info plotted with every frame (when the env gives them)
TASK_SCALARS = ("shape_error",)


def frame_diagnostics(info: dict, sim) -> dict | None:
    """The info's ``diagnostics`` plus, on the steps where the env leaves them out, the energies of the
    simulation's current state (``sim.energies``: its force evaluation is cached, and reused by the
    next step's velocity) and the task's scalars (:data:`TASK_SCALARS`), so that every frame has them."""
    d = dict(info.get("diagnostics") or {})
    for k in TASK_SCALARS:
        v = info.get(k)
        if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and k not in d:
            d[k] = float(v)
    if "energy" not in d and sim is not None and hasattr(sim, "energies"):
        try:
            with np.errstate(all="ignore"):
                en = sim.energies
            d.update(energy=float(en.total), energy_osmotic=float(en.osmotic), energy_tension=float(en.tension),
                     energy_bending=float(en.bending))
        except Exception:                 # a broken state (the step's failure is recorded): no energy
            pass
    return d or None


def target_shape_mesh(axis, amplitude: float, level: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of r(d) = 1 + s P₂(n̂·d) on an icosphere (ShapeControl-v0's target shape, in
    units of the mean radius, centred on 0)."""
    from solver.mesh.mesh import icosphere
    m = icosphere(level)
    d = np.asarray(m.vertices, dtype=float)
    d /= np.linalg.norm(d, axis=1)[:, None]
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    u = d @ n
    return d * (1.0 + float(amplitude) * 0.5 * (3.0 * u * u - 1.0))[:, None], np.asarray(m.faces)


def _jsonable(value):
    try:
        return json.loads(json.dumps(value, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    except (TypeError, ValueError):
        return str(value)


class RecordTrajectory(gym.Wrapper):
    """Record every episode of ``env`` into ``directory``.

    Parameters
    ----------
    directory : output folder (created).
    name_prefix, instance : file naming (see the module docstring).
    stride : record every ``stride``-th step (the reset state and the episode's last step
        always).  ``cellenv replay --verify`` needs ``stride=1`` (every action stored).
    formats : any of ``"rrd"``, ``"mcap"``.
    episode_trigger : ``callable(episode_index) -> bool``; default: every episode.
    **recorder_options : passed to :class:`~.recorder.Recorder` (``preview_every``,
        ``flush_interval``, ``backend``, ``mcap_compression``, ...).
    """

    def __init__(self, env: gym.Env, directory, *, name_prefix: str = "cellenv", instance: str | None = None,
                 stride: int = 1, formats=("rrd", "mcap"), episode_trigger=None, **recorder_options):
        super().__init__(env)
        request = getattr(env.unwrapped, "request_info_arrays", None)
        if callable(request):           # cellenv envs leave the per-step arrays out of info unless asked
            request(True)
        stride = positive_int("stride", stride)
        bad = set(formats) - {"rrd", "mcap"}
        if bad or not formats:
            raise ValueError(f"formats {sorted(bad) or list(formats)} are invalid: allowed are 'rrd', 'mcap'")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        n = next(_instances)
        self.instance = instance if instance is not None else (f"{os.getpid()}" + (f"-{n}" if n else ""))
        self.name_prefix = name_prefix
        self.stride = stride
        self.formats = tuple(formats)
        self.episode_trigger = episode_trigger
        self.recorder_options = recorder_options
        self.episode = -1
        self.recorder: Recorder | None = None
        self.files: list[str] = []            # every file written so far
        self._transport = None
        self._steps = 0
        self._failure = None

    # -- helpers ------------------------------------------------------------------------------
    def episode_paths(self, episode: int) -> dict:
        stem = f"{self.name_prefix}-{self.instance}-ep{episode:05d}"
        return {fmt: self.directory / f"{stem}.{fmt}" for fmt in self.formats}

    def _record(self, info: dict, action=None, reward=None, force=False) -> None:
        """Record one frame; a frame holding NaN/inf ends this episode's recording like a solver
        failure: the files keep the finite frames before it and store the failure."""
        missing = [k for k in REQUIRED_INFO if k not in info]
        if missing:
            raise KeyError(f"RecordTrajectory: the env's info lacks {', '.join(missing)} "
                           f"(needed: {', '.join(REQUIRED_INFO)})")
        sim = getattr(self.env.unwrapped, "sim", None)
        flow = linear_flow_params(getattr(sim, "flow", None), strict=False)
        diagnostics = frame_diagnostics(info, sim)
        try:
            self.recorder.record(time=info["time"], step=info["sim_step"], vertices=info["vertices"],
                                 faces=info["faces"], tension=info.get("tension"),
                                 velocities=info.get("velocities"), centroid=info.get("centroid"),
                                 action=None if action is None else self._flat(action), reward=reward,
                                 diagnostics=diagnostics, force=force,
                                 regulator=info.get("regulator"), flow=flow,
                                 walls=getattr(getattr(sim, "scene", None), "walls", None) or None)
        except NonFiniteFrameError as e:
            refused = e.as_failure()
            if self._failure is None:
                self._failure = refused
            self._finish(ended="non-finite frame", refused_frame=refused["message"])

    def _flat(self, action):
        try:
            a = np.asarray(action, dtype=float)
            if a.dtype != object:
                return a
        except (TypeError, ValueError):
            pass
        return np.asarray(gym.spaces.flatten(self.env.action_space, action), dtype=float)

    def _recording_metadata(self, seed, options) -> dict:
        spec = getattr(self.env, "spec", None)
        start = getattr(self.env.unwrapped, "start", None)
        return {"source": {"kind": "env", "env_id": getattr(spec, "id", None),
                           "start": None if start is None else [float(v) for v in np.ravel(start)],
                           "env_kwargs": _jsonable(dict(getattr(spec, "kwargs", {}) or {})),
                           "seed": seed, "options": _jsonable(options), "episode": self.episode,
                           "stride": self.stride, "instance": self.instance}}

    def _finish(self, **summary) -> None:
        if self.recorder is not None:
            rec, self.recorder = self.recorder, None
            rec.close(failure=self._failure, steps=self._steps, **summary)

    # -- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._finish(ended="reset")
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self._steps = 0
        self._failure = None
        if self.episode_trigger is None or self.episode_trigger(self.episode):
            if self._transport is None:
                self._transport = make_transport(self.recorder_options.get("backend", "process"),
                                                 self.recorder_options.get("queue_size", 64))
            paths = self.episode_paths(self.episode)
            opts = {k: v for k, v in self.recorder_options.items() if k not in ("backend", "queue_size")}
            base = self.env.unwrapped
            scene = getattr(base, "scene", None)
            bounds = getattr(getattr(base, "codec", None), "bounds", None)
            if bounds is not None:
                lo, hi = (float(b) for b in bounds)
                if getattr(scene, "regulator", False):      # Γ₀ + Γ_a tanh(c − 1) + the action's δΓ
                    gain = abs(float(getattr(scene, "regulator_gain", 0.0) or 0.0))
                    lo, hi = lo - gain, hi + gain
                opts.setdefault("tension_range", (lo, hi))
            profile = getattr(base, "profile", None)       # SelfPolarizingCell: the steady regulator profile
            if profile is not None and getattr(scene, "regulator", False):
                opts.setdefault("regulator_range", regulator_colour_range(*profile))
            shape_axis, shape_amp = getattr(base, "target_axis", None), getattr(base, "target_amplitude", None)
            if shape_axis is not None and shape_amp is not None:   # ShapeControl: the shape is the target
                opts.setdefault("target_shape", target_shape_mesh(shape_axis, shape_amp))
            elif getattr(base, "target", None) is not None:
                opts.setdefault("target", np.asarray(base.target, dtype=float))
                if getattr(base, "target_radius", None) is not None:
                    opts.setdefault("target_radius", float(base.target_radius))
            self.recorder = Recorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), scene=scene,
                                     metadata=self._recording_metadata(seed, options), stride=self.stride,
                                     transport=self._transport, **opts)
            self.files.extend(str(p) for p in paths.values())
            self._record(info, force=True)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        if self.recorder is not None:
            done = bool(terminated or truncated)
            if info.get("failure") is not None:
                self._failure = _jsonable(info["failure"])
            self._record(info, action=action, reward=float(reward), force=done)
            if done:
                self._finish(ended="terminated" if terminated else "truncated")
        return obs, reward, terminated, truncated, info

    def close(self):
        try:
            self._finish(ended="closed")
        finally:
            if self._transport is not None:
                self._transport.shutdown()
                self._transport = None
            super().close()
