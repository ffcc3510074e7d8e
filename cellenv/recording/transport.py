"""How frames reach the background writer: a child process (default) or a thread.

Both are bounded: the process transport through the pipe (plus the child's queue of
``queue_size`` frames), the thread transport through a ``queue.Queue(queue_size)``.  When
the writer falls behind, :meth:`send` blocks: the simulation waits, no frame is dropped.

The process transport keeps the encoding (protobuf building, compression, rerun's logging)
entirely off the simulation's interpreter: a writer thread in the same process would compete
for the GIL with the solver's numba kernels.  One child serves several recordings in turn
(the env wrapper opens one per episode).
"""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import weakref

from .errors import RecordingError
from .worker import HEADER

_F_SETPIPE_SZ = 1031
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _enlarge_pipe(fd: int, size: int = 4 << 20) -> None:
    try:
        import fcntl
        try:
            limit = int(open("/proc/sys/fs/pipe-max-size").read())
        except OSError:
            limit = 1 << 20
        fcntl.fcntl(fd, _F_SETPIPE_SZ, min(size, limit))
    except (OSError, ImportError, ValueError):
        pass


def child_command(module: str, *args: str) -> list[str]:
    """``python -P -c 'import MODULE; MODULE.main()' ARGS``: a child interpreter whose import path
    does not start with the working directory (``-P``), so that a ``cellenv/`` (or ``rerun_cli/``)
    folder there is never imported; the package is found through :func:`child_env`'s PYTHONPATH."""
    code = f"import sys; from {module} import main; sys.exit(main())"
    return [sys.executable, "-P", "-c", code, *args]


