"""Read a ``.rrd`` file in a child process, so that rerun's reader cannot take the caller down.

rerun's reader is native code: on some corrupt files it panics and aborts the whole process
(SIGABRT, not an exception).  :func:`read_rrd` therefore parses the file in a child process
(forked by a small server process that has rerun imported, a few ms a file after the first; the
caller's main module is never re-imported), which writes the rows it found to a temporary file
(a JSON header and raw numeric arrays; nothing is pickled).  A child that crashes, hangs past ``timeout`` or raises becomes a
:class:`~.errors.RecordingFormatError` naming the file.

A torn file (its writer killed mid-message) fails rerun's reader; with ``recover=True`` the
complete messages before the tear are copied to a temporary file and read from there
(:func:`complete_prefix`: the stream header, then ``kind`` (u64) + ``length`` (u64) + payload per
message, up to the end-of-stream message).
"""
from __future__ import annotations

import atexit
import json
import os
import signal
import struct
import tempfile
import warnings
from pathlib import Path

import numpy as np

from .errors import RecordingFormatError

#: the rerun stream header: "RRF2", 4 version bytes, 4 option bytes
STREAM_HEADER = 12
#: message kinds of the rerun stream (0 ends the stream; the footer follows)
END_OF_STREAM = 0
_LOCK = __import__("threading").Lock()


def complete_prefix(path) -> int:
    """Byte length of the leading complete messages of the rerun stream in ``path``."""
    size = os.path.getsize(path)
    off = STREAM_HEADER
    with open(path, "rb") as f:
        f.seek(off)
        while off + 16 <= size:
            kind, length = struct.unpack("<QQ", f.read(16))
            if kind == END_OF_STREAM or off + 16 + length > size:
                break
            off += 16 + length
            f.seek(off)
    return off


def _list_rows(col, width):
    """A pyarrow list column as a list of numpy arrays (None for null rows)."""
    offsets = col.offsets.to_numpy()
    child = col.values
    if width:
        child = child.flatten()
    vals = child.to_numpy(zero_copy_only=False)
    w = width or 1
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    out = []
    for i in range(len(col)):
        if not valid[i]:
            out.append(None)
            continue
        a = vals[offsets[i] * w:offsets[i + 1] * w]
        out.append(a.reshape(-1, width) if width else a)
    return out


