"""The external flow (FlowNavigation-v0) and the regulator (SelfPolarizingCell-v0) in recordings made by
RecordTrajectory: stored exactly in MCAP and in the .rrd, read back to numpy equal to what the env had,
drawn (flow arrows in both viewers, the regulator as the membrane's colour) and refused when malformed."""

import gymnasium as gym
import numpy as np
import pytest

import cellenv  # noqa: F401
import solver
from cellenv.envs.cell_migration import CellMigrationEnv
from cellenv.envs.self_polarizing import SelfPolarizingCellEnv
from cellenv.recording import Recorder, RecordTrajectory, load_trajectory, rawstate
from cellenv.recording.arrows import flow_velocity, linear_flow_params
from cellenv.recording.errors import NonFiniteFrameError
from cellenv.recording.frame import Frame
from cellenv.recording.mcap_sink import MESH_TOPIC
from cellenv.recording.protowire import WireError
from cellenv.recording.rerun_sink import FLOW_ENTITY
from cellenv.recording.view_check import view_summary
from cellenv.recording.wrapper import regulator_colour_range


def _episode(env_id, out, steps, seed=2, options=None, **kwargs):
    recorder_options = kwargs.pop("recorder_options", {})
    env = RecordTrajectory(gym.make(env_id, **kwargs), out, instance="t", backend="thread", **recorder_options)
    obs, info = env.reset(seed=seed, options=options)
    infos = [info]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        infos.append(info)
        if term or trunc:
            break
    env.close()
    files = {p.rsplit(".", 1)[1]: p for p in env.files}
    return env, infos, files


@pytest.fixture(scope="module")
def flow_episode(tmp_path_factory):
    """6 actions of FlowNavigation-v0 with shear (the flow differs from point to point)."""
    env, infos, files = _episode("cellenv/FlowNavigation-v0", tmp_path_factory.mktemp("flow"), 6,
                                 shear_fraction=1.0)
    base = env.unwrapped
    assert base.shear_rate > 0
    return base.flow, infos, files


@pytest.fixture(scope="module")
def selfpol_episode(tmp_path_factory):
    env, infos, files = _episode("cellenv/SelfPolarizingCell-v0", tmp_path_factory.mktemp("selfpol"), 5,
                                 recorder_options={"color_by": "regulator"})
    return env.unwrapped, infos, files


# -- the flow ------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["mcap", "rrd"])
def test_the_recorded_flow_reads_back_equal_to_the_envs(flow_episode, fmt):
    flow, infos, files = flow_episode
    tr = load_trajectory(files[fmt])
    assert len(tr) == len(infos) and tr.has_flow.all()
    assert tr.flow.shape == (len(tr), 15) and tr.flow.dtype == np.float64
    for i, info in enumerate(infos):
        assert np.array_equal(tr.flow_drift[i], flow.u) and np.array_equal(tr.flow_drift[i], info["flow_drift"])
        assert np.array_equal(tr.flow_gradient[i], flow.gradient)
        assert np.array_equal(tr.flow_origin[i], flow.origin)
        # u_e at the centroid, computed from the file, is the env's info["flow"] bit for bit
        assert np.array_equal(tr.flow_velocity(i, info["centroid"])[0], info["flow"])
    X = infos[-1]["vertices"]
    assert np.array_equal(tr.flow_velocity(len(tr) - 1, X), flow.velocity(X))


def test_flow_arrows_are_drawn_in_rerun_around_the_cell(flow_episode):
    flow, infos, files = flow_episode
    s = view_summary(files["rrd"])
    R = 10.0
    assert s["flow_logs"] >= 1 and s["flow_arrows"] >= 20
    assert s["flow_spacing"] == pytest.approx(0.4 * R, rel=0.05)     # R of the first (perturbed) frame
    # the first flow's fastest arrow is 0.8 lattice spacings: visible next to a 10 l cell, no longer
    assert 0.2 < s["longest_flow_arrow_over_R"] < 0.5
    from rerun.chunk import RrdReader
    rows = [ch.to_record_batch() for ch in RrdReader(str(files["rrd"])).stream() if ch.entity_path == "/" + FLOW_ENTITY]
    rb = rows[0]
    o = np.asarray(rb.column("Arrows3D:origins")[0].values.flatten(), dtype=float).reshape(-1, 3)
    v = np.asarray(rb.column("Arrows3D:vectors")[0].values.flatten(), dtype=float).reshape(-1, 3)
    u = flow.velocity(o)
    assert np.allclose(v, s["flow_arrow_scale"] * u, rtol=1e-5, atol=1e-5)      # float32 arrows
    d = np.linalg.norm(o - infos[0]["centroid"], axis=1)
    assert d.min() >= 1.14 * R and d.max() <= 2.7 * R          # around the cell, outside its membrane


