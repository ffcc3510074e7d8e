"""What a viewer shows of a recording, asserted from the files: colours, target, arrows, camera,
plots, chunks (rerun), the same scene in Foxglove's schemas (MCAP), render()'s colour table,
and the mesh interop (meshio, ParaView series)."""
import xml.etree.ElementTree as ET

import gymnasium as gym
import numpy as np
import pytest

import cellenv  # noqa: F401
import solver
from cellenv.envs.baseline import PolarityController
from cellenv.recording import RecordTrajectory, load_trajectory, record_simulation_run
from cellenv.recording import colormap
from cellenv.recording.mcap_sink import MESH_TOPIC, STATE_TOPIC
from cellenv.recording.rerun_sink import CELL_FRAME, MIN_PERCENT, MIN_POLARITY, y_range
from cellenv.recording.view_check import view_summary

ENV_ID = "cellenv/CellMigration-v0"
FRACTION = 0.3                      # the default arrow_fraction


@pytest.fixture(scope="module")
def rl_episode(tmp_path_factory):
    """40 actions of the scripted polarity controller on the fast preset, recorded."""
    out = tmp_path_factory.mktemp("rl")
    env = RecordTrajectory(gym.make(ENV_ID, max_episode_steps=40), out, instance="t")
    ctl = PolarityController()
    obs, _ = env.reset(seed=3)
    base = env.unwrapped
    facts = {"target": base.target.copy(), "target_radius": base.target_radius, "bounds": base.codec.bounds,
             "radius": base.radius}
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(ctl(obs))
        done = term or trunc
    env.close()
    files = {p.suffix: p for p in map(__import__("pathlib").Path, env.files)}
    return files[".rrd"], files[".mcap"], facts


@pytest.fixture(scope="module")
def scripted_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("scripted")
    sim = solver.Simulation(solver.preset("migration", level=2))
    res = record_simulation_run(sim, out / "run", steps=60, every=3, target=(12.0, 0.0, 0.0), target_radius=1.0)
    return out / "run.rrd", out / "run.mcap", res


# -- rerun -------------------------------------------------------------------------------------
def test_rl_colours_spread_over_the_codec_range(rl_episode):
    rrd, _, facts = rl_episode
    s = view_summary(rrd)
    assert s["field"] == "tension" and s["colormap"] == "RdBu_r"
    assert s["range"] == pytest.approx(facts["bounds"], abs=0)
    assert s["end_colour_fraction"] <= 0.03               # not the 582 of 642 of a first-frame range
    lo, hi, distinct = s["colour_levels"]
    assert lo <= 10 and hi >= 245 and distinct >= 150     # the whole map is in use


def test_rl_target_arrows_camera_and_chunks(rl_episode):
    rrd, _, facts = rl_episode
    s = view_summary(rrd)
    assert s["target"] is True
    # the fastest arrow is the stated fraction of R (float32 storage), none longer
    assert s["arrow_fraction"] == FRACTION
    assert s["longest_arrow_over_R"] == pytest.approx(FRACTION, rel=1e-5)
    assert s["view_origin"] == [CELL_FRAME]
    assert s["chunks"] <= 2 * s["chunk_lower_bound"]
    assert s["frames"] == 41


def test_mcap_to_rerun_keeps_the_view(rl_episode, tmp_path):
    from cellenv.cli.replay import to_rerun
    rrd, mcap, facts = rl_episode
    to_rerun(mcap, tmp_path / "c.rrd")
    a, b = view_summary(rrd), view_summary(tmp_path / "c.rrd")
    for k in ("range", "target", "colormap", "frames", "view_origin", "arrow_fraction"):
        assert a[k] == b[k], k


def test_scripted_run_range_centred_on_gamma0_and_plots(scripted_run):
    rrd, _, _ = scripted_run
    s = view_summary(rrd)
    assert s["range"] == pytest.approx((0.6, 1.4), rel=1e-15)    # Γ₀ ± Γ₁ of the migration preset
    assert s["target"] is True and s["view_origin"] == [CELL_FRAME]
    assert s["chunks"] <= 2 * s["chunk_lower_bound"]
    tr = load_trajectory(rrd.with_suffix(".mcap"))
    assert len(tr) == 21


