"""cellenv: simulate, steer and record a migrating cell's fluid membrane.

The numerics live in the ``solver`` package; ``cellenv`` adds the command line (``cellenv run``,
``cellenv validate``, ``cellenv bench``), the Gymnasium environment ``cellenv/CellMigration-v0``
(registered on import; see :mod:`cellenv.envs`) and the trajectory recorders (:mod:`cellenv.recording`).

Importing cellenv also selects numba's fork-safe ``workqueue`` threading layer unless the user
chose one (see :mod:`cellenv.envs.forksafe`), so ``gymnasium.make_vec(..., vectorization_mode="async")``
works with the default ``fork`` start method.
"""
from solver import __version__

from cellenv.envs import ensure_fork_safe_numba as _ensure_fork_safe_numba
from cellenv.envs import register_envs as _register_envs

_ensure_fork_safe_numba()
_register_envs()

__all__ = ["__version__"]
