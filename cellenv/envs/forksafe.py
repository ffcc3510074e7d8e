"""Make fork-based ``AsyncVectorEnv`` workers safe next to numba (docs/theory/numerics.md §7).

If a numba ``parallel=True`` kernel has run in a process under numba's default OpenMP layer
(GNU libgomp), a child created by ``fork()`` that runs a parallel kernel dies with
``Terminating: fork() called from a process already using GNU OpenMP, this is unsafe.`` and the
parent of an ``AsyncVectorEnv`` sees ``EOFError``.  Linux defaults to ``fork`` for
``gymnasium.make_vec(..., vectorization_mode="async")``, so importing :mod:`cellenv` selects
numba's fork-safe ``workqueue`` threading layer, unless

* the user chose a layer (``NUMBA_THREADING_LAYER`` set, or ``numba.config.THREADING_LAYER``
  changed from ``"default"``), or
* ``CELLENV_KEEP_NUMBA_THREADING=1`` is set (opt out), or
* numba's thread pool has already started (too late to change; a warning explains the
  alternative: ``vector_kwargs={"context": "forkserver"}``).

On 2 cores the layers do not differ in speed for this project (``parallel=True`` did not pay,
docs/architecture.md §5), so the change costs nothing.
"""
from __future__ import annotations

import os
import warnings

FORK_SAFE_LAYER = "workqueue"


def ensure_fork_safe_numba() -> str:
    """Select a fork-safe numba threading layer if that is still possible; return what was done.

    Returns one of ``"selected"``, ``"user-choice"``, ``"opted-out"``, ``"already-running"``.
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
            warnings.warn("numba's OpenMP thread pool was started before cellenv was imported; fork-based "
                          "AsyncVectorEnv workers that run parallel numba kernels may die. Import cellenv "
                          "first, set NUMBA_THREADING_LAYER=workqueue, or pass "
                          "vector_kwargs={'context': 'forkserver'} to gymnasium.make_vec.", RuntimeWarning,
                          stacklevel=3)
        return "already-running"
    # the environment variable also reaches spawned workers and survives numba's config reloads
    os.environ["NUMBA_THREADING_LAYER"] = FORK_SAFE_LAYER
    numba.config.THREADING_LAYER = FORK_SAFE_LAYER
    return "selected"
