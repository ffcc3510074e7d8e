"""One blueprint per recording: the layout a viewer opens, read back from fresh ``.rrd`` files.

A file holding two blueprint stores opens with either of them, depending on the order the
compaction leaves; the recorder writes one, at close, with the plots' y ranges set (relative
changes at least ±``MIN_PERCENT`` %)."""
import numpy as np
import pytest

import solver
from cellenv.recording import Recorder
from cellenv.recording.rerun_sink import CELL_FRAME, MIN_PERCENT
from cellenv.recording.view_check import blueprint_layout

RUNS = 10


def record(path, sim_states, flush_every=4):
    """Record the frames with a flush every few frames, so that the file is compacted at close."""
    rec = Recorder(rrd=path, backend="thread", target=(12.0, 0.0, 0.0), target_radius=1.0)
    for k, (t, X, F, g, v) in enumerate(sim_states):
        rec.record(time=t, step=k, vertices=X, faces=F, tension=g, velocities=v,
                   action=np.array([0.1 * k, -0.2, 0.3]), reward=0.01 * k,
                   diagnostics={"energy": 100.0 - k})
        if k % flush_every == flush_every - 1:
            rec.flush()
    rec.close()


@pytest.fixture(scope="module")
def states():
    sim = solver.Simulation(solver.preset("migration", level=2))
    out = []
    for _ in range(16):
        out.append((sim.time, np.array(sim.vertices), np.array(sim.faces), np.array(sim.tension_values),
                    np.array(sim.velocities)))
        sim.step(1)
    return out


def test_ten_fresh_runs_open_the_same_single_blueprint(tmp_path, states):
    layouts = []
    for i in range(RUNS):
        path = tmp_path / f"run{i}.rrd"
        record(path, states)
        layout = blueprint_layout(path)
        assert layout["stores"] == 1, f"run {i}: {layout['stores']} blueprint stores"
        layouts.append(layout["views"])
    assert all(v == layouts[0] for v in layouts[1:])
    views = layouts[0]
    assert views["cell (camera follows the centroid)"]["origin"] == CELL_FRAME
    for name, v in views.items():
        if v["class"] != "TimeSeries":
            continue
        assert v["contents"], name                       # no empty plot
        lo, hi = v["y_range"]
        assert lo <= 0.0 <= hi, name                     # every plot's range includes 0
        if name.endswith("[%]"):
            assert lo <= -MIN_PERCENT and hi >= MIN_PERCENT, name
    assert "action components" in views and "return (cumulative reward)" in views
    assert "distance to the target [l]" in views


def test_action_components_have_their_own_colours_and_names(tmp_path, states):
    from rerun.chunk import RrdReader
    path = tmp_path / "a.rrd"
    record(path, states)
    styles = {}
    for ch in RrdReader(str(path)).stream():
        if ch.entity_path == "/action" and ch.is_static:
            rb = ch.to_record_batch()
            styles = {n: rb.column(n).to_pylist()[-1] for n in rb.schema.names if n.startswith("SeriesLines:")}
    assert styles["SeriesLines:names"] == ["a[0]", "a[1]", "a[2]"]
    assert len(set(styles["SeriesLines:colors"])) == 3


def test_a_population_shows_one_cell_legend_tall_enough_for_every_cell():
    """Seven cells: the per-cell plots colour cell i alike, so only the first shows the legend, and it is tall
    enough for seven entries (7/2.4 of a plain plot); a plot of one series shows none; the blueprint builds."""
    from cellenv.recording.rerun_sink import LEGEND_ROWS_PER_SHARE, blueprint, plot_rows
    k = 7
    logged = {"metrics/volume_change", "metrics/speed"} | {f"cells/{q}/{i}" for q in ("speed", "volume_change",
                                                                                       "contact_force") for i in range(k)}
    names = {"cell speed [l/τ]", "cell volume ΔV/V₀ [%]", "net contact force on each cell |Σ_j F_ij| [Γ₀ l]"}
    rows = plot_rows(logged, legends=names)
    cells = [r for r in rows if r[0] in names]
    assert [r[3] for r in cells] == [True, False, False]
    assert cells[0][4] == k / LEGEND_ROWS_PER_SHARE and all(r[4] == 1.0 for r in rows if r is not cells[0])
    assert len(cells[0][1]) == k and not any(r[3] for r in rows if r[0] not in names)
    assert [r[3] for r in plot_rows({"cells/speed/0", "cells/speed/1"}, legends={"cell speed [l/τ]"})] == [True]
    blueprint(logged=logged, legends=names, time_span=(0.0, 3.0))


def test_a_horizontal_plane_gets_a_side_view():
    """Plates or a substrate (a plane with a vertical normal): the camera looks from 7° above the horizon, below
    an upper plate at 3.5 R (h = 14, R = 10: 7 above the centroid); a channel or no walls keep the default."""
    from cellenv.recording.rerun_sink import eye_direction, eye_for_walls
    plates = [{"type": "plane", "point": [0, 0, -7.0], "normal": [0, 0, 1.0]},
              {"type": "plane", "point": [0, 0, 7.0], "normal": [0, 0, -1.0]}]
    e = eye_for_walls(plates)
    assert np.linalg.norm(e) == pytest.approx(1.0) and 0 < 3.5 * 10.0 * e[2] < 7.0
    assert np.degrees(np.arcsin(e[2])) == pytest.approx(6.9, abs=0.1)
    assert eye_for_walls([{"type": "plane", "point": [0, 0, 0], "normal": [1.0, 0, 0]}]) is None
    assert eye_for_walls([{"type": "cylinder", "radius": 10.25, "axis": [1.0, 0, 0], "point": [0, 0, 0]}]) is None
    assert eye_for_walls(None) is None and eye_direction()[2] > 0.4
