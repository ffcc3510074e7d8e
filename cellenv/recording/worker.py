"""The background writer process (``cellenv.recording.worker.main``, started by
:class:`~.transport.ProcessTransport` with ``--data-fd R --status-fd W``).

It reads records from the data pipe, writes them through a :class:`~.writer.FrameWriter`
and reports on the status pipe, one JSON object per line.  A record is an 12-byte header
``<4sQ`` (kind, payload length) and the payload:

* ``OPEN``  JSON configuration of a recording (paths, metadata, options);
* ``FRAM``  one ``cellenv.RawState`` message;
* ``FLSH``  flush the files now (JSON ``{"request": id}``, echoed in the reply);
* ``CLOS``  JSON summary; finish the files (footer, indexes) and report ``closed``.

End of file on the data pipe (the producer exited or was killed) closes an open recording
properly, so a killed simulation still leaves complete files.  Nothing is unpickled: the
only inputs are JSON and protobuf bytes.  The child runs in a process group of its own and
ignores SIGINT and SIGTERM besides (a signal meant for the run reaches the producer, which
decides when to stop and then closes the recording: the writer drains its queue first).
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import select
import signal
import struct
import sys
import time
import traceback

HEADER = struct.Struct("<4sQ")
MAX_RECORD = 1 << 31


class _Reader:
    """Buffered, non-blocking record reader over a pipe."""

    def __init__(self, fd: int):
        self.fd = fd
        self.buf = bytearray()
        self.eof = False
        os.set_blocking(fd, False)

    def fill(self, timeout: float | None) -> None:
        """Read what is available; wait up to ``timeout`` seconds (None: forever) if nothing is."""
        if self.eof:
            return
        r, _, _ = select.select([self.fd], [], [], timeout)
        if not r:
            return
        while True:
            try:
                chunk = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                return
            if not chunk:
                self.eof = True
                return
            self.buf += chunk
            if len(chunk) < 1 << 20:
                return

    def records(self, limit: int):
        """Complete records in the buffer, at most ``limit``."""
        out, pos, buf = [], 0, self.buf
        while len(out) < limit and len(buf) - pos >= HEADER.size:
            kind, n = HEADER.unpack_from(buf, pos)
            if n > MAX_RECORD:
                raise ValueError(f"record of {n} bytes exceeds the limit")
            if len(buf) - pos - HEADER.size < n:
                break
            start = pos + HEADER.size
            out.append((bytes(kind), bytes(buf[start:start + n])))
            pos = start + n
        if pos:
            del buf[:pos]
        return out


def serve(data_fd: int, status_fd: int, queue_size: int = 64) -> int:
    from .writer import FrameWriter
    status = os.fdopen(status_fd, "w", buffering=1)

    def report(**kw):
        try:
            status.write(json.dumps(kw) + "\n")
        except (BrokenPipeError, OSError):
            pass

    reader = _Reader(data_fd)
    pending = collections.deque()
    writer = None
    try:
        while True:
            if not pending:
                timeout = None
                if writer is not None and writer.frames > writer.flushed_frames:
                    timeout = max(writer.flush_interval - (time.monotonic() - writer.last_flush), 0.0)
                reader.fill(timeout)
                pending.extend(reader.records(queue_size))
                if not pending:
                    if reader.eof:
                        break
                    if writer is not None and writer.flush_due():
                        writer.flush()
                        report(event="flushed", frames=writer.flushed_frames)
                    continue
            kind, payload = pending.popleft()
            if kind == b"FRAM":
                if writer is None:
                    raise RuntimeError("frame received before OPEN")
                writer.write(payload)
                if writer.flush_due():
                    writer.flush()
                    report(event="flushed", frames=writer.flushed_frames)
            elif kind == b"OPEN":
                if writer is not None:
                    raise RuntimeError("OPEN while a recording is open")
                writer = FrameWriter(json.loads(payload))
                report(event="opened", files=[str(s.path) for s in writer.sinks])
            elif kind == b"FLSH":
                if writer is not None:
                    writer.flush()
                report(event="flushed", frames=writer.flushed_frames if writer else 0,
                       request=json.loads(payload).get("request") if payload else None)
            elif kind == b"CLOS":
                result = writer.close(json.loads(payload)) if writer is not None else {"frames": 0, "files": []}
                writer = None
                report(event="closed", **result)
            else:
                raise ValueError(f"unknown record kind {kind!r}")
            if len(pending) < queue_size // 2 and not reader.eof:
                reader.fill(0)
                pending.extend(reader.records(queue_size - len(pending)))
        if writer is not None:
            result = writer.close({"ended": "the producer exited without closing the recording"})
            report(event="closed", **result)
        return 0
    except Exception as e:
        report(event="error", message=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
        if writer is not None:
            try:
                writer.close({"ended": f"writer error: {e}"})
            except Exception:
                pass
        return 1


def main(argv=None) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)          # also drops one left pending while the parent forked us
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    p = argparse.ArgumentParser(prog="cellenv.recording.worker")
    p.add_argument("--data-fd", type=int, required=True)
    p.add_argument("--status-fd", type=int, required=True)
    p.add_argument("--queue-size", type=int, default=64)
    a = p.parse_args(argv)
    return serve(a.data_fd, a.status_fd, a.queue_size)


if __name__ == "__main__":
    sys.exit(main())
