"""cellenv: simulate, steer and record a migrating cell's fluid membrane.

The numerics live in the ``solver`` package; ``cellenv`` adds the command line (``cellenv run``,
``cellenv validate``, ``cellenv bench``) and, in later releases, the Gymnasium environment and the
trajectory recorders.
"""
from solver import __version__

__all__ = ["__version__"]