def _rows(path: str):
    """(metadata text or None, its checksum or None, {frame: {name: array, "step", "time_ns"}}, legacy)
    of an .rrd file."""
    from rerun.chunk import RrdReader
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        store = RrdReader(path).stream().collect()
        chunks = list(store.stream())
    legacy = any("legacy" in str(w.message).lower() or "footer" in str(w.message).lower() for w in caught)
    rows: dict[int, dict] = {}
    meta_text = meta_checksum = None
    for ch in chunks:
        rb = ch.to_record_batch()
        names = rb.schema.names
        ent = ch.entity_path
        if ent == "/cellenv/metadata" and "TextDocument:text" in names:
            texts = rb.column("TextDocument:text").to_pylist()
            sums = rb.column("checksum").to_pylist() if "checksum" in names else [None] * len(texts)
            for v, c in zip(texts, sums):
                if v:
                    meta_text, meta_checksum = v[0], (c[0] if c else None)
            continue
        if ch.is_static or "frame" not in names:
            continue
        frames = rb.column("frame").to_numpy(zero_copy_only=False)
        steps = rb.column("step").to_numpy(zero_copy_only=False) if "step" in names else None
        times = (rb.column("sim_time").cast("int64").to_numpy(zero_copy_only=False)
                 if "sim_time" in names else None)

        def put(key, values):
            for i, v in enumerate(values):
                if v is None:
                    continue
                r = rows.setdefault(int(frames[i]), {})
                r[key] = np.array(v)
                if steps is not None:
                    r["step"] = int(steps[i])
                if times is not None:
                    r["time_ns"] = int(times[i])
        if ent == "/world/cell":
            for col, key, width in (("Mesh3D:vertex_positions", "vertices", 3),
                                    ("Mesh3D:triangle_indices", "faces", 3), ("tension", "tension", None),
                                    ("regulator", "regulator", None),
                                    ("checksum", "checksum", None), ("faces_checksum", "faces_checksum", None)):
                if col in names:
                    put(key, _list_rows(rb.column(col), width))
        elif ent.startswith("/world/cells/") and ent[len("/world/cells/"):].isdigit():
            c = "c" + ent[len("/world/cells/"):] + ":"
            for col, key, width in (("Mesh3D:vertex_positions", "vertices", 3),
                                    ("Mesh3D:triangle_indices", "faces", 3), ("tension", "tension", None),
                                    ("checksum", "checksum", None), ("faces_checksum", "faces_checksum", None)):
                if col in names:
                    put(c + key, _list_rows(rb.column(col), width))
        elif ent == "/world/walls" and "walls_json" in names:
            put("walls_json", _list_rows(rb.column("walls_json"), None))
        elif ent == "/world/flow" and "flow" in names:
            put("flow", _list_rows(rb.column("flow"), None))
        elif ent == "/world/centroid" and "Points3D:positions" in names:
            put("centroid", _list_rows(rb.column("Points3D:positions"), 3))
        elif ent.startswith("/metrics/") and "Scalars:scalars" in names:
            put("m:" + ent[len("/metrics/"):], _list_rows(rb.column("Scalars:scalars"), None))
        elif ent.startswith("/walls/") and "Scalars:scalars" in names:
            put("w:" + ent[1:], _list_rows(rb.column("Scalars:scalars"), None))
        elif ent == "/action" and "Scalars:scalars" in names:
            put("action", _list_rows(rb.column("Scalars:scalars"), None))
    return meta_text, meta_checksum, rows, legacy


def _rewrite(path: str, dst: str) -> dict:
    """Write the recording in ``path`` to ``dst`` with a footer (what ``rerun rrd verify`` wants)."""
    import uuid

    from rerun.chunk import RrdReader
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        store = reader.stream().collect()
        recs = reader.recordings()
    app, rid = "cellenv", None
    if recs:
        app = getattr(recs[0], "application_id", None) or app
        rid = getattr(recs[0], "recording_id", None)
    chunks = sum(1 for _ in store.stream())
    store.write_rrd(dst, application_id=str(app), recording_id=str(rid or uuid.uuid4()))
    return {"chunks": chunks}


def _salvaged(path: str, d: str):
    """A copy of the complete messages of ``path`` in folder ``d``, and its length."""
    cut = complete_prefix(path)
    part = os.path.join(d, "prefix.rrd")
    with open(path, "rb") as fi, open(part, "wb") as fo:
        fo.write(fi.read(cut))
    return part, cut


#: the numeric dtypes the child may hand back (nothing else is ever decoded)
_DTYPES = ("<f4", "<f8", "<i4", "<i8", "<u4", "<u8", "|u1", "|i1", "<i2", "<u2")


def _dump(path: str, head: dict, arrays: dict) -> None:
    """``head`` (JSON) and numeric ``arrays`` as one file: 8-byte header length, header, raw data."""
    table, blobs, offset = [], [], 0
    for key, a in arrays.items():
        a = np.ascontiguousarray(a)
        a = a.astype(a.dtype.newbyteorder("<")) if a.dtype.byteorder == ">" else a
        if a.dtype.str not in _DTYPES:
            raise ValueError(f"{key} has dtype {a.dtype}, which no cellenv recording stores")
        table.append({"key": key, "dtype": a.dtype.str, "shape": list(a.shape), "offset": offset})
        blobs.append(a.tobytes())
        offset += a.nbytes
    text = json.dumps({"head": head, "arrays": table}).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)


