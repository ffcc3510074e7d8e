"""Size limits of an MCAP file, checked before any chunk is inflated.

An MCAP chunk declares its uncompressed size; a crafted file can declare (or really hold) far more
than its own bytes: a 46 KB file of compressed zeros inflates to gigabytes.  :func:`check_mcap_sizes`
walks the file's top-level records by their headers alone (no decompression; zstd frames are
asked for their declared content size, lz4 frames decompressed with a bounded output) and
refuses a chunk that declares more than :data:`MAX_CHUNK_BYTES`, a frame that would inflate
beyond its chunk's declaration, or chunks that together declare more than
:data:`MAX_INFLATION` times the file's size (plus :data:`INFLATION_ALLOWANCE`).  cellenv's
recordings inflate about 3-fold.  A torn tail (a killed writer) ends the walk: what lies before
it was checked.
"""
from __future__ import annotations

import struct

from .errors import RecordingFormatError

#: most bytes one chunk may declare (cellenv writes 1 MiB chunks; one frame of a 40962-vertex mesh is ~3 MB)
MAX_CHUNK_BYTES = 256 << 20
#: the chunks of a file may declare at most this many times the file's size together ...
MAX_INFLATION = 64
#: ... plus this much [bytes]
INFLATION_ALLOWANCE = 16 << 20

_CHUNK = 0x06
_FOOTER = 0x02
_MAGIC_LEN = 8


def _frame_bound(compression: str, data: bytes, declared: int) -> int | None:
    """The size ``data`` inflates to, as far as can be told without inflating more than ``declared``
    bytes (None: unknown compression, left to the reader, which refuses it)."""
    if compression == "":
        return len(data)
    if compression == "zstd":
        import zstandard
        try:
            size = zstandard.frame_content_size(data)
        except zstandard.ZstdError:
            return None                       # not a zstd frame: the reader's error
        return declared if size < 0 else size
    if compression == "lz4":
        import lz4.frame
        try:
            d = lz4.frame.LZ4FrameDecompressor()
            out = d.decompress(data, max_length=declared + 1)
        except RuntimeError:
            return None
        return len(out)
    return None


def check_mcap_sizes(path, f) -> None:
    """Raise :class:`RecordingFormatError` naming ``path`` if a chunk of the open MCAP file ``f``
    declares (or would inflate to) more than the limits allow; ``f`` is left at offset 0."""
    size = f.seek(0, 2)
    budget = MAX_INFLATION * size + INFLATION_ALLOWANCE
    total, pos, index = 0, _MAGIC_LEN, 0
    head = struct.Struct("<BQ")
    try:
        while pos + head.size <= size:
            f.seek(pos)
            op, length = head.unpack(f.read(head.size))
            body = pos + head.size
            if length > size - body:
                break                                        # the tear of a killed writer
            if op == _FOOTER:
                break
            if op == _CHUNK:
                fixed = f.read(8 + 8 + 8 + 4 + 4)
                if len(fixed) < 32:
                    break
                _, _, declared, _, clen = struct.unpack("<QQQII", fixed)
                if declared > MAX_CHUNK_BYTES:
                    raise RecordingFormatError(path, f"chunk {index} at byte {pos} declares {declared} uncompressed "
                                                     f"bytes: allowed are at most {MAX_CHUNK_BYTES}")
                total += declared
                if total > budget:
                    raise RecordingFormatError(path, f"its chunks declare {total} uncompressed bytes by chunk {index}, "
                                                     f"more than {MAX_INFLATION} × its {size} bytes "
                                                     f"(+ {INFLATION_ALLOWANCE}): a decompression bomb")
                if clen > length:
                    break
                compression = f.read(clen).decode("utf-8", "replace")
                (dlen,) = struct.unpack("<Q", f.read(8))
                if dlen <= length:
                    bound = _frame_bound(compression, f.read(dlen), declared)
                    if bound is not None and bound > declared:
                        raise RecordingFormatError(path, f"chunk {index} at byte {pos} inflates beyond the "
                                                         f"{declared} bytes it declares")
                index += 1
            pos = body + length
    finally:
        f.seek(0)
