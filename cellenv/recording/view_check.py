"""What a viewer will show of a ``.rrd`` file, read from the file itself.

:func:`view_summary` reports the colour map and range (``cellenv/legend``), the share of the last
frame's vertices drawn in an end colour of the map, whether a target entity exists, the
longest velocity arrow over the recording as a fraction of R, the 3D view's origin in the
active blueprint, the colour levels in use on the last frame (lowest, highest, how many
distinct), the external flow's arrows (``world/flow``: how often they were logged, how many on
the last log, the longest as a fraction of R, their lattice spacing and length scale from the
legend) and the chunk count against its lower bound (:func:`chunk_counts`).  The
tests and ``examples/recording_screenshots.py`` use it; nothing here changes a file.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import colormap


def _flat_values(column, width: int | None):
    """Rows of a list column as numpy arrays ((k, width) or (k,)), None for a null row."""
    import pyarrow as pa
    rows = []
    for i in range(len(column)):
        v = column[i]
        if not v.is_valid:
            rows.append(None)
            continue
        vals = v.values
        if isinstance(vals, pa.FixedSizeListArray):
            vals = vals.flatten()
        a = np.asarray(vals.to_numpy(zero_copy_only=False))
        rows.append(a.reshape(-1, width) if width else a)
    return rows


def chunk_counts(path) -> tuple[int, int]:
    """(chunks in the recording store, lower bound): a chunk holds one entity's data, static or
    temporal, so the bound is the number of distinct (entity, static) pairs in the file."""
    from rerun.chunk import RrdReader
    seen, n = set(), 0
    for ch in RrdReader(str(path)).stream():
        seen.add((ch.entity_path, ch.is_static))
        n += 1
    return n, len(seen)


def blueprint_view_origins(path) -> dict[str, list[str]]:
    """{view class ('3D', 'TimeSeries'): [origins]} of the last blueprint stored in the file (the one
    the recorder made active and default at close)."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    stores = reader.blueprints()
    out: dict[str, list[str]] = {}
    if not stores:
        return out
    for ch in reader.stream(store=stores[-1]):
        parts = ch.entity_path.split("/")
        if len(parts) != 3 or parts[1] != "view":
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        if "ViewBlueprint:class_identifier" in names and "ViewBlueprint:space_origin" in names:
            for cls, origin in zip(rb.column("ViewBlueprint:class_identifier").to_pylist(),
                                   rb.column("ViewBlueprint:space_origin").to_pylist()):
                if cls and origin:
                    out.setdefault(cls[0], []).append(origin[0])
    return out


