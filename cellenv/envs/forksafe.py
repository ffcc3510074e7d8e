"""Fork safety of vector envs next to numba, without touching the process's numba configuration.

cellenv's own kernels are serial (no ``parallel=True``; on 2 cores it did not pay,
docs/theory/numerics.md §7), so a fork-based ``AsyncVectorEnv`` worker that only runs cellenv never
starts a thread pool and is safe under any numba threading layer, even after the parent ran a
parallel kernel under GNU OpenMP.  ``import cellenv`` therefore changes nothing in numba: a user's
own threaded parallel code keeps numba's default layer (``workqueue``, which numba falls back to
without OpenMP/TBB, aborts with "Concurrent access" when two Python threads launch kernels).

Only when *the user's* code runs parallel numba kernels inside fork-based workers (a wrapper, a
callback) after the parent used the OpenMP layer does the child die with ``Terminating: fork()
called from a process already using GNU OpenMP``.  For that case, opt in explicitly:

* :func:`ensure_fork_safe_numba` before numba's first parallel kernel (selects ``workqueue`` for
  this process and its children), or
* ``gymnasium.make_vec(..., vector_kwargs={"context": "forkserver"})`` (no global change at all).
"""
from __future__ import annotations

import os
import warnings

FORK_SAFE_LAYER = "workqueue"


def ensure_fork_safe_numba() -> str:
    """Opt in: select numba's fork-safe ``workqueue`` threading layer for this process, if still possible.

    Not called by ``import cellenv``.  Returns one of ``"selected"``, ``"user-choice"`` (a layer was
    already chosen through ``NUMBA_THREADING_LAYER`` or ``numba.config``), ``"opted-out"``
    (``CELLENV_KEEP_NUMBA_THREADING=1``) or ``"already-running"`` (numba's thread pool has started:
    too late; a warning names the alternative if it runs OpenMP).
    """
    if os.environ.get("CELLENV_KEEP_NUMBA_THREADING", "") not in ("", "0"):
        return "opted-out"
    if os.environ.get("NUMBA_THREADING_LAYER"):
        return "user-choice"
    import numba
    from numba.np.ufunc import parallel

    if str(numba.config.THREADING_LAYER).lower() not in ("default", FORK_SAFE_LAYER):
        return "user-choice"
    if parallel._is_initialized:
        try:
            layer = numba.threading_layer()
        except ValueError:
            layer = "unknown"
        if layer == "omp":
            warnings.warn("numba's OpenMP thread pool has already started; fork-based AsyncVectorEnv workers "
                          "that run parallel numba kernels may die. Call ensure_fork_safe_numba() before the "
                          "first parallel kernel, set NUMBA_THREADING_LAYER=workqueue, or pass "
                          "vector_kwargs={'context': 'forkserver'} to gymnasium.make_vec.", RuntimeWarning,
                          stacklevel=2)
        return "already-running"
    # the environment variable also reaches spawned workers and survives numba's config reloads
    os.environ["NUMBA_THREADING_LAYER"] = FORK_SAFE_LAYER
    numba.config.THREADING_LAYER = FORK_SAFE_LAYER
    return "selected"