def _undump(path: str):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        doc = json.loads(f.read(n))
        data = f.read()
    arrays = {}
    for t in doc["arrays"]:
        if t["dtype"] not in _DTYPES:
            raise ValueError(f"unexpected dtype {t['dtype']!r} from the reader process")
        dt = np.dtype(t["dtype"])
        count = int(np.prod(t["shape"], dtype=np.int64))
        arrays[t["key"]] = np.frombuffer(data, dtype=dt, count=count, offset=t["offset"]).reshape(t["shape"]).copy()
    return doc["head"], arrays


def _child(path: str, out: str, recover: bool, rewrite: str | None = None) -> None:
    """Runs in the child: parse ``path`` and write what it holds to ``out`` (.npz), or the error
    to ``out + '.error'``; with ``rewrite``, write the recording to that file instead."""
    try:
        cut = None
        if rewrite is not None:
            with tempfile.TemporaryDirectory() as d:
                try:
                    res = _rewrite(path, rewrite)
                except Exception:
                    if not recover:
                        raise
                    part, cut = _salvaged(path, d)
                    res = _rewrite(part, rewrite)
            _dump(out, {"rewrite": res, "salvaged_at": cut}, {})
            return
        try:
            meta_text, meta_checksum, rows, legacy = _rows(path)
        except Exception:
            if not recover:
                raise
            with tempfile.TemporaryDirectory() as d:
                part, cut = _salvaged(path, d)
                meta_text, meta_checksum, rows, legacy = _rows(part)
        arrays, index = {}, {}
        for k, r in rows.items():
            index[str(k)] = {n: v for n, v in r.items() if n in ("step", "time_ns")}
            for n, v in r.items():
                if n not in ("step", "time_ns"):
                    arrays[f"{k}|{n}"] = v
        head = {"meta_text": meta_text, "meta_checksum": meta_checksum, "legacy": legacy, "rows": index,
                "salvaged_at": cut}
        _dump(out, head, arrays)
    except BaseException as e:           # noqa: BLE001 - reported to the parent, which raises
        with open(out + ".error", "w") as f:
            f.write(f"{type(e).__name__}: {e}")
        os._exit(3)


class _Server:
    """A long-lived ``cellenv.recording.rrd_reader --serve`` process with rerun imported (started
    with the working directory off its import path, :func:`.transport.child_command`);
    it forks one child per file (cheap), so that no file is read in the caller's process and the
    caller's main module is never re-imported (as multiprocessing's spawn/forkserver would)."""

    def __init__(self):
        import subprocess
        import sys
        from .transport import child_command, child_env
        env = child_env({"RUST_BACKTRACE": "0", "RUST_LOG": "off"})
        self.proc = subprocess.Popen(child_command("cellenv.recording.rrd_reader", "--serve"),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                     start_new_session=True)

        self.owner = os.getpid()

    def alive(self) -> bool:
        # a forked copy of the caller must not share the parent's pipes: it starts its own server
        return self.owner == os.getpid() and self.proc.poll() is None

    def request(self, path: str, out: str, recover: bool, timeout: float, rewrite=None) -> dict:
        import select
        self.proc.stdin.write((json.dumps({"path": path, "out": out, "recover": recover, "rewrite": rewrite,
                                           "timeout": timeout}) + "\n").encode())
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout + 60.0)
        line = self.proc.stdout.readline() if ready else b""
        if not line:
            self.close()
            return {"status": "server"}
        return json.loads(line)

    def close(self):
        if self.owner == os.getpid():
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            for pipe in (self.proc.stdin, self.proc.stdout):
                try:
                    pipe.close()
                except OSError:
                    pass

    def shutdown(self):
        """End the server at exit: EOF on its stdin, then a kill if it does not go within 2 s."""
        if self.owner != os.getpid():
            return
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=2.0)
        except Exception:               # noqa: BLE001 - interpreter shutdown: never raise here
            pass
        self.close()


_SERVER = None