def test_flow_arrows_in_the_foxglove_scene(flow_episode):
    """Entity ``flow`` of every scene update: teal arrows at lattice points, as long as the legend's
    scale × the flow's speed there."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader
    flow, _, files = flow_episode
    with open(files["mcap"], "rb") as fh:
        reader = make_reader(fh)
        legend = next(m.metadata for m in reader.iter_metadata() if m.name == "cellenv.legend")
        msgs = [m for _, _, m in reader.iter_messages(topics=[MESH_TOPIC])]
    scale = float(legend["flow_arrow_scale"])
    assert msgs and scale > 0
    for m in msgs:
        ent = {e.id: e for e in SceneUpdate.FromString(m.data).entities}
        assert "flow" in ent and len(ent["flow"].arrows) >= 20
        for a in ent["flow"].arrows[:5]:
            p = np.array([a.pose.position.x, a.pose.position.y, a.pose.position.z])
            speed = float(np.linalg.norm(flow.velocity(p[None])[0]))
            assert a.shaft_length + a.head_length == pytest.approx(scale * speed, rel=1e-12)
            assert (a.color.r, a.color.g, a.color.b) == pytest.approx((0.0, 0.75, 0.69))


def test_to_rerun_keeps_the_flow_and_its_arrows(flow_episode, tmp_path):
    from cellenv.cli.replay import to_rerun
    flow, _, files = flow_episode
    to_rerun(files["mcap"], tmp_path / "c.rrd")
    tr = load_trajectory(tmp_path / "c.rrd")
    assert np.array_equal(tr.flow, load_trajectory(files["rrd"]).flow)
    s = view_summary(tmp_path / "c.rrd")
    assert s["flow_logs"] >= 1 and s["flow_arrows"] >= 20


def test_a_run_without_flow_records_none(tmp_path):
    env, infos, files = _episode("cellenv/CellMigration-v0", tmp_path, 2)
    for fmt in ("mcap", "rrd"):
        tr = load_trajectory(files[fmt])
        assert not tr.has_flow.any() and np.isnan(tr.flow).all()
        with pytest.raises(ValueError, match="carries no external flow"):
            tr.flow_velocity(0, [0.0, 0.0, 0.0])
    s = view_summary(files["rrd"])
    assert s["flow_logs"] == 0 and s["flow_arrows"] == 0


def test_record_simulation_stores_the_scenes_shear_flow(tmp_path):
    sim = solver.Simulation(solver.preset("shear", level=2))
    with Recorder(mcap=tmp_path / "s.mcap", rrd=tmp_path / "s.rrd", scene=sim.scene, backend="thread") as rec:
        for _ in range(2):
            rec.record_simulation(sim)
            sim.step(1)
    want = np.zeros(15)
    want[3 + 2] = sim.scene.shear_rate               # G = q e_x e_zᵀ, x₀ = 0
    for fmt in ("mcap", "rrd"):
        tr = load_trajectory(tmp_path / f"s.{fmt}")
        assert np.array_equal(tr.flow, np.tile(want, (len(tr), 1)))
        X = tr.vertices[0]
        assert np.allclose(tr.flow_velocity(0, X), sim.flow.velocity(X), rtol=0, atol=1e-15)
    # drawn in the shear plane x–z (the horizontal plane through the centroid would show zeros)
    from rerun.chunk import RrdReader
    rb = next(ch.to_record_batch() for ch in RrdReader(str(tmp_path / "s.rrd")).stream()
              if ch.entity_path == "/" + FLOW_ENTITY)
    o = np.asarray(rb.column("Arrows3D:origins")[0].values.flatten(), dtype=float).reshape(-1, 3)
    assert np.ptp(o[:, 1]) == 0 and np.ptp(o[:, 2]) > 30
    assert 0.2 < view_summary(tmp_path / "s.rrd")["longest_flow_arrow_over_R"] < 0.5


def test_linear_flow_params_of_the_solvers_flows():
    from solver.physics.flows import CallableFlow, LinearFlow, NoFlow, ShearFlow, UniformFlow
    G = np.arange(9.0).reshape(3, 3)
    lf = LinearFlow([1.0, 2.0, 3.0], G, origin=[4.0, 5.0, 6.0])
    p = linear_flow_params(lf)
    assert np.array_equal(p, np.r_[1.0, 2.0, 3.0, G.ravel(), 4.0, 5.0, 6.0])
    X = np.random.default_rng(0).standard_normal((7, 3))
    assert np.array_equal(flow_velocity(p, X), lf.velocity(X))
    assert np.array_equal(flow_velocity(linear_flow_params(UniformFlow([0.1, 0, 0])), X), UniformFlow([0.1, 0, 0]).velocity(X))
    assert np.array_equal(flow_velocity(linear_flow_params(ShearFlow(0.3)), X), ShearFlow(0.3).velocity(X))
    assert linear_flow_params(NoFlow()) is None and linear_flow_params(None) is None
    assert linear_flow_params(CallableFlow(lambda X: X), strict=False) is None
    with pytest.raises(ValueError, match="flow = CallableFlow is invalid: allowed is None, a linear flow"):
        linear_flow_params(CallableFlow(lambda X: X))


@pytest.mark.parametrize("flow, kind, words", [
    ([1.0, 2.0], ValueError, ["flow = [1.0, 2.0] is invalid", "15 finite numbers"]),
    ("east", ValueError, ["flow = 'east' is invalid", "LinearFlow"]),
    (np.r_[np.nan, np.zeros(14)], NonFiniteFrameError, ["flow"]),
])
def test_bad_flow_is_refused_naming_the_field(tmp_path, flow, kind, words):
    sim = solver.Simulation(solver.preset("migration", level=1))
    with Recorder(mcap=tmp_path / "b.mcap", scene=sim.scene, backend="thread") as rec:
        with pytest.raises(kind) as e:
            rec.record(time=0.0, step=0, vertices=sim.vertices, faces=sim.faces, flow=flow)
        rec.record(time=0.0, step=0, vertices=sim.vertices, faces=sim.faces)     # still usable
    for w in words:
        assert w in str(e.value)
    assert len(load_trajectory(tmp_path / "b.mcap")) == 1


def test_rawstate_round_trips_the_flow_and_refuses_a_wrong_length():
    X = np.zeros((4, 3))
    flow = np.arange(15.0) / 7
    f = Frame(time=0.5, step=3, vertices=X, faces=np.array([[0, 1, 2], [0, 2, 3]], "<u4"), flow=flow)
    back = rawstate.decode(b"".join(bytes(p) for p in rawstate.encode(f, include_faces=True)))
    assert np.array_equal(back.flow, flow)
    from cellenv.recording import protowire as pw
    bad = b"".join(bytes(p) for p in rawstate.encode(Frame(time=0.0, step=0, vertices=X), include_faces=False))
    bad += pw.field_len(17, np.zeros(3).tobytes())
    with pytest.raises(WireError, match="3 flow values"):
        rawstate.decode(bad)


# -- the regulator -----------------------------------------------------------------------------------
def test_the_recorded_regulator_reads_back_equal_to_the_envs(selfpol_episode):
    base, infos, files = selfpol_episode
    mc, rr = load_trajectory(files["mcap"]), load_trajectory(files["rrd"])
    assert len(mc) == len(rr) == len(infos)
    for i, info in enumerate(infos):
        assert np.array_equal(mc.regulator[i], info["regulator"])                       # float64, exact
        assert np.array_equal(rr.regulator[i], info["regulator"].astype(np.float32).astype(np.float64))
    assert not mc.has_flow.any()


def test_the_regulator_colours_the_membrane_over_the_profiles_range(selfpol_episode):
    base, infos, files = selfpol_episode
    s = view_summary(files["rrd"])
    lo, hi = regulator_colour_range(*base.profile)
    assert s["field"] == "regulator" and s["colormap"] == "viridis"
    assert s["range"] == pytest.approx((lo, hi), abs=0)
    assert 0.0 < lo < float(np.min(base.profile[1])) < hi < float(np.max(base.profile[1]))
    assert s["colour_levels"][2] >= 100                  # front to rear: the map is in use, not one colour
    meta = load_trajectory(files["mcap"]).metadata
    assert meta["view"]["color_by"] == "regulator" and meta["view"]["regulator_range"] == [lo, hi]


def test_selfpol_tension_colouring_spans_what_the_regulator_reaches(tmp_path):
    """Default colouring (tension) of a SelfPolarizingCell recording: Γ₀ ± (ΔΓ + Γ_a), not the codec's Γ₀ ± ΔΓ,
    which the regulator's own tension would saturate."""
    env, infos, files = _episode("cellenv/SelfPolarizingCell-v0", tmp_path, 1)
    base = env.unwrapped
    s = view_summary(files["rrd"])
    gain = base.scene.regulator_gain
    assert s["field"] == "tension"
    assert s["range"] == pytest.approx((base.codec.bounds[0] - gain, base.codec.bounds[1] + gain), abs=1e-15)
    assert s["end_colour_fraction"] < 0.05
    assert load_trajectory(files["mcap"]).regulator[0] is not None     # still stored


