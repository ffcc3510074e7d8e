"""Salvage the files of a writer that was killed before it could finish them.

A killed MCAP writer leaves its last chunk half written and no summary, so ordinary readers
refuse the file; :func:`recover_mcap` copies every complete record up to the tear into a new,
valid file.  A killed rerun writer leaves an ``.rrd`` without its footer, or torn mid-message:
:func:`recover_rrd` rewrites the complete messages with a footer so that ``rerun rrd verify``
passes again (``load_trajectory(path, recover=True)`` reads the same frames).
"""
from __future__ import annotations

import os
from pathlib import Path

from cellenv.files import temp_path

from .errors import RecordingFormatError
from .limits import check_mcap_sizes
from .loaders import MCAP_MAGIC, sniff


def _default_dst(src: Path, suffix: str) -> Path:
    return src.with_name(src.stem + ".recovered" + suffix)


def recover_mcap(src, dst=None) -> dict:
    """Rewrite the readable part of ``src`` (an MCAP file, torn or not) to ``dst``
    (default ``NAME.recovered.mcap``); returns ``{"path", "messages", "complete"}``, where
    ``complete`` tells whether ``src`` ended properly."""
    src = Path(src)
    if sniff(src) != "mcap":
        raise RecordingFormatError(src, "is not an MCAP file")
    dst = _default_dst(src, ".mcap") if dst is None else Path(dst)
    if dst.resolve() == src.resolve():
        raise ValueError(f"{dst}: recover_mcap writes a new file; give a destination other than the source")
    with open(src, "rb") as fi:
        check_mcap_sizes(src, fi)                    # before any chunk is inflated
    tmp = temp_path(dst, suffix=".mcap")             # exclusive: never an existing file or a symlink
    try:
        res = _rewrite_mcap(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    with open(dst, "rb") as f:
        assert f.read(8) == MCAP_MAGIC
    return {"path": str(dst), **res}


def _rewrite_mcap(src: Path, tmp: Path) -> dict:
    from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer
    n, complete, schemas, channels = 0, False, {}, {}
    with open(src, "rb") as fi, open(tmp, "wb") as fo:
        w = Writer(fo, enable_data_crcs=True)
        w.start(profile="", library="cellenv recover_mcap")
        try:
            for rec in StreamReader(fi, skip_magic=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    if rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.id not in channels:
                        channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                              schemas.get(rec.schema_id, 0), rec.metadata)
                elif isinstance(rec, Message):
                    if rec.channel_id in channels:
                        w.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                      rec.sequence)
                        n += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.log_time, rec.create_time, rec.name, rec.media_type, rec.data)
                elif isinstance(rec, (DataEnd, Footer)):
                    complete = True
                    break
        except MemoryError:
            raise RecordingFormatError(src, "needs more memory than this process may use") from None
        except Exception:
            pass                                      # the tear
        if not complete:
            w.add_metadata("cellenv.recovery", {"source": str(src), "messages": str(n)})
        w.finish()
    return {"messages": n, "complete": complete}


def recover_rrd(src, dst=None) -> dict:
    """Rewrite a footer-less or torn ``.rrd`` file with a footer (default ``NAME.recovered.rrd``);
    a file torn mid-message keeps the complete messages before the tear.  Returns ``{"path",
    "chunks", "salvaged_at"}`` (the byte offset of the tear, or None).  The blueprint is not
    carried over (the viewer then lays the views out itself).  rerun's reader runs in a child
    process (:mod:`.rrd_reader`): a file that makes it crash raises :class:`RecordingFormatError`."""
    from .rrd_reader import read_rrd

    src = Path(src)
    if sniff(src) != "rrd":
        raise RecordingFormatError(src, "is not a rerun .rrd file")
    dst = _default_dst(src, ".rrd") if dst is None else Path(dst)
    if dst.resolve() == src.resolve() or (dst.exists() and os.path.samefile(dst, src)):
        raise ValueError(f"{dst}: recover_rrd writes a new file; give a destination other than the source")
    tmp = temp_path(dst, suffix=".rrd")
    try:
        res = read_rrd(src, recover=True, rewrite=tmp)
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"path": str(dst), **res}
