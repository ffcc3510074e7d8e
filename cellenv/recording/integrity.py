"""Per-frame checksums of what a ``.rrd`` file stores, so that a corrupt frame cannot load silently.

rerun's file format has no checksums of its own: a flipped bit in a vertex position decodes to
another valid float.  The rerun sink therefore logs, with every mesh frame, the CRC-32 of the exact
bytes the loader will return for it (frame index and step, float32 positions, tension and centroid,
the frame's scalar metrics and action), and with every new triangle list the CRC-32 of its indices;
the loader recomputes both and refuses a frame that does not match.  A population's recording does
the same per cell: each ``world/cells/<i>`` frame carries the CRC-32 of that cell's frame
(:func:`cell_checksum`) and each of its triangle lists the CRC-32 of its (local) indices.
"""
from __future__ import annotations

import zlib

import numpy as np

CHECKSUM = "checksum"
FACES_CHECKSUM = "faces_checksum"


def time_ns(t: float) -> int:
    """Simulated time as rerun stores a ``duration`` given in seconds [ns]."""
    return round(1e9 * float(t))


def frame_checksum(index: int, step: int, t_ns: int, vertices, tension, centroid, scalars: dict, action) -> int:
    """CRC-32 of one frame as stored: frame index, step and time [ns] as int64, ``vertices`` (N, 3),
    ``tension`` (N,) or None and ``centroid`` (3,) as float32, ``scalars`` {name: float64}, ``action``
    float64 values or None."""
    crc = zlib.crc32(np.array([index, step, t_ns], dtype="<i8").tobytes())
    crc = zlib.crc32(np.ascontiguousarray(vertices, dtype="<f4").tobytes(), crc)
    if tension is not None:
        crc = zlib.crc32(b"T" + np.ascontiguousarray(tension, dtype="<f4").tobytes(), crc)
    crc = zlib.crc32(b"C" + np.ascontiguousarray(centroid, dtype="<f4").tobytes(), crc)
    for name in sorted(scalars):
        crc = zlib.crc32(name.encode() + np.array([scalars[name]], dtype="<f8").tobytes(), crc)
    if action is not None and np.size(action):
        crc = zlib.crc32(b"A" + np.ascontiguousarray(action, dtype="<f8").ravel().tobytes(), crc)
    return crc


def cell_checksum(index: int, step: int, t_ns: int, cell: int, vertices, tension) -> int:
    """CRC-32 of one cell of a population frame as stored: frame index, step, time [ns] and the cell's
    index as int64, its ``vertices`` (N_i, 3) and ``tension`` (N_i,) or None as float32."""
    crc = zlib.crc32(np.array([index, step, t_ns, cell], dtype="<i8").tobytes())
    crc = zlib.crc32(np.ascontiguousarray(vertices, dtype="<f4").tobytes(), crc)
    if tension is not None:
        crc = zlib.crc32(b"T" + np.ascontiguousarray(tension, dtype="<f4").tobytes(), crc)
    return crc


def text_checksum(text: str) -> int:
    """CRC-32 of a text document (UTF-8)."""
    return zlib.crc32(text.encode("utf-8"))


def faces_checksum(faces) -> int:
    """CRC-32 of a triangle list as stored (uint32 indices)."""
    return zlib.crc32(np.ascontiguousarray(faces, dtype="<u4").tobytes())
