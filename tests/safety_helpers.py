"""Helpers of the data-safety tests: rewriting an MCAP recording as an attacker would, crafting
checkpoint and MCAP bombs, running ``cellenv`` in its own process group, mounting a small tmpfs."""
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

import cellenv

#: the tree of the cellenv under test (PYTHONPATH): child processes run the same code
ROOT = Path(cellenv.__file__).resolve().parents[1]


def rewrite_mcap(src, dst, *, metadata=None, state=None):
    """Copy the MCAP file ``src`` to ``dst`` with mcap's own Writer, changing only the ``cellenv``
    metadata record (``metadata(dict) -> dict`` of its decoded JSON values) and/or each raw-state
    message (``state(Frame) -> Frame``)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from cellenv.recording import rawstate
    from cellenv.recording.mcap_sink import STATE_TOPIC
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        summary = r.get_summary()
        w = Writer(fo)
        w.start(profile="", library="attacker")
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                               c.metadata) for cid, c in summary.channels.items()}
        for m in r.iter_metadata():
            values = dict(m.metadata)
            if m.name == "cellenv" and metadata is not None:
                decoded = {k: json.loads(v) if v[:1] in "{[" or v in ("true", "false", "null") else v
                           for k, v in values.items()}
                decoded = metadata(decoded)
                values = {k: v if isinstance(v, str) else json.dumps(v) for k, v in decoded.items()}
            w.add_metadata(m.name, values)
        for _, ch, msg in r.iter_messages(log_time_order=False):
            data = msg.data
            if state is not None and ch.topic == STATE_TOPIC:
                fr = state(rawstate.decode(data))
                if fr.faces is not None:
                    fr.faces = np.ascontiguousarray(fr.faces, dtype="<u4")
                data = b"".join(bytes(b) for b in rawstate.encode(fr, include_faces=fr.faces is not None))
            w.add_message(channel_ids[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()
    return Path(dst)


def mcap_zstd_bomb(path, megabytes=64):
    """A valid MCAP file (a cellenv state channel) whose one zstd chunk holds ``megabytes`` MiB of
    zeros: a few KB on disk."""
    from mcap.writer import CompressionType, Writer

    from cellenv.recording import rawstate
    from cellenv.recording.mcap_sink import STATE_TOPIC
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=(megabytes + 1) << 20, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(rawstate.SCHEMA_NAME, "protobuf", b"")
        cid = w.register_channel(STATE_TOPIC, "protobuf", sid)
        zeros = bytes(1 << 20)
        for i in range(megabytes):
            w.add_message(cid, i, zeros, i)
        w.finish()
    return Path(path)


def mcap_declaring(src, dst, uncompressed_size):
    """``src`` with its first chunk's declared uncompressed size replaced (nothing else changed)."""
    import struct
    data = bytearray(Path(src).read_bytes())
    pos = 8
    while pos + 9 <= len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            struct.pack_into("<Q", data, pos + 9 + 16, uncompressed_size)
            break
        pos += 9 + ln
    Path(dst).write_bytes(bytes(data))
    return Path(dst)


def npz_deflate_bomb(path, megabytes=512):
    """A zip whose one deflated ``.npy`` member inflates to ``megabytes`` MiB of zeros (~0.1 % on disk)."""
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = ((megabytes << 20) // 8,)
    import io
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("vertices.npy", "w", force_zip64=True) as m:
            m.write(buf.getvalue())
            block = bytes(1 << 20)
            for _ in range(megabytes):
                m.write(block)
    return Path(path)


def npz_lying_header(path, elements=1 << 40):
    """A stored (uncompressed) zip whose ``.npy`` member's header claims ``elements`` float64 values."""
    import io
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = (elements,)
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        zf.writestr("vertices.npy", buf.getvalue() + bytes(64))
        zf.writestr("meta.npy", _npy(np.array(json.dumps({"format": "cellenv-checkpoint", "version": 3}))))
    return Path(path)


def _npy(a) -> bytes:
    import io
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def cellenv_env(extra=None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               OMP_NUM_THREADS="1")
    env.update(extra or {})
    return env


def start_cellenv(args, *, cwd=None, preexec_fn=None, **kw) -> subprocess.Popen:
    """``python -m cellenv ARGS`` as the leader of a process group of its own (as ``timeout``, a
    shell job or a batch scheduler runs it)."""
    return subprocess.Popen([sys.executable, "-m", "cellenv", *map(str, args)], cwd=cwd, env=cellenv_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=preexec_fn, **kw)


def run_cellenv(args, *, timeout=300, **kw):
    p = start_cellenv(args, **kw)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def mount_tmpfs(where: Path, size: str = "2m") -> bool:
    """Mount a ``size`` tmpfs at ``where`` (root only); False where it cannot be mounted."""
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    return r.returncode == 0


def umount(where: Path) -> None:
    subprocess.run(["umount", "-l", str(where)], capture_output=True)


def leftovers(folder) -> list:
    """Temporary or running-marker files a writer must not leave behind in ``folder`` (recursive)."""
    bad = []
    for p in Path(folder).rglob("*"):
        n = p.name
        if n == ".partial" or n.endswith(".tmp") or ".cellenv-tmp" in n or n.startswith(".checkpoint-") \
                or n.endswith(".compact.rrd") or (p.is_file() and p.stat().st_size == 0 and n != ".cellenv.lock"):
            bad.append(str(p.relative_to(folder)))
    return sorted(bad)


def one_line_error(err: str) -> bool:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return "Traceback" not in err and len(lines) == 1
