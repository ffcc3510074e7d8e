"""cellenv: simulate, steer and record a migrating cell's fluid membrane.

The numerics live in the ``solver`` package; ``cellenv`` adds the command line (``cellenv run``,
``cellenv validate``, ``cellenv bench``), four Gymnasium environments (``cellenv/CellMigration-v0`` and three harder tasks)
(registered on import; see :mod:`cellenv.envs`) and the trajectory recorders (:mod:`cellenv.recording`).

Importing cellenv leaves numba's configuration alone: its kernels are serial, so
``gymnasium.make_vec(..., vectorization_mode="async")`` works with the default ``fork`` start method
as it is (see :mod:`cellenv.envs.forksafe` for user code that runs parallel kernels in workers).
"""
from solver import __version__

from cellenv.envs import register_envs as _register_envs

_register_envs()

__all__ = ["__version__"]
