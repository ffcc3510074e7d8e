"""A small schema for JSON documents read from files: checkpoint headers and recording metadata.

A document from a file is untrusted: it may be edited, truncated, hand-made or corrupt.  Rather
than guard each field where it is used, the reader checks the whole document once against a
schema built from these few nodes, and every problem becomes one :class:`SchemaError` that names
the field (``header.dt``), the value found and what is allowed.  Limits on nesting depth, string
length and item count keep a hostile document from exhausting the stack or the memory.

    HEADER = Obj({"dt": Num(gt=0), "step_count": Int(ge=0), "name": Str()}, optional={"note": Str()})
    check(doc, HEADER, "header")       # raises SchemaError or returns None

:func:`parse_json` reads JSON text within the same limits (``json.loads`` itself recurses and can
raise ``RecursionError`` on deeply nested input).
"""
from __future__ import annotations

import json
import math

#: deepest nesting a document may have (objects and arrays)
MAX_DEPTH = 32
#: longest JSON text accepted by :func:`parse_json` [characters]
MAX_TEXT = 64 * 1024 * 1024


class SchemaError(ValueError):
    """A document does not match its schema: ``field`` (dotted path), ``value``, ``allowed``."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        super().__init__(f"{field} = {shown} is invalid: allowed is {allowed}")


def parse_json(text, field: str = "document", *, allow_nan: bool = False):
    """``json.loads(text)`` within :data:`MAX_TEXT` and :data:`MAX_DEPTH`.  ``NaN`` literals are
    refused unless ``allow_nan`` (``Infinity`` is read; the schema's nodes decide where it may
    stand).  Raises :class:`SchemaError`."""
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as e:
            raise SchemaError(field, f"<{len(text)} bytes>", f"UTF-8 JSON text ({e.reason} at byte {e.start})")
    if not isinstance(text, str):
        raise SchemaError(field, type(text).__name__, "JSON text")
    if len(text) > MAX_TEXT:
        raise SchemaError(field, f"<{len(text)} characters>", f"at most {MAX_TEXT} characters of JSON")
    depth = _bracket_depth(text)
    if depth > MAX_DEPTH:
        raise SchemaError(field, f"<nested {depth} deep>", f"JSON nested at most {MAX_DEPTH} deep")

    def constant(name):
        if name == "NaN" and not allow_nan:
            raise ValueError("NaN is not a number")
        return float(name)
    try:
        return json.loads(text, parse_constant=constant)
    except (ValueError, RecursionError) as e:
        raise SchemaError(field, text[:40] + ("..." if len(text) > 40 else ""), f"valid JSON ({e})") from None


def _bracket_depth(text: str) -> int:
    """Deepest bracket nesting outside strings (an upper bound of the JSON depth; O(n))."""
    depth = worst = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            worst = max(worst, depth)
        elif ch in "]}":
            depth -= 1
    return worst


class Node:
    """A schema node; ``nullable`` also accepts ``None``."""

    nullable = False

    def check(self, value, field: str, depth: int) -> None:
        raise NotImplementedError

    def describe(self) -> str:
        raise NotImplementedError


def check(value, node: Node, field: str = "document") -> None:
    """Raise :class:`SchemaError` naming the first field of ``value`` that ``node`` does not allow."""
    _check(value, node, field, 0)


def _check(value, node, field, depth):
    if depth > MAX_DEPTH:
        raise SchemaError(field, "<nested>", f"nesting at most {MAX_DEPTH} deep")
    if value is None:
        if node.nullable:
            return
        raise SchemaError(field, None, node.describe())
    node.check(value, field, depth)


class Num(Node):
    """A finite real number (bool excluded) within optional bounds ``ge``/``gt``/``le``/``lt``."""

    def __init__(self, *, ge=None, gt=None, le=None, lt=None, finite=True, nan=False, nullable=False):
        self.ge, self.gt, self.le, self.lt, self.finite, self.nullable = ge, gt, le, lt, finite, nullable
        self.nan = nan

    def _kind(self):
        return "a finite number" if self.finite else "a number"

    def describe(self):
        parts = [self._kind()]
        for op, b in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt)):
            if b is not None:
                parts.append(f"{op} {b:g}")
        return " ".join(parts) + (" or null" if self.nullable else "")

    def _is_type(self, value):
        return isinstance(value, (int, float)) and not isinstance(value, bool)

    def check(self, value, field, depth):
        if not self._is_type(value):
            raise SchemaError(field, value, self.describe())
        v = float(value)
        if math.isnan(v) and self.nan:
            return
        if math.isnan(v) or (self.finite and not math.isfinite(v)):
            raise SchemaError(field, value, self.describe())
        if ((self.ge is not None and not v >= self.ge) or (self.gt is not None and not v > self.gt)
                or (self.le is not None and not v <= self.le) or (self.lt is not None and not v < self.lt)):
            raise SchemaError(field, value, self.describe())


class Int(Num):
    """An integer (bool excluded) within optional bounds."""

    def _kind(self):
        return "an integer"

    def _is_type(self, value):
        return isinstance(value, int) and not isinstance(value, bool)


class Bool(Node):
    def __init__(self, *, nullable=False):
        self.nullable = nullable

    def describe(self):
        return "true or false" + (" or null" if self.nullable else "")

    def check(self, value, field, depth):
        if not isinstance(value, bool):
            raise SchemaError(field, value, self.describe())


class Str(Node):
    """A string of at most ``max_len`` characters, one of ``choices`` if given."""

    def __init__(self, *, choices=None, max_len=4096, nullable=False):
        self.choices, self.max_len, self.nullable = choices, max_len, nullable

    def describe(self):
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices) + (" or null" if self.nullable else "")
        return f"a string of at most {self.max_len} characters" + (" or null" if self.nullable else "")

    def check(self, value, field, depth):
        if not isinstance(value, str) or len(value) > self.max_len:
            raise SchemaError(field, value, self.describe())
        if self.choices is not None and value not in self.choices:
            raise SchemaError(field, value, self.describe())


class List(Node):
    """A list of ``item`` with ``min_len`` ≤ length ≤ ``max_len``."""

    def __init__(self, item: Node, *, min_len=0, max_len=100_000, nullable=False):
        self.item, self.min_len, self.max_len, self.nullable = item, min_len, max_len, nullable

    def describe(self):
        n = (f"{self.min_len}" if self.min_len == self.max_len else f"{self.min_len} to {self.max_len}")
        return f"a list of {n} items, each {self.item.describe()}" + (" or null" if self.nullable else "")

    def check(self, value, field, depth):
        if not isinstance(value, list) or not self.min_len <= len(value) <= self.max_len:
            raise SchemaError(field, value, self.describe())
        for i, v in enumerate(value):
            _check(v, self.item, f"{field}[{i}]", depth + 1)


class Obj(Node):
    """A JSON object with ``required`` and ``optional`` keys (a dict key -> node); other keys are
    refused unless ``extra`` is a node they must match."""

    def __init__(self, required: dict, optional: dict | None = None, *, extra: Node | None = None,
                 max_keys=10_000, nullable=False):
        self.required, self.optional = dict(required), dict(optional or {})
        self.extra, self.max_keys, self.nullable = extra, max_keys, nullable

    def describe(self):
        keys = ", ".join(self.required) or "no required keys"
        return f"an object ({keys})" + (" or null" if self.nullable else "")

    def check(self, value, field, depth):
        if not isinstance(value, dict) or len(value) > self.max_keys:
            raise SchemaError(field, type(value).__name__ if not isinstance(value, dict) else value,
                              self.describe())
        for k, node in self.required.items():
            if k not in value:
                raise SchemaError(f"{field}.{k}", "<missing>", f"a required key: {node.describe()}")
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError(field, k, "string keys")
            node = self.required.get(k) or self.optional.get(k) or self.extra
            if node is None:
                raise SchemaError(f"{field}.{k}", v, "no such key (allowed: "
                                  + ", ".join([*self.required, *self.optional]) + ")")
            _check(v, node, f"{field}.{k}", depth + 1)


class AnyJSON(Node):
    """Any JSON value (within the depth limit and ``max_items`` values in all)."""

    def __init__(self, *, max_items=1_000_000, nullable=True):
        self.max_items, self.nullable = max_items, nullable

    def describe(self):
        return f"a JSON value nested at most {MAX_DEPTH} deep"

    def check(self, value, field, depth):
        count = [0]

        def walk(v, d):
            count[0] += 1
            if d > MAX_DEPTH or count[0] > self.max_items:
                raise SchemaError(field, "<too large>", self.describe())
            if isinstance(v, dict):
                for x in v.values():
                    walk(x, d + 1)
            elif isinstance(v, list):
                for x in v:
                    walk(x, d + 1)
            elif isinstance(v, float) and math.isnan(v):
                raise SchemaError(field, v, "numbers, not NaN")
            elif not (v is None or isinstance(v, (str, int, float, bool))):
                raise SchemaError(field, type(v).__name__, self.describe())
        walk(value, depth)


class OneOf(Node):
    """A value matching one of ``nodes`` (tried in order)."""

    def __init__(self, *nodes: Node, nullable=False):
        self.nodes, self.nullable = nodes, nullable

    def describe(self):
        return " or ".join(n.describe() for n in self.nodes)

    def check(self, value, field, depth):
        for n in self.nodes:
            try:
                _check(value, n, field, depth)
                return
            except SchemaError:
                pass
        raise SchemaError(field, value, self.describe())
