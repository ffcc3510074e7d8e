"""Numba's on-disk cache of the solver kernels: the one-line cold-cache message, and whether the cache
holds what the default code paths use.

Every solver kernel is ``@njit(cache=True)``: numba looks each one up in its cache (next to the
sources, ``solver/**/__pycache__/*.nbi, *.nbc``, or under ``NUMBA_CACHE_DIR``) the first time a
process calls it, and compiles it only on a miss.  :func:`announce_if_cold` listens to numba's
``numba:compile`` event, which fires on such a miss only, so its message appears exactly when a kernel
the running code needs is not cached — never after ``python -m cellenv.warmup`` has built the cache
(:mod:`cellenv.warmup`).  The envs call it when they are made and ``cellenv run`` before it starts.
This module is imported by the package; :mod:`cellenv.warmup` is only run (``python -m``), so that
running it does not find itself already imported.
"""
from __future__ import annotations

import os
import sys
import threading

MESSAGE = ("cellenv: numba is compiling solver kernels that are not in its cache yet (a cold start takes "
           "about 1-2 min on one core; they are cached for later runs; `python -m cellenv.warmup` builds "
           "the cache ahead)")
_PACKAGES = ("solver.", "cellenv.")
_lock = threading.Lock()
_state = {"listener": None, "announced": False, "stream": None}


def _is_ours(dispatcher) -> bool:
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module.startswith(_PACKAGES) or module in ("solver", "cellenv")


def _listener_class():
    from numba.core import event

    class _ColdCacheListener(event.Listener):
        """Prints :data:`MESSAGE` once, when the first of our kernels misses the cache; records the
        kernels compiled while it listens (:func:`compiled_kernels`)."""

        def __init__(self):
            self.compiled = []

        def on_start(self, ev):
            disp = (ev.data or {}).get("dispatcher")
            if disp is None or not _is_ours(disp):
                return
            self.compiled.append(disp)
            with _lock:
                if _state["announced"]:
                    return
                _state["announced"] = True
                stream = _state["stream"] or sys.stderr
            print(MESSAGE, file=stream, flush=True)

        def on_end(self, ev):
            pass

    return _ColdCacheListener


def announce_if_cold(stream=None) -> bool:
    """Print one line to ``stream`` (default stderr) as soon as numba starts compiling a solver kernel
    that its cache lacks, once per process; nothing when every kernel the process calls is cached.

    Returns True when this call started listening (the first call of a process), False after that or
    where this numba has no compile events (then nothing is printed)."""
    with _lock:
        if stream is not None:
            _state["stream"] = stream
        if _state["listener"] is not None:
            return False
        try:
            from numba.core import event
            listener = _listener_class()()
            event.register("numba:compile", listener)
        except (ImportError, AttributeError):          # a numba without the event API: stay silent
            _state["listener"] = False
            return False
        _state["listener"] = listener
        return True


def compiled_kernels() -> list:
    """The solver/cellenv kernels compiled (cache misses) in this process since :func:`announce_if_cold`
    first ran."""
    listener = _state["listener"]
    return list(listener.compiled) if listener else []


def kernel_is_cached(dispatcher) -> bool | None:
    """True if numba's cache holds an index for this kernel (None: this numba's cache layout is unknown)."""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:
        return None


def _representative_kernels():
    """Top-level kernels that every run and env step calls (the geometry passes), when present."""
    from solver.mesh import geometry
    return [k for k in (getattr(geometry, n, None) for n in ("face_pass", "dihedral_pass")) if k is not None]


def cache_is_cold() -> bool | None:
    """True if a kernel that every simulation step calls has no cache entry on disk (None: cannot tell).

    A quick look before anything runs; the message of :func:`announce_if_cold` is exact (it reacts to
    numba's own cache misses)."""
    kernels = _representative_kernels()
    cached = [kernel_is_cached(k) for k in kernels]
    if not kernels or any(c is None for c in cached):
        return None
    return not all(cached)