def test_plot_metrics_in_units_that_show_change(scripted_run):
    from mcap.reader import make_reader
    import json
    _, mcap, _ = scripted_run
    with open(mcap, "rb") as fh:
        rows = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/cell/metrics"])]
    first, last = rows[0], rows[-1]
    assert first["volume_change"] == 0.0 and first["area_change"] == 0.0 and first["energy_change"] == 0.0
    assert last["volume_change"] == pytest.approx(100 * (last["volume"] / first["volume"] - 1), rel=1e-12)
    assert last["area_change"] == pytest.approx(100 * (last["area"] / first["area"] - 1), rel=1e-12)
    # P = 3 Σ A_i (Γ̄ − Γ_i) r̂_i / Σ A_i is Γ₁ for Γ = Γ₀ − Γ₁ p̂·r̂ (exact on the icosphere by symmetry)
    assert first["tension_polarity"] == pytest.approx(0.4, abs=1e-12)
    assert last["distance_to_target"] == pytest.approx(
        np.linalg.norm(np.array([12.0, 0, 0]) - [last["centroid_x"], last["centroid_y"], last["centroid_z"]]),
        rel=1e-12)


def test_y_ranges_include_zero_and_hide_round_off():
    flat = 1e-11 * np.sin(np.arange(50.0))                  # a conserved quantity's relative change
    assert y_range(flat, "percent") == pytest.approx((-1.1 * MIN_PERCENT, 1.1 * MIN_PERCENT))   # 5 % of the span
    speed = 0.16 + 1e-13 * np.cos(np.arange(50.0))
    lo, hi = y_range(speed, "positive")
    assert lo == 0.0 and hi == pytest.approx(0.168)
    assert y_range(np.array([-3.0, 2.0]), "percent") == pytest.approx((-3.25, 2.25))
    uniform = np.abs(1e-16 * np.sin(np.arange(50.0)))     # a uniform cell's tension polarity (plates, adhesion)
    assert y_range(uniform, "polarity") == pytest.approx((0.0, 1.05 * MIN_POLARITY))
    assert y_range(np.array([0.0, 0.4]), "polarity") == pytest.approx((0.0, 0.42))


# -- Foxglove ------------------------------------------------------------------------------------
def _quat_rotate(q, v):
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_foxglove_scene_has_target_arrows_and_the_same_colours(rl_episode):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader
    from cellenv.recording import rawstate
    _, mcap, facts = rl_episode
    lo, hi = facts["bounds"]
    table = colormap.table("RdBu_r")
    R = None
    with open(mcap, "rb") as fh:
        msgs = list(make_reader(fh).iter_messages(topics=[MESH_TOPIC, STATE_TOPIC]))
    states = {m.sequence: rawstate.decode(m.data) for _, c, m in msgs if c.topic == STATE_TOPIC}
    longest = 0.0
    for _, c, m in msgs:
        if c.topic != MESH_TOPIC:
            continue
        st = states[m.sequence]
        if R is None:
            R = 0.5 * float(np.ptp(st.vertices, axis=0).max())
        ent = {e.id: e for e in SceneUpdate.FromString(m.data).entities}
        assert {"membrane", "velocity", "centroid", "target"} <= set(ent)
        sph = ent["target"].spheres[0]
        assert [sph.pose.position.x, sph.pose.position.y, sph.pose.position.z] == list(facts["target"])
        assert sph.size.x == sph.size.y == sph.size.z == 2 * facts["target_radius"]
        label = ent["target"].texts[0]                                        # on the target, no pin above it
        assert label.text == "target" and not ent["target"].lines
        assert [label.pose.position.x, label.pose.position.y, label.pose.position.z] == list(facts["target"])
        colors = np.array([(k.r, k.g, k.b) for k in ent["membrane"].triangles[0].colors])
        levels = np.clip((st.tension - lo) * (255 / (hi - lo)) + 0.5, 0, 255).astype(int)
        assert np.array_equal(colors, table[levels])
        arrows = ent["velocity"].arrows
        k = -(-len(st.vertices) // 128)
        v = st.velocities[::k]
        assert len(arrows) == int((np.linalg.norm(v, axis=1) > 0).sum())
        for a, vel in zip(arrows, v):
            L = a.shaft_length + a.head_length
            longest = max(longest, L)
            assert L <= FRACTION * R * (1 + 1e-12) and a.head_diameter > a.shaft_diameter > 0
            q = (a.pose.orientation.x, a.pose.orientation.y, a.pose.orientation.z, a.pose.orientation.w)
            assert _quat_rotate(q, np.array([1.0, 0, 0])) == pytest.approx(vel / np.linalg.norm(vel), abs=1e-12)
    assert longest == pytest.approx(FRACTION * R, rel=1e-12)


# -- render() --------------------------------------------------------------------------------------
def test_render_and_recordings_use_matplotlibs_table():
    from matplotlib import colormaps
    from cellenv.envs import render
    mpl = colormaps["RdBu_r"].resampled(256)(np.arange(256))[:, :3]
    assert np.array_equal(render._LUT, mpl) and np.array_equal(colormap.table("RdBu_r"), mpl)
    packed = colormap.rgba32("RdBu_r")
    assert np.array_equal(np.stack([(packed >> s) & 255 for s in (24, 16, 8)], axis=1), np.round(mpl * 255))


def test_render_colours_follow_the_codec_range():
    env = gym.make(ENV_ID, render_mode="rgb_array", render_size=(96, 96))
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0, 0.0], np.float32))
    img = env.render().astype(float)
    # the low-tension front (blue) and the high-tension rear (red) both show
    assert ((img[..., 2] - img[..., 0]) > 80).sum() > 50 and ((img[..., 0] - img[..., 2]) > 80).sum() > 50
    env.close()