def test_bad_regulator_range_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"regulator_range = \(2.0, 1.0\) is invalid: allowed is \(lo, hi\)"):
        Recorder(mcap=tmp_path / "x.mcap", regulator_range=(2.0, 1.0), backend="thread")


# -- the step hooks ----------------------------------------------------------------------------------
def test_selfpolarizing_overrides_the_hooks_not_step_or_reset_body():
    assert "step" not in SelfPolarizingCellEnv.__dict__
    for hook in ("_apply_action", "_action_effort", "_terminal_bonus", "_task_info", "_reset_options",
                 "_new_simulation"):
        assert hook in SelfPolarizingCellEnv.__dict__ and hook in CellMigrationEnv.__dict__


def test_selfpolarizing_reward_is_progress_minus_the_added_patterns_cost(tmp_path):
    """The hooks give SelfPolarizingCell's reward: progress/R − cost·mean((δΓ/ΔΓ)²)·Δt (δΓ the added
    pattern at the new vertices), and the success bonus on reaching the target."""
    env = gym.make("cellenv/SelfPolarizingCell-v0", action_cost=0.5, info_arrays=True)
    base = env.unwrapped
    obs, info = env.reset(seed=1, options={"polarity": [1.0, 0.0, 0.0], "target": [1.4, 0.0, 0.0]})
    a = np.array([1.0, 0.0, 0.0], np.float32)
    done, d_prev, t_prev = False, info["distance"], info["time"]
    while not done:
        obs, r, term, trunc, info = env.step(a)
        X, c = info["vertices"], info["centroid"]
        dg = base.codec.decode(a)
        out = np.empty(len(X))
        dg.evaluate(X, c, out)
        effort = float(np.mean(((out - base.codec.gamma0) / base.codec.max_delta) ** 2))
        want = (d_prev - info["distance"]) / base.radius - 0.5 * effort * (info["time"] - t_prev)
        assert r == pytest.approx(want + (base.success_bonus if term else 0.0), rel=1e-12, abs=1e-15)
        d_prev, t_prev, done = info["distance"], info["time"], term or trunc
    assert term and info["is_success"]


