"""Seeded episodes of the four envs are bit-identical to stored digests.

The digests in ``tests/data/env_episode_digests.json`` hash, for each case, the observations,
rewards, terminated/truncated flags, the scalar info (the keys the stored list names) and, apart,
the per-step arrays (``vertices``, ``faces``, ``tension``, ``velocities``, which the env only puts
into ``info`` with ``info_arrays=True``).  Refactoring the envs (hooks, opt-in info arrays) must
leave every hashed bit in place; a change that alters trajectories on purpose regenerates the file
with ``python tests/test_env_bit_identity.py --write`` and says so in its commit.
"""
from __future__ import annotations

import hashlib
import inspect
import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "env_episode_digests.json"
ARRAY_KEYS = ("vertices", "faces", "tension", "velocities")
#: (case name, env id, make kwargs, steps)
CASES = (
    ("migration-fast", "cellenv/CellMigration-v0", {"preset": "fast", "diagnostics_every": 7}, 30),
    ("migration-harmonics", "cellenv/CellMigration-v0", {"preset": "fast", "codec": "harmonics"}, 12),
    ("migration-accurate", "cellenv/CellMigration-v0", {"preset": "accurate"}, 4),
    ("flow-fast", "cellenv/FlowNavigation-v0", {"preset": "fast", "shear_fraction": 0.5}, 30),
    ("shape-fast", "cellenv/ShapeControl-v0", {"preset": "fast"}, 30),
    ("selfpol-fast", "cellenv/SelfPolarizingCell-v0", {"preset": "fast"}, 30),
)


def _feed(h, x) -> None:
    """Feed a canonical byte form of ``x`` (nested dicts/lists of arrays and scalars) into ``h``."""
    if isinstance(x, dict):
        h.update(b"{")
        for k in sorted(x):
            h.update(repr(k).encode())
            _feed(h, x[k])
        h.update(b"}")
    elif isinstance(x, (list, tuple)):
        h.update(b"[")
        for v in x:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif isinstance(x, (bool, np.bool_)):
        h.update(b"T" if x else b"F")
    elif isinstance(x, (float, np.floating)):
        h.update(struct.pack("<d", float(x)))
    elif isinstance(x, (int, np.integer)):
        h.update(f"i{int(x)}".encode())
    else:
        h.update(repr(x).encode())


def _digest(items) -> str:
    h = hashlib.sha256()
    for x in items:
        _feed(h, x)
    return h.hexdigest()


def run_case(env_id: str, kwargs: dict, steps: int, info_keys=None, arrays: bool = True) -> dict:
    """Digests of one seeded episode: reset(seed=3), then ``steps`` seeded random actions."""
    import gymnasium as gym

    import cellenv  # noqa: F401  (registers the envs)

    from cellenv.envs.cell_migration import CellMigrationEnv

    kw = dict(kwargs)
    if arrays and "info_arrays" in inspect.signature(CellMigrationEnv.__init__).parameters:
        kw["info_arrays"] = True
    env = gym.make(env_id, **kw)
    rng = np.random.default_rng(11)
    obs, info = env.reset(seed=3)
    if info_keys is None:
        info_keys = sorted(k for k in info if k not in ARRAY_KEYS)
    obs_s, rew_s, flags, info_s, arr_s = [obs], [], [], [], []

    def take(info):
        info_s.append({k: info.get(k) for k in info_keys})
        if arrays:
            arr_s.append({k: info[k] for k in ARRAY_KEYS})

    take(info)
    lo, hi = env.action_space.low, env.action_space.high
    for _ in range(steps):
        a = rng.uniform(lo, hi).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        obs_s.append(obs)
        rew_s.append(float(r))
        flags.append((bool(term), bool(trunc)))
        take(info)
        if term or trunc:
            break
    env.close()
    out = {"info_keys": list(info_keys), "observations": _digest(obs_s), "rewards": _digest(rew_s),
           "flags": _digest(flags), "info": _digest(info_s), "n_steps": len(rew_s),
           "last_reward": rew_s[-1] if rew_s else None}
    if arrays:
        out["arrays"] = _digest(arr_s)
    return out


def _stored() -> dict:
    return json.loads(DATA.read_text())


@pytest.mark.parametrize("case", [c[0] for c in CASES])
def test_seeded_episode_bit_identical(case):
    """Observations, rewards, flags, scalar info and (with info_arrays=True) the arrays match bit for bit."""
    name, env_id, kwargs, steps = next(c for c in CASES if c[0] == case)
    ref = _stored()[name]
    got = run_case(env_id, kwargs, steps, info_keys=ref["info_keys"])
    for key in ("n_steps", "observations", "rewards", "flags", "info", "arrays"):
        accepted = [ref[key]] + ref.get("variants", {}).get(key, [])
        assert got[key] in accepted, f"{name}: {key} differs from the stored digest"


@pytest.mark.parametrize("case", ["migration-fast", "flow-fast"])
def test_default_info_has_no_arrays_and_same_episode(case):
    """Without info_arrays the info holds no per-step arrays and the episode is the same bits."""
    name, env_id, kwargs, steps = next(c for c in CASES if c[0] == case)
    ref = _stored()[name]
    got = run_case(env_id, kwargs, steps, info_keys=ref["info_keys"], arrays=False)
    for key in ("n_steps", "observations", "rewards", "flags", "info"):
        assert got[key] == ref[key], f"{name}: {key} differs without info_arrays"
    import gymnasium as gym
    env = gym.make(env_id, **kwargs)
    _, info = env.reset(seed=0)
    assert not set(ARRAY_KEYS) & set(info)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert not set(ARRAY_KEYS) & set(info)
    env.close()


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_env_bit_identity.py --write   (regenerates the stored digests)")
    result = {}
    for name, env_id, kwargs, steps in CASES:
        result[name] = run_case(env_id, kwargs, steps)
        print(name, result[name]["n_steps"], result[name]["observations"][:12], flush=True)
    DATA.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
