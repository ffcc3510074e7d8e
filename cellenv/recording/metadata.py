"""The schema of a recording's metadata and summary, checked once when a file is read.

A recording's metadata (the ``cellenv`` MCAP metadata record, the ``.rrd`` file's
``cellenv/metadata`` document) and its summary (``cellenv.summary``) come from a file, so they are
untrusted: every value is parsed within :mod:`solver.schema`'s depth and size limits and the
whole document is checked against :data:`METADATA` / :data:`SUMMARY`.  The known keys have types
and ranges; keys of other writers are kept as long as they are plain JSON.  A problem raises
:class:`~.errors.RecordingFormatError` naming the file and the field.
"""
from __future__ import annotations

from solver import schema as s

from .errors import RecordingFormatError

_JSON = s.AnyJSON(max_items=200_000)
_OBJ = s.Obj({}, extra=_JSON)

SOURCE = s.Obj({}, optional={
    "kind": s.Str(choices=("solver", "env", "population")),
    "env_id": s.Str(max_len=256, nullable=True),
    "env_kwargs": s.Obj({}, extra=_JSON, nullable=True),
    "seed": s.Int(nullable=True),
    "options": s.Obj({}, extra=_JSON, nullable=True),
    "stride": s.Int(ge=1),
    "dt": s.Num(gt=0, nullable=True),
    "every": s.Int(ge=1, le=10**7),       # bounds what replay --verify re-simulates between frames
}, extra=_JSON)

#: the display settings a recording's ``metadata.view`` may describe (colours, arrows, target): the
#: only keys :func:`view_settings` passes on; paths, ``viewer`` and every other key are dropped
VIEW = s.Obj({}, optional={
    "tension_range": s.List(s.Num(), min_len=2, max_len=2, nullable=True),
    "regulator_range": s.List(s.Num(), min_len=2, max_len=2, nullable=True),
    "color_by": s.Str(choices=("tension", "regulator"), nullable=True),
    "target": s.List(s.Num(), min_len=3, max_len=3, nullable=True),
    "target_radius": s.Num(gt=0, nullable=True),
    "arrow_fraction": s.Num(gt=0, nullable=True),
}, extra=_JSON)
VIEW_KEYS = ("tension_range", "regulator_range", "color_by", "target", "target_radius", "arrow_fraction")

METADATA = s.Obj({}, optional={
    "format": s.Str(max_len=64),
    "version": s.Str(max_len=64),
    "created": s.Str(max_len=64),
    "scene": s.Obj({}, extra=_JSON, nullable=True),
    "recording_id": s.Str(max_len=128, nullable=True),
    "stride": s.Int(ge=1),
    "source": SOURCE,
    "dt": s.Num(gt=0, nullable=True),
    "resume": s.Obj({}, extra=_JSON, nullable=True),
    "view": VIEW,
    "population": s.Obj({}, optional={"k": s.Int(ge=1, le=100_000)}, extra=_JSON, nullable=True),
}, extra=_JSON)

SUMMARY = s.Obj({}, optional={
    "frames": s.Int(ge=0),
    "steps": s.Int(ge=0),
    "time": s.Num(ge=0),
    "calls": s.Int(ge=0),
    "failure": s.Obj({}, extra=_JSON, nullable=True),
}, extra=_JSON)


def parse_value(path, record: str, key: str, text):
    """One metadata value: JSON within the limits, or the plain string itself if it is not JSON."""
    if not isinstance(text, (str, bytes)):
        raise RecordingFormatError(path, f"{record}.{key} is a {type(text).__name__}: allowed is text")
    try:
        return s.parse_json(text, f"{record}.{key}")
    except s.SchemaError as e:
        if "nested" in e.allowed or "characters" in e.allowed:
            raise RecordingFormatError(path, str(e)) from None
        return text if isinstance(text, str) else text.decode("utf-8", "replace")


def check_metadata(path, meta, summary=None) -> None:
    """Raise :class:`RecordingFormatError` naming the first field of ``meta`` (and ``summary``)
    that the schema does not allow."""
    try:
        s.check(meta, METADATA, "metadata")
        if summary is not None:
            s.check(summary, SUMMARY, "summary")
    except s.SchemaError as e:
        raise RecordingFormatError(path, str(e)) from None


def view_settings(view) -> dict:
    """The display settings of a recording's ``metadata.view`` (checked against :data:`VIEW`):
    only :data:`VIEW_KEYS`, never a path, a process or a port (``mcap``, ``rrd``, ``viewer`` ...
    in a file are ignored).  Invalid settings raise ``ValueError`` naming the field."""
    if not view:
        return {}
    try:
        s.check(view, VIEW, "metadata.view")
    except s.SchemaError as e:
        raise ValueError(str(e)) from None
    return {k: view[k] for k in VIEW_KEYS if view.get(k) is not None}
