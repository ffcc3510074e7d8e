"""The check every env's ``reset(options=...)`` makes first: a dict of known keys, or a clear error."""
from __future__ import annotations

from collections.abc import Mapping


def checked_reset_options(options, allowed, hint: str = "") -> Mapping:
    """``options`` (None, or a mapping whose keys are all in ``allowed``) as a mapping (None → {}).

    A non-mapping or an unknown key raises ValueError naming it and the allowed keys; ``hint`` (e.g.
    " (options['target']: an (x, y, z) point [l])") is appended to the unknown-key message."""
    if options is None:
        return {}
    names = ", ".join(map(repr, allowed))
    if not isinstance(options, Mapping):
        raise ValueError(f"options = {options!r} is invalid: allowed is None or a dict with the keys {names}")
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise ValueError(f"reset option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                         f"{'are' if len(unknown) > 1 else 'is'} invalid: allowed keys are {names}{hint}")
    return options