def _serve() -> None:
    """The server loop: one JSON request a line on stdin, one JSON reply a line on stdout."""
    import sys
    import time
    import rerun.chunk  # noqa: F401  (imported once, before any fork)
    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            quiet = os.open(os.devnull, os.O_WRONLY)      # a panic's backtrace is not the caller's output
            os.dup2(quiet, 2)
            _child(req["path"], req["out"], req["recover"], req.get("rewrite"))
            os._exit(0)
        deadline = time.monotonic() + req["timeout"]
        status = None
        while status is None:
            done, code = os.waitpid(pid, os.WNOHANG)
            if done:
                if os.WIFSIGNALED(code):
                    status = {"status": "signal", "signal": os.WTERMSIG(code)}
                else:
                    status = {"status": "exit", "code": os.WEXITSTATUS(code)}
            elif time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                status = {"status": "timeout"}
            else:
                time.sleep(0.002)
        sys.stdout.write(json.dumps(status) + "\n")
        sys.stdout.flush()


def read_rrd(path, *, recover: bool = False, timeout: float = 120.0, rewrite=None):
    """``((metadata text or None, its checksum or None), rows, legacy, salvaged_at)`` of the ``.rrd``
    file ``path``, read in a child process.  ``rows`` maps frame index → {name: array, "step": int, "time_ns": int}.
    With ``rewrite`` (a path), the child writes the recording there with a footer instead, and
    the result is ``{"chunks": n, "salvaged_at": offset or None}``."""
    global _SERVER
    p = Path(path)
    with _LOCK, tempfile.TemporaryDirectory(prefix="cellenv-rrd-") as d:
        out = os.path.join(d, "rows.npz")
        if _SERVER is None or not _SERVER.alive():
            _SERVER = _Server()
            atexit.register(_SERVER.shutdown)
        reply = _SERVER.request(str(p.resolve()), out, bool(recover), float(timeout),
                                None if rewrite is None else str(Path(rewrite).resolve()))
        if reply["status"] == "timeout":
            raise RecordingFormatError(p, f"rerun's reader did not finish within {timeout:g} s: the file is "
                                          f"corrupt or far larger than a cellenv recording")
        if reply["status"] == "server":
            raise RecordingFormatError(p, "could not be read: the reader process stopped answering")
        if reply["status"] == "signal" or reply.get("code") != 0:
            if os.path.exists(out + ".error"):
                with open(out + ".error") as f:
                    why = f.read()
                hint = "" if recover else "; if a killed writer left it torn, try recover=True (--recover)"
                raise RecordingFormatError(p, f"is not a readable rerun recording ({why}){hint}")
            what = (f"signal {signal.Signals(reply['signal']).name}" if reply["status"] == "signal"
                    else f"exit status {reply.get('code')}")
            raise RecordingFormatError(p, f"is corrupt: rerun's reader crashed on it ({what}; read in a child "
                                          f"process, so only that process died)")
        try:
            head, arrays = _undump(out)
        except (ValueError, KeyError, TypeError, struct.error, json.JSONDecodeError) as e:
            raise RecordingFormatError(p, f"is not a readable cellenv recording ({e})") from None
        if rewrite is not None:
            return {**head["rewrite"], "salvaged_at": head["salvaged_at"]}
        rows = {int(k): dict(v) for k, v in head["rows"].items()}
        for key, a in arrays.items():
            k, _, name = key.partition("|")
            rows.setdefault(int(k), {})[name] = a
    return (head["meta_text"], head["meta_checksum"]), rows, head["legacy"], head["salvaged_at"]


def main(argv=None) -> int:
    """``--serve``: the server loop (the parent starts it with :func:`.transport.child_command`)."""
    import sys
    if (sys.argv[1:] if argv is None else list(argv)) != ["--serve"]:
        print("usage: cellenv.recording.rrd_reader --serve", file=sys.stderr)
        return 2
    _serve()
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
