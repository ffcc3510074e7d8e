"""Checkpoints as untrusted files: every tampered or broken header raises CheckpointError naming the
field; a Lagrangian + remeshing run resumes bitwise; the dt history stays bounded."""
import json
import zipfile

import numpy as np
import pytest

import solver
from solver import Simulation, preset
from solver.checkpoint import CheckpointError, CheckpointVersionWarning
from solver.stepping.dt_history import DtHistory


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A migration run saved after 20 steps: (path, header, arrays)."""
    d = tmp_path_factory.mktemp("ckpt")
    sim = Simulation(preset("migration"))
    sim.step(20)
    path = sim.save_checkpoint(d / "run.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return path, json.loads(str(arrays.pop("meta"))), arrays


def _write(path, meta, arrays):
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


def _tampered(saved, tmp_path, edit=None, drop=None, raw=None):
    _, meta, arrays = saved
    meta = json.loads(json.dumps(meta))
    arrays = dict(arrays)
    if edit:
        edit(meta)
    if drop:
        arrays.pop(drop)
    out = tmp_path / "bad.npz"
    if raw is not None:
        np.savez(out, **arrays, meta=np.array(raw))
        return out
    return _write(out, meta, arrays)


def test_untouched_checkpoint_loads(saved):
    sim = Simulation.from_checkpoint(saved[0])
    assert sim.step_count == 20


@pytest.mark.parametrize("field, value", [
    ("dt", -1.0), ("dt", 0.0), ("dt", float("nan")), ("dt", float("inf")), ("step_count", -5),
    ("step_count", 1.5), ("time", float("nan")), ("time", -1.0), ("dt_max", "0.1"), ("tension_on", 1),
    ("rng_kind", "seed"), ("length_scale", 0.0), ("version", 99),
])
def test_out_of_range_header_fields_are_named(saved, tmp_path, field, value):
    def edit(m):
        m[field] = value
    # NaN/inf through json.dumps become the NaN/Infinity literals a hand edit would write
    with pytest.raises(CheckpointError, match=field):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit))


@pytest.mark.parametrize("key", ["dt", "scene", "tension", "monitor", "fingerprint", "package_version"])
def test_missing_header_keys_are_named(saved, tmp_path, key):
    with pytest.raises(CheckpointError, match=f"header.{key}"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, lambda m: m.pop(key)))


@pytest.mark.parametrize("name", ["v_prev", "vertices", "faces", "dt_history", "tension_direction"])
def test_missing_arrays_are_named(saved, tmp_path, name):
    with pytest.raises(CheckpointError, match=f"arrays.{name}"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, drop=name))


def test_missing_v_prev_is_refused_even_when_the_header_does_not_list_it(saved, tmp_path):
    def edit(m):
        m["arrays"].remove("v_prev")
    with pytest.raises(CheckpointError, match="arrays.v_prev"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit, drop="v_prev"))


@pytest.mark.parametrize("field, value", [("gamma1", 0.8), ("level", 4), ("stepper", "semi-implicit"),
                                          ("xi", 1.0)])
def test_edited_scene_fields_disagree_with_the_fingerprint(saved, tmp_path, field, value):
    def edit(m):
        m["scene"][field] = value
    with pytest.raises(CheckpointError, match="header.scene"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit))


def test_edited_tension_disagrees_with_the_fingerprint(saved, tmp_path):
    def edit(m):
        m["tension"]["gamma1"] = 0.1
    with pytest.raises(CheckpointError, match="header.tension"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit))


def test_unknown_scene_field_and_deep_or_non_dict_headers(saved, tmp_path):
    def edit(m):
        m["scene"]["nonsense"] = 1
    with pytest.raises(CheckpointError, match="header.scene.nonsense"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit))
    with pytest.raises(CheckpointError, match="header"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, raw="[1, 2]"))
    with pytest.raises(CheckpointError, match="nested"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, raw="[" * 100_000 + "]" * 100_000))
    with pytest.raises(CheckpointError, match="JSON"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, raw="{not json"))


def test_non_finite_and_out_of_range_arrays(saved, tmp_path):
    path, meta, arrays = saved
    x = arrays["vertices"].copy()
    x[3, 1] = np.nan
    with pytest.raises(CheckpointError, match="arrays.vertices"):
        Simulation.from_checkpoint(_write(tmp_path / "a.npz", meta, {**arrays, "vertices": x}))
    f = arrays["faces"].copy()
    f[0, 0] = len(x)
    with pytest.raises(CheckpointError, match="arrays.faces"):
        Simulation.from_checkpoint(_write(tmp_path / "b.npz", meta, {**arrays, "faces": f}))
    with pytest.raises(CheckpointError, match="arrays.v_prev"):
        Simulation.from_checkpoint(_write(tmp_path / "c.npz", meta, {**arrays, "v_prev": arrays["v_prev"][:-1]}))


def test_truncated_and_foreign_files(saved, tmp_path):
    data = open(saved[0], "rb").read()
    for cut in (10, len(data) // 2, len(data) - 5):
        p = tmp_path / f"cut{cut}.npz"
        p.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="cut"):
            Simulation.from_checkpoint(p)
    readme = tmp_path / "README.md"
    readme.write_text("# not a checkpoint\n")
    with pytest.raises(CheckpointError) as e:
        Simulation.from_checkpoint(readme)
    assert "allow_pickle" not in str(e.value) and "npz" in str(e.value)
    with pytest.raises(CheckpointError, match="directory"):
        Simulation.from_checkpoint(tmp_path)


def test_package_version_is_stored_and_a_different_one_warns(saved, tmp_path):
    assert saved[1]["package_version"] == solver.__version__

    def edit(m):
        m["package_version"] = "0.0.0-other"
    with pytest.warns(CheckpointVersionWarning, match="0.0.0-other"):
        Simulation.from_checkpoint(_tampered(saved, tmp_path, edit))


def test_lagrangian_remeshing_run_of_the_readme_resumes_bitwise(tmp_path):
    scene = preset("migration", mesh_motion="lagrangian", remesh=True, l_d=1.0, remesh_lambda=0.1)
    a = Simulation(scene)
    a.run(t_end=2.0)
    assert len(a.remesh_history) >= 2
    path = a.save_checkpoint(tmp_path / "lag")
    b = Simulation.from_checkpoint(path)
    n0 = len(a.remesh_history)
    a.run(t_end=5.0)
    b.run(t_end=5.0)
    assert len(b.remesh_history) == len(a.remesh_history) - n0 >= 2
    assert a.time == b.time and a.step_count == b.step_count
    assert np.array_equal(a.faces, b.faces)
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert np.array_equal(a.dt_history, b.dt_history) and a.dt_summary == b.dt_summary


def test_dt_history_is_bounded_and_its_summary_exact(tmp_path):
    scene = preset("migration", stepper="semi-implicit", dt_control="displacement", dt=1.0)
    full = Simulation(scene, dt_history_limit=None)
    short = Simulation(scene, dt_history_limit=5)
    full.step(30)
    short.step(30)
    h = full.dt_history
    assert len(h) == 30 and len(short.dt_history) == 5
    assert np.array_equal(short.dt_history, h[-5:])
    s = short.dt_summary
    assert s["count"] == 30 and s["min"] == h[:, 1].min() and s["max"] == h[:, 1].max()
    total = 0.0
    for dt in h[:, 1]:
        total += dt
    assert s["mean"] == total / 30 and s["kept"] == 5
    b = Simulation.from_checkpoint(short.save_checkpoint(tmp_path / "s"))
    assert b.dt_summary == s and np.array_equal(b.dt_history, short.dt_history)
    b.step(3)
    short.step(3)
    assert b.dt_summary == short.dt_summary and len(b.dt_history) == 5


def test_default_dt_history_limit_bounds_memory():
    h = DtHistory()
    for i in range(25_000):
        h.append(float(i), 0.5)
    assert len(h._rows) < 2 * h.limit and len(h.array()) == h.limit == 10_000
    assert h.summary()["count"] == 25_000 and h.array()[0, 0] == 15_000.0
    with pytest.raises(ValueError, match="dt_history_limit"):
        DtHistory(-1)


def test_tiny_radius_is_a_clear_error():
    with pytest.raises(ValueError, match="Scene.radius"):
        Simulation(preset("migration", radius=1e-300))