def test_flow_arrows_lie_horizontal_unless_only_the_shear_plane_shows_the_flow():
    from cellenv.recording.arrows import FlowArrows
    drift_and_weak_shear = np.r_[0.1, 0.0, -0.02, (0.0008 * np.outer([0.3, 0.5, 0.8], [0.8, -0.6, 0.0])).ravel(),
                                 np.zeros(3)]
    o, v, changed = FlowArrows().arrows(drift_and_weak_shear, np.zeros(3), 10.0)
    assert changed and np.ptp(o[:, 2]) == 0 and len(o) >= 40
    assert np.linalg.norm(v, axis=1).max() == pytest.approx(0.8 * 4.0)       # 0.8 spacings for the fastest
    assert FlowArrows().arrows(None, np.zeros(3), 10.0) is None
    shear = np.zeros(15)
    shear[5] = 0.0017                                                        # u = (q z, 0, 0)
    fa = FlowArrows()
    o, v, _ = fa.arrows(shear, np.zeros(3), 10.0)
    assert np.ptp(o[:, 1]) == 0 and np.ptp(o[:, 2]) > 30                     # the x–z plane
    assert np.linalg.norm(o, axis=1).min() >= 11.5                           # none inside the membrane
    assert fa.arrows(shear, [0.1, 0.0, 0.0], 10.0)[2] is False               # same grid cell: not redrawn
    assert fa.arrows(shear, [4.0, 0.0, 0.0], 10.0)[2] is True                # the next one: redrawn