# -- bad input ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, words", [
    ({"tension_range": (1.0, 1.0)}, ["tension_range = (1.0, 1.0)", "lo < hi"]),
    ({"tension_range": (0.0, float("nan"))}, ["tension_range", "finite"]),
    ({"color_by": "pressure"}, ["color_by 'pressure'", "tension, regulator"]),
    ({"arrow_fraction": 0.0}, ["arrow_fraction 0.0", "> 0"]),
    ({"target": (1.0, 2.0)}, ["target (1.0, 2.0)", "(x, y, z)"]),
    ({"target_radius": -1.0}, ["target_radius -1.0", "> 0"]),
])
def test_recorder_view_options_are_checked(tmp_path, kw, words):
    from cellenv.recording import Recorder
    with pytest.raises(ValueError) as e:
        Recorder(rrd=tmp_path / "x.rrd", **kw)
    assert all(w in str(e.value) for w in words), str(e.value)
    assert not (tmp_path / "x.rrd").exists()


# -- meshio and ParaView ---------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".vtu", ".ply", ".obj", ".off"])
def test_mesh_round_trip_feeds_a_simulation(tmp_path, suffix):
    from cellenv.export import read_mesh, write_mesh
    m = solver.icosphere(2, 10.0)
    X, F = np.asarray(m.vertices), np.asarray(m.faces)
    write_mesh(tmp_path / f"cell{suffix}", X, F)
    Y, G = read_mesh(tmp_path / f"cell{suffix}")
    assert np.array_equal(G, F)
    assert np.allclose(Y, X, rtol=0, atol=1e-5 if suffix in (".obj", ".off") else 0)   # text formats round
    sim = solver.Simulation(solver.preset("migration", level=2), mesh=(Y, G))
    assert sim.mesh.n_vertices == len(X)


def test_read_mesh_names_the_file_and_the_problem(tmp_path):
    import meshio
    from cellenv.export import read_mesh
    with pytest.raises(ValueError, match="does not exist"):
        read_mesh(tmp_path / "none.ply")
    quads = tmp_path / "quads.vtu"
    meshio.write(quads, meshio.Mesh(np.eye(4, 3), [("quad", np.array([[0, 1, 2, 3]]))]))
    with pytest.raises(ValueError, match=r"quads\.vtu.*\['quad'\].*triangles only"):
        read_mesh(quads)
    junk = tmp_path / "junk.ply"
    junk.write_text("not a mesh")
    with pytest.raises(ValueError, match="junk.ply.*cannot be read"):
        read_mesh(junk)


