"""Salvage the files of a writer that was killed before it could finish them.

A killed MCAP writer leaves its last chunk half written and no summary, so ordinary readers
refuse the file; :func:`recover_mcap` copies every complete record up to the tear into a new,
valid file.  A killed rerun writer leaves an ``.rrd`` without its footer: rerun still reads it
(``load_trajectory`` does), and :func:`recover_rrd` rewrites it with a footer so that
``rerun rrd verify`` passes again.
"""
from __future__ import annotations

import os
from pathlib import Path

from .errors import RecordingFormatError
from .loaders import MCAP_MAGIC, sniff


def _default_dst(src: Path, suffix: str) -> Path:
    return src.with_name(src.stem + ".recovered" + suffix)


def recover_mcap(src, dst=None) -> dict:
    """Rewrite the readable part of ``src`` (an MCAP file, torn or not) to ``dst``
    (default ``NAME.recovered.mcap``); returns ``{"path", "messages", "complete"}``, where
    ``complete`` tells whether ``src`` ended properly."""
    from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    src = Path(src)
    if sniff(src) != "mcap":
        raise RecordingFormatError(src, "is not an MCAP file")
    dst = _default_dst(src, ".mcap") if dst is None else Path(dst)
    if dst.resolve() == src.resolve():
        raise ValueError(f"{dst}: recover_mcap writes a new file; give a destination other than the source")
    tmp = dst.with_name(dst.name + ".tmp")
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
        except Exception:
            pass                                      # the tear
        if not complete:
            w.add_metadata("cellenv.recovery", {"source": str(src), "messages": str(n)})
        w.finish()
    os.replace(tmp, dst)
    with open(dst, "rb") as f:
        assert f.read(8) == MCAP_MAGIC
    return {"path": str(dst), "messages": n, "complete": complete}


def recover_rrd(src, dst=None) -> dict:
    """Rewrite a (possibly footer-less) ``.rrd`` file with a footer (default
    ``NAME.recovered.rrd``); returns ``{"path", "chunks"}``.  The blueprint is not carried
    over (the viewer then lays the views out itself)."""
    from rerun.chunk import RrdReader

    src = Path(src)
    if sniff(src) != "rrd":
        raise RecordingFormatError(src, "is not a rerun .rrd file")
    dst = _default_dst(src, ".rrd") if dst is None else Path(dst)
    if dst.resolve() == src.resolve():
        raise ValueError(f"{dst}: recover_rrd writes a new file; give a destination other than the source")
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reader = RrdReader(str(src))
            store = reader.stream().collect()
            recs = reader.recordings()
    except Exception as e:
        raise RecordingFormatError(src, f"is not a readable rerun recording ({type(e).__name__}: {e})") from None
    app, rid = "cellenv", None
    if recs:
        entry = recs[0]
        app = getattr(entry, "application_id", None) or app
        rid = getattr(entry, "recording_id", None)
    if rid is None:
        import uuid
        rid = str(uuid.uuid4())
    chunks = sum(1 for _ in store.stream())
    store.write_rrd(str(dst), application_id=str(app), recording_id=str(rid))
    return {"path": str(dst), "chunks": chunks}