def child_env(extra: dict | None = None) -> dict:
    """The environment of a child process: the parent's, with this package's folder first on
    PYTHONPATH, the parent's other PYTHONPATH entries kept (made absolute; empty entries, which
    mean the working directory, dropped) and one BLAS thread unless set."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
        env.setdefault(var, "1")
    pkg_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    entries = [pkg_root] + [os.path.abspath(e) for e in env.get("PYTHONPATH", "").split(os.pathsep) if e]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(entries))
    env.pop("PYTHONSTARTUP", None)
    env.update(extra or {})
    return env


class ProcessTransport:
    """A ``python -P -c 'from cellenv.recording.worker import main ...'`` child connected by two
    pipes, in a process group of its own: a signal to the caller's group (Ctrl-C, ``timeout``,
    ``kill -- -PGID``, a batch scheduler) never reaches it; it drains and finishes the files when
    the caller closes the recording or exits (end of file on the data pipe)."""

    def __init__(self, queue_size: int = 64, start_timeout: float = 60.0):
        data_r, self._data_w = os.pipe()
        status_r, status_w = os.pipe()
        _enlarge_pipe(self._data_w)
        # SIGINT/SIGTERM blocked while the child forks: one sent to the caller's group before the child
        # has its own group stays pending in it (blocked) and is dropped when the worker ignores both
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            self.proc = subprocess.Popen(
                child_command("cellenv.recording.worker", "--data-fd", str(data_r),
                              "--status-fd", str(status_w), "--queue-size", str(int(queue_size))),
                pass_fds=(data_r, status_w), stdin=subprocess.DEVNULL, close_fds=True,
                # rerun's own log lines (e.g. a full disk) would repeat what the status pipe reports
                env=child_env({"RUST_LOG": os.environ.get("RUST_LOG", "off")}),
                process_group=0)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            os.close(data_r)
            os.close(status_w)
        self._status = os.fdopen(status_r, "r")
        self._cond = threading.Condition()
        self._events: list[dict] = []
        self.error: str | None = None
        self.flushed_frames = 0
        self._requests = 0
        self._reader = threading.Thread(target=self._read_status, name="cellenv-recorder-status", daemon=True)
        self._reader.start()
        self._closed = False
        self._finalizer = weakref.finalize(self, ProcessTransport._shutdown, self._data_w, self.proc)

    # status from the child ------------------------------------------------------------------
    def _read_status(self):
        for line in self._status:
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                continue
            with self._cond:
                if ev.get("event") == "flushed":
                    self.flushed_frames = ev.get("frames", 0)
                    if ev.get("request") is None:       # a periodic flush: nobody waits for it
                        continue
                elif ev.get("event") == "error":
                    self.error = ev.get("message", "unknown error")
                self._events.append(ev)
                self._cond.notify_all()
        with self._cond:
            self._events.append({"event": "exited"})
            self._cond.notify_all()

    def _wait_for(self, name: str, timeout: float | None, request=None) -> dict:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                for i, ev in enumerate(self._events):
                    if ev["event"] in ("error", "exited") or (ev["event"] == name and ev.get("request") == request):
                        del self._events[:i + 1]
                        if ev["event"] != name:
                            raise self._failure()
                        return ev
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise RecordingError(f"the recording writer did not answer {name!r} within {timeout:g} s")
                self._cond.wait(left)

    def _failure(self) -> RecordingError:
        if self.error:
            return RecordingError(f"the recording writer failed: {self.error}")
        rc = self.proc.poll()
        return RecordingError(f"the recording writer process exited (status {rc})")

    # sending --------------------------------------------------------------------------------
    def _send(self, kind: bytes, parts) -> None:
        if self._closed:
            raise RecordingError("the recorder is closed")
        n = sum(len(p) for p in parts)
        bufs = [HEADER.pack(kind, n), *parts]
        try:
            while bufs:
                written = os.writev(self._data_w, bufs)
                while bufs and written >= len(bufs[0]):
                    written -= len(bufs[0])
                    bufs.pop(0)
                if bufs and written:
                    bufs[0] = memoryview(bufs[0])[written:]
        except (BrokenPipeError, OSError):
            self._reader.join(timeout=5.0)
            raise self._failure() from None
        if self.error:
            raise self._failure()

    def open(self, config: dict) -> dict:
        self._send(b"OPEN", [json.dumps(config).encode()])
        return self._wait_for("opened", 120.0)

    def send(self, parts) -> None:
        self._send(b"FRAM", parts)

    def flush(self, wait: bool = True, timeout: float | None = 120.0) -> int:
        self._requests += 1
        self._send(b"FLSH", [json.dumps({"request": self._requests if wait else None}).encode()])
        if wait:
            self._wait_for("flushed", timeout, request=self._requests)
        return self.flushed_frames

    def close_recording(self, summary: dict, timeout: float | None = None) -> dict:
        self._send(b"CLOS", [json.dumps(summary, default=str).encode()])
        return self._wait_for("closed", timeout)

    def shutdown(self, timeout: float = 60.0) -> None:
        if self._closed:
            return
        self._closed = True
        self._finalizer.detach()
        try:
            os.close(self._data_w)
        except OSError:
            pass
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5.0)

    @staticmethod
    def _shutdown(fd, proc):           # garbage-collected or interpreter exit without close
        try:
            os.close(fd)
        except OSError:
            pass
        try:
            proc.wait(60)
        except Exception:
            proc.kill()


class ThreadTransport:
    """The same protocol served by a thread of this process (no child process)."""

    def __init__(self, queue_size: int = 64):
        self._q: queue.Queue = queue.Queue(maxsize=max(int(queue_size), 1))
        self._replies: queue.Queue = queue.Queue()
        self.error: str | None = None
        self.flushed_frames = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="cellenv-recorder", daemon=True)
        self._thread.start()

    def _run(self):
        from .writer import FrameWriter
        writer = None
        try:
            while True:
                timeout = None
                if writer is not None and writer.frames > writer.flushed_frames:
                    timeout = max(writer.flush_interval - (time.monotonic() - writer.last_flush), 0.0)
                try:
                    kind, payload = self._q.get(timeout=timeout)
                except queue.Empty:
                    writer.flush()
                    self.flushed_frames = writer.flushed_frames
                    continue
                if kind == b"FRAM":
                    writer.write(payload)
                    if writer.flush_due():
                        writer.flush()
                        self.flushed_frames = writer.flushed_frames
                elif kind == b"OPEN":
                    writer = FrameWriter(payload)
                    self._replies.put({"event": "opened", "files": [str(s.path) for s in writer.sinks]})
                elif kind == b"FLSH":
                    if writer is not None:
                        writer.flush()
                        self.flushed_frames = writer.flushed_frames
                    if payload:
                        self._replies.put({"event": "flushed", "frames": self.flushed_frames})
                elif kind == b"CLOS":
                    result = writer.close(payload) if writer is not None else {"frames": 0, "files": []}
                    writer = None
                    self._replies.put({"event": "closed", **result})
                elif kind == b"QUIT":
                    return
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"
            self._replies.put({"event": "error", "message": self.error})
            if writer is not None:
                try:
                    writer.close({"ended": f"writer error: {e}"})
                except Exception:
                    pass
            while True:                    # keep draining so that a blocked producer wakes up
                try:
                    kind, _ = self._q.get(timeout=0.1)
                    if kind == b"QUIT":
                        return
                except queue.Empty:
                    if self._closed:
                        return

    def _put(self, item):
        if self._closed:
            raise RecordingError("the recorder is closed")
        if self.error:
            raise RecordingError(f"the recording writer failed: {self.error}")
        self._q.put(item)

    def _reply(self, name, timeout=None) -> dict:
        try:
            ev = self._replies.get(timeout=timeout)
        except queue.Empty:
            raise RecordingError(f"the recording writer did not answer {name!r} within {timeout:g} s")
        if ev["event"] != name:
            raise RecordingError(f"the recording writer failed: {ev.get('message', ev)}")
        return ev

    def open(self, config: dict) -> dict:
        self._put((b"OPEN", json.loads(json.dumps(config))))
        return self._reply("opened", 120.0)

    def send(self, parts) -> None:
        self._put((b"FRAM", b"".join(parts)))

    def flush(self, wait: bool = True, timeout: float | None = 120.0) -> int:
        self._put((b"FLSH", wait))
        if wait:
            self._reply("flushed", timeout)
        return self.flushed_frames

    def close_recording(self, summary: dict, timeout: float | None = None) -> dict:
        self._put((b"CLOS", json.loads(json.dumps(summary, default=str))))
        return self._reply("closed", timeout)

    def shutdown(self, timeout: float = 60.0) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put((b"QUIT", None))
        self._thread.join(timeout)


def make_transport(backend: str, queue_size: int):
    if backend == "process":
        return ProcessTransport(queue_size)
    if backend == "thread":
        return ThreadTransport(queue_size)
    raise ValueError(f"recorder backend {backend!r} is invalid: allowed are 'process', 'thread'")
