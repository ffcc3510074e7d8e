"""What the four baseline command lines share: one seed syntax, the controller list, clear errors and
the evaluation over worker processes.

* ``--seeds A:B`` (seeds A..B−1) or ``--seeds N`` (seeds 0..N−1), the same in every baseline module;
* ``--controllers a,b`` from the names each module lists in its ``--help``;
* a bad value exits with argparse's one-line ``error:`` naming the flag, the value and what is allowed
  (status 2), never a traceback;
* ``--workers K`` (default: one per core, at most one per seed; 1 = in this process): the seeds are
  split over K subprocesses, each with its own env, so an evaluation uses every core.  Each episode
  depends only on its seed (the env is reset with it and the controller's ``reset(seed)`` is called),
  so the per-seed results are the same for any K.
"""
from __future__ import annotations

import argparse
import math
import multiprocessing
import os

from cellenv.envs.presets import ENV_PRESETS


def parse_seeds(text: str) -> range:
    """``"A:B"`` → range(A, B) (0 <= A < B), ``"N"`` → range(N) (N >= 1)."""
    allowed = "allowed is A:B (seeds A..B-1, integers 0 <= A < B) or a count N >= 1 (seeds 0..N-1)"
    parts = str(text).split(":")
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: {allowed}") from None
    if len(nums) == 1 and nums[0] >= 1:
        return range(nums[0])
    if len(nums) == 2 and 0 <= nums[0] < nums[1]:
        return range(nums[0], nums[1])
    raise argparse.ArgumentTypeError(f"{text!r} is invalid: {allowed}")


def parse_fraction_range(text: str) -> tuple[float, float]:
    """``"LO:HI"`` or one number, with 0 <= LO <= HI <= 1."""
    allowed = "allowed is LOW:HIGH or one number, with 0 <= LOW <= HIGH <= 1"
    try:
        nums = [float(p) for p in str(text).split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: {allowed}") from None
    if len(nums) == 1:
        nums = nums * 2
    if len(nums) != 2 or not all(math.isfinite(x) for x in nums) or not 0 <= nums[0] <= nums[1] <= 1:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: {allowed}")
    return nums[0], nums[1]


def parse_fraction(text: str) -> float:
    """One number in [0, 1]."""
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not 0 <= x <= 1:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: allowed is a number 0 <= x <= 1")
    return x


def controller_list(names) -> callable:
    """An argparse type: a comma-separated list of ``names`` (in the order given)."""
    names = tuple(names)

    def parse(text: str) -> list[str]:
        chosen = [n.strip() for n in str(text).split(",") if n.strip()]
        bad = [n for n in chosen if n not in names]
        if bad or not chosen:
            raise argparse.ArgumentTypeError(f"{text!r} is invalid: {', '.join(map(repr, bad)) or 'nothing'} "
                                             f"{'is not a controller' if len(bad) <= 1 else 'are not controllers'}"
                                             f"; allowed are {', '.join(names)} (comma-separated)")
        return chosen
    return parse


def positive_workers(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: allowed is an integer >= 1")
    return k


def baseline_parser(module: str, description: str, controllers: dict, default_controllers: str,
                    default_seeds: str = "10000:10020", presets: bool = True) -> argparse.ArgumentParser:
    """The shared flags of ``python -m <module>``; ``controllers`` maps each name to a one-line
    description (listed in --help)."""
    listing = "; ".join(f"{k}: {v}" for k, v in controllers.items())
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=description)
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds(default_seeds),
                   help=f"A:B (seeds A..B-1) or a count N (seeds 0..N-1); default {default_seeds}")
    p.add_argument("--controllers", type=controller_list(controllers), default=default_controllers.split(","),
                   help=f"comma-separated controllers, default {default_controllers}. Controllers: {listing}")
    if presets:
        p.add_argument("--preset", default="fast", choices=sorted(ENV_PRESETS), help="env preset (default fast)")
    p.add_argument("--workers", type=positive_workers, default=None,
                   help="worker processes, one env each (default: one per core, at most one per seed; "
                        "1 = in this process); the results do not depend on it")
    p.add_argument("--json", default=None, metavar="PATH", help="write the results here")
    return p


def default_workers(n_seeds: int) -> int:
    return max(1, min(os.cpu_count() or 1, n_seeds))


def _worker(job):
    runner, env_id, env_kwargs, controller_name, controller_kwargs, seeds = job
    import gymnasium as gym

    import cellenv  # noqa: F401  (registers the envs)
    env = gym.make(env_id, **env_kwargs)
    try:
        return [runner.run(env, runner.make_controller(controller_name, env, **controller_kwargs), s) for s in seeds]
    finally:
        env.close()


class Runner:
    """How a baseline module evaluates: ``make_controller(name, env, **kwargs)`` and
    ``run(env, controller, seed) -> dict`` (module-level callables, so that workers can use them)."""

    def __init__(self, make_controller, run):
        self.make_controller, self.run = make_controller, run


def run_seeds(runner: Runner, env_id: str, env_kwargs: dict, name: str, seeds, workers: int | None = None,
              env=None, **controller_kwargs) -> list[dict]:
    """``runner.run`` once per seed, over ``workers`` processes (default :func:`default_workers`), in seed order."""
    seeds = [int(s) for s in seeds]
    workers = default_workers(len(seeds)) if workers is None else min(int(workers), max(1, len(seeds)))
    if workers <= 1:
        import gymnasium as gym

        import cellenv  # noqa: F401
        own = env is None
        env = gym.make(env_id, **env_kwargs) if own else env
        try:
            ctrl = runner.make_controller(name, env, **controller_kwargs)
            return [runner.run(env, ctrl, s) for s in seeds]
        finally:
            if own:
                env.close()
    chunks = [seeds[i::workers] for i in range(workers)]
    jobs = [(runner, env_id, env_kwargs, name, controller_kwargs, c) for c in chunks]
    # forkserver: a clean child (no inherited numba/OpenMP state), cellenv imported once per worker
    ctx = multiprocessing.get_context("forkserver")
    with ctx.Pool(workers) as pool:
        parts = pool.map(_worker, jobs)
    by_seed = {e["seed"]: e for part in parts for e in part}
    return [by_seed[s] for s in seeds]
