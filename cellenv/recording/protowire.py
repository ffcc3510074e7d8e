"""Protocol-buffer wire format, written and read with numpy instead of generated classes.

Building a 2562-point ``TriangleListPrimitive`` through the protobuf object API costs
milliseconds per frame; the same bytes laid out with a numpy structured array cost tens of
microseconds.  Only the wire format is used here (varints, fixed 64/32-bit, length-delimited
fields); the schemas themselves live in :mod:`.rawstate` and :mod:`.foxglove`.  Reading is
a small, strict parser: it never evaluates anything from the file.
"""
from __future__ import annotations

import struct

import numpy as np

VARINT, I64, LEN, I32 = 0, 1, 2, 5

_DOUBLE = struct.Struct("<d")


def varint(n: int) -> bytes:
    """Unsigned LEB128; negative numbers as 64-bit two's complement (protobuf int64)."""
    if n < 0:
        n += 1 << 64
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def tag(number: int, wire_type: int) -> bytes:
    return varint((number << 3) | wire_type)


def field_len(number: int, payload) -> bytes:
    """A length-delimited field (sub-message, string, bytes, packed array)."""
    payload = bytes(payload)
    return tag(number, LEN) + varint(len(payload)) + payload


def field_double(number: int, value: float) -> bytes:
    return tag(number, I64) + _DOUBLE.pack(value)


def field_varint(number: int, value: int) -> bytes:
    return tag(number, VARINT) + varint(int(value))


def field_string(number: int, text: str) -> bytes:
    return field_len(number, text.encode("utf-8"))


def packed_header(number: int, nbytes: int) -> bytes:
    """Header of a packed repeated fixed-width field whose payload (``nbytes``) follows."""
    return tag(number, LEN) + varint(nbytes)


def vector3(x: float, y: float, z: float) -> bytes:
    """A message with three doubles in fields 1–3 (foxglove.Vector3 / Point3)."""
    return b"\x09" + _DOUBLE.pack(x) + b"\x11" + _DOUBLE.pack(y) + b"\x19" + _DOUBLE.pack(z)


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------

class WireError(ValueError):
    pass


def read_varint(buf, pos: int) -> tuple[int, int]:
    result = shift = 0
    n = len(buf)
    while True:
        if pos >= n:
            raise WireError("varint runs past the end of the message")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise WireError("varint longer than 10 bytes")


def iter_fields(buf):
    """Yield ``(field_number, wire_type, value)``; value is an int for varints, ``bytes`` of 8/4
    bytes for fixed fields and a memoryview for length-delimited fields."""
    mv = memoryview(buf)
    pos, n = 0, len(mv)
    while pos < n:
        key, pos = read_varint(mv, pos)
        number, wt = key >> 3, key & 7
        if number == 0:
            raise WireError("field number 0")
        if wt == VARINT:
            value, pos = read_varint(mv, pos)
        elif wt == I64:
            if pos + 8 > n:
                raise WireError("fixed64 field runs past the end")
            value, pos = mv[pos:pos + 8], pos + 8
        elif wt == LEN:
            length, pos = read_varint(mv, pos)
            if pos + length > n:
                raise WireError(f"field {number} ({length} bytes) runs past the end of the message")
            value, pos = mv[pos:pos + length], pos + length
        elif wt == I32:
            if pos + 4 > n:
                raise WireError("fixed32 field runs past the end")
            value, pos = mv[pos:pos + 4], pos + 4
        else:
            raise WireError(f"unsupported wire type {wt} in field {number}")
        yield number, wt, value


def as_double(value) -> float:
    return _DOUBLE.unpack(bytes(value))[0]


def as_int64(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def packed_array(value, dtype) -> np.ndarray:
    dt = np.dtype(dtype)
    if len(value) % dt.itemsize:
        raise WireError(f"packed array of {len(value)} bytes is not a whole number of {dt} values")
    return np.frombuffer(value, dtype=dt).copy()