def blueprint_layout(path) -> dict:
    """The layout a viewer opens, read back from the file: ``{"stores": number of blueprint stores,
    "views": {display name: {"class", "origin", "contents", "y_range"}}}`` of the last blueprint
    store (the recorder writes exactly one, at close; ``y_range`` (lo, hi) or None)."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    stores = reader.blueprints()
    views: dict[str, dict] = {}
    if not stores:
        return {"stores": 0, "views": views}
    found: dict[str, dict] = {}
    for ch in reader.stream(store=stores[-1]):
        parts = ch.entity_path.strip("/").split("/")
        if parts[0] != "view" or len(parts) < 2:
            continue
        v = found.setdefault(parts[1], {"class": None, "name": None, "origin": None, "contents": None,
                                        "y_range": None})
        rb = ch.to_record_batch()
        col = lambda name: rb.column(name).to_pylist()[-1] if name in rb.schema.names else None   # noqa: E731
        if len(parts) == 2:
            v["class"] = (col("ViewBlueprint:class_identifier") or [None])[0]
            v["name"] = (col("ViewBlueprint:display_name") or [None])[0]
            v["origin"] = (col("ViewBlueprint:space_origin") or [None])[0]
        elif parts[2] == "ViewContents":
            v["contents"] = col("ViewContents:query")
        elif parts[2] == "ScalarAxis":
            rng = col("ScalarAxis:range")
            v["y_range"] = None if not rng else tuple(float(x) for x in rng[0])
    for v in found.values():
        views[v.pop("name")] = v
    return {"stores": len(stores), "views": views}


def view_summary(path) -> dict:
    """A dict describing what the rerun viewer shows of recording ``path`` (see the module doc)."""
    from rerun.chunk import RrdReader
    path = Path(path)
    legend, last_colors, longest, frames, target = None, None, 0.0, set(), False
    flow_logs, flow_last, flow_longest = 0, None, 0.0
    for ch in RrdReader(str(path)).stream():
        ent = ch.entity_path
        rb = ch.to_record_batch()
        names = rb.schema.names
        if ent == "/cellenv/legend" and "TextDocument:text" in names:
            text = rb.column("TextDocument:text").to_pylist()[-1][0]
            legend = json.loads(text.splitlines()[-1])
        elif ent == "/world/target":
            target = True
        elif ent == "/world/cell" and "Mesh3D:vertex_colors" in names:
            idx = rb.column("frame").to_numpy(zero_copy_only=False)
            frames.update(int(i) for i in idx)
            rows = _flat_values(rb.column("Mesh3D:vertex_colors"), None)
            k = int(np.argmax(idx))
            if last_colors is None or idx[k] >= last_colors[0]:
                last_colors = (int(idx[k]), rows[k])
        elif ent == "/world/flow" and "Arrows3D:vectors" in names:
            idx = rb.column("frame").to_numpy(zero_copy_only=False)
            for i, v in zip(idx, _flat_values(rb.column("Arrows3D:vectors"), 3)):
                if v is None:
                    continue
                flow_logs += 1
                if len(v):
                    flow_longest = max(flow_longest, float(np.linalg.norm(v, axis=1).max()))
                if flow_last is None or int(i) >= flow_last[0]:
                    flow_last = (int(i), len(v))
        elif ent == "/world/cell/velocity" and "Arrows3D:vectors" in names:
            for v in _flat_values(rb.column("Arrows3D:vectors"), 3):
                if v is not None and len(v):
                    longest = max(longest, float(np.linalg.norm(v, axis=1).max()))
    chunks, bound = chunk_counts(path)
    out = {"frames": len(frames), "target": target, "chunks": chunks, "chunk_lower_bound": bound,
           "view_origin": blueprint_view_origins(path).get("3D"), "field": None, "colormap": None,
           "range": (float("nan"), float("nan")), "end_colour_fraction": float("nan"), "colour_levels": None,
           "arrow_fraction": float("nan"), "longest_arrow_over_R": float("nan"),
           "flow_logs": flow_logs, "flow_arrows": 0 if flow_last is None else flow_last[1],
           "longest_flow_arrow_over_R": float("nan"), "flow_spacing": None, "flow_arrow_scale": None}
    if legend is not None:
        out.update(field=legend["field"], colormap=legend["colormap"], range=tuple(legend["range"]),
                   arrow_fraction=legend["arrow_fraction"])
        R = legend["arrow_max_length"] / legend["arrow_fraction"]
        out["longest_arrow_over_R"] = longest / R if R > 0 else float("nan")
        out["flow_spacing"], out["flow_arrow_scale"] = legend.get("flow_spacing"), legend.get("flow_arrow_scale")
        if flow_logs:
            out["longest_flow_arrow_over_R"] = flow_longest / R if R > 0 else float("nan")
        if last_colors is not None and last_colors[1] is not None:
            table = colormap.rgba32(legend["colormap"])
            c = last_colors[1].astype(np.uint32)
            out["end_colour_fraction"] = float(np.isin(c, [table[0], table[-1]]).mean())
            lookup = {int(v): k for k, v in enumerate(table)}
            lv = np.array([lookup.get(int(v), -1) for v in c])
            used = lv[lv >= 0]
            out["colour_levels"] = ((int(used.min()), int(used.max()), int(np.unique(used).size)) if used.size
                                    else (-1, -1, 0))
    return out