def test_paraview_series_holds_every_frame_exactly(scripted_run, tmp_path):
    import meshio
    from cellenv.export import export_paraview
    _, mcap, _ = scripted_run
    tr = load_trajectory(mcap)
    pvd = export_paraview(tr, tmp_path / "pv", every=4)
    ds = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    frames = sorted(set(range(0, len(tr), 4)) | {len(tr) - 1})
    assert [float(d.get("timestep")) for d in ds] == [float(tr.time[i]) for i in frames]
    for d, i in zip(ds, frames):
        m = meshio.read(pvd.parent / d.get("file"))
        assert np.array_equal(m.points, tr.vertices[i]) and np.array_equal(m.cells_dict["triangle"], tr.faces[i])
        assert np.array_equal(m.point_data["tension"], tr.tension[i])
        assert np.array_equal(m.point_data["velocity"], tr.velocities[i])
    with pytest.raises(ValueError, match="every = 0 is invalid"):
        export_paraview(tr, tmp_path / "pv2", every=0)


def test_cli_run_paraview_and_export(tmp_path):
    from cellenv.cli import main
    assert main(["run", "migration", "--out", str(tmp_path / "d"), "--steps", "20", "--every", "5", "--quiet",
                 "--set", "level=2", "--paraview"]) == 0
    pvd = tmp_path / "d" / "paraview" / "run.pvd"
    assert len(ET.parse(pvd).getroot().find("Collection").findall("DataSet")) == 5
    assert main(["export", str(tmp_path / "d" / "run.rrd"), "--paraview", str(tmp_path / "x")]) == 0
    assert (tmp_path / "x" / "run.pvd").exists()
    assert main(["export", str(tmp_path / "missing.mcap"), "--paraview", str(tmp_path / "y")]) == 2


# -- the regulator (a per-vertex field frames may carry: Frame.regulator) ------------------------------
def test_regulator_colours_and_polarity_when_frames_carry_one(tmp_path, monkeypatch):
    """Frames carrying ``regulator`` c = 1 + ε p̂·r̂ (attached as the writer decodes them) are coloured
    by it on viridis over the fixed range [0, 3] (c − 1 ∈ [−1, 2], where tanh(c − 1) sets the tension)
    and plotted as |Σ c A r̂| / Σ c A = ε/3."""
    from cellenv.recording import Recorder, writer
    eps = 0.3
    decode = writer.rawstate.decode

    def with_regulator(raw):
        f = decode(raw)
        r = f.vertices - f.vertices.mean(axis=0)
        f.regulator = 1.0 + eps * r[:, 0] / np.linalg.norm(r, axis=1)
        return f

    monkeypatch.setattr(writer.rawstate, "decode", with_regulator)
    sim = solver.Simulation(solver.preset("migration", level=2))
    with Recorder(rrd=tmp_path / "r.rrd", mcap=tmp_path / "r.mcap", scene=sim.scene, backend="thread",
                  color_by="regulator") as rec:
        for _ in range(3):
            rec.record_simulation(sim)
            sim.step(2)
    s = view_summary(tmp_path / "r.rrd")
    assert s["field"] == "regulator" and s["colormap"] == "viridis"
    assert s["range"] == pytest.approx((0.0, 3.0), rel=1e-12)
    import json
    from mcap.reader import make_reader
    with open(tmp_path / "r.mcap", "rb") as fh:
        first = json.loads(next(m for _, _, m in make_reader(fh).iter_messages(topics=["/cell/metrics"])).data)
    assert first["regulator_polarity"] == pytest.approx(eps / 3, abs=1e-12)


def test_vtk_reads_the_series_files(scripted_run, tmp_path):
    """VTK's own XML reader (the one ParaView uses for .vtu) reads the frames: triangles (cell type 5)
    and the per-vertex arrays.  Skipped where the vtk package is not installed (it is no dependency)."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy
    from cellenv.export import export_paraview
    tr = load_trajectory(scripted_run[1])
    pvd = export_paraview(tr, tmp_path / "pv", every=10)
    last = ET.parse(pvd).getroot().find("Collection").findall("DataSet")[-1]
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(pvd.parent / last.get("file")))
    r.Update()
    grid = r.GetOutput()
    assert grid.GetNumberOfCells() == len(tr.faces[-1]) and {grid.GetCellType(i) for i in range(3)} == {5}
    assert np.array_equal(vtk_to_numpy(grid.GetPoints().GetData()), tr.vertices[-1])
    assert np.array_equal(vtk_to_numpy(grid.GetPointData().GetArray("velocity")), tr.velocities[-1])
