"""``RecordTrajectory``: a Gymnasium wrapper writing one recording per episode.

>>> env = RecordTrajectory(gymnasium.make("cellenv/CellMigration-v0"), "runs/rl")   # doctest: +SKIP

Files: ``DIR/{name_prefix}-{instance}-ep{episode:05d}.rrd`` / ``.mcap``.  ``instance``
defaults to the process id plus a per-process counter, so that the sub-envs of a vector env
(each wrapped by its own ``RecordTrajectory``, in one process or several) never share a file;
pass ``instance=`` for stable names.  One background writer process serves all episodes of a
wrapper.

It reads the env's ``info`` (``vertices``, ``faces``, ``tension``, ``velocities``, ``time``,
``sim_step``, ``centroid``, ``diagnostics``, ``failure``) on reset and on every step, plus
the action and reward; ``env.unwrapped.scene`` goes into the metadata with the env id, its
keyword arguments and the reset seed, which is what ``cellenv replay --verify`` needs.
Unless given, the colour range is the env's tension bounds (``env.unwrapped.codec.bounds``,
what any action can reach) and the target (``env.unwrapped.target``, ``target_radius``) is
drawn in both viewers.
"""
from __future__ import annotations

import itertools
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

from .errors import NonFiniteFrameError
from .recorder import Recorder, positive_int
from .transport import make_transport

_instances = itertools.count()
REQUIRED_INFO = ("vertices", "faces", "time", "sim_step")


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
        try:
            self.recorder.record(time=info["time"], step=info["sim_step"], vertices=info["vertices"],
                                 faces=info["faces"], tension=info.get("tension"),
                                 velocities=info.get("velocities"), centroid=info.get("centroid"),
                                 action=None if action is None else self._flat(action), reward=reward,
                                 diagnostics=info.get("diagnostics"), force=force)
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
                opts.setdefault("tension_range", tuple(bounds))
            if getattr(base, "target", None) is not None:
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
