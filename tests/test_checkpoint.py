"""Checkpoint and resume (solver/checkpoint.py): a resumed run is bitwise identical."""
import json
import os

import numpy as np
import pytest

from solver import Simulation, VertexTension, preset
from solver.checkpoint import CheckpointError, save


def _resume_matches(scene, tmp_path, before=30, after=60, setup=None, **kw):
    a = Simulation(scene, **kw)
    if setup:
        setup(a)
    a.step(before)
    path = a.save_checkpoint(tmp_path / "run")
    a.step(after)
    b = Simulation.from_checkpoint(path)
    b.step(after)
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert np.array_equal(a.faces, b.faces)
    assert a.time == b.time and a.step_count == b.step_count and a.dt == b.dt
    assert np.array_equal(a.dt_history, b.dt_history)
    assert np.array_equal(a.velocities, b.velocities)
    return a, b


def test_explicit_migration_resumes_bitwise(tmp_path):
    _resume_matches(preset("migration"), tmp_path)


def test_semi_implicit_viscous_adaptive_run_resumes_bitwise(tmp_path):
    scene = preset("migration", stepper="semi-implicit", dt_control="error", dt_tolerance=1e-4,
                   eta_s=1.0, zeta_s=1.0, dt=2.0)
    a, b = _resume_matches(scene, tmp_path, before=12, after=20)
    assert len(set(a.dt_history[:, 1])) > 1                  # dt really adapted


def test_remeshing_run_resumes_bitwise_across_passes(tmp_path):
    scene = preset("migration", mesh_motion="lagrangian", remesh=True, l_d=1.5, remesh_lambda=0.1,
                   duration=30.0)
    a, b = _resume_matches(scene, tmp_path, before=150, after=600)
    assert len(a.remesh_history) >= 3 and len(b.remesh_history) >= 2


def test_vertex_tension_and_monitor_state_are_restored(tmp_path):
    def setup(sim):
        x = np.asarray(sim.vertices)
        sim.set_tension(VertexTension(1.0 - 0.3 * x[:, 0] / np.linalg.norm(x, axis=1)))
    a, b = _resume_matches(preset("migration"), tmp_path, setup=setup)
    assert isinstance(b.tension, VertexTension) and b.monitor.passive is False


def test_rng_state_round_trips(tmp_path):
    sim = Simulation(preset("migration", level=2))
    rng = np.random.default_rng(1234)
    rng.standard_normal(17)
    path = save(sim, tmp_path / "c.npz", rng=rng)
    expected = rng.standard_normal(5)
    _, rng2 = Simulation.from_checkpoint(path, return_rng=True)
    assert np.array_equal(rng2.standard_normal(5), expected)


def test_checkpoint_holds_no_pickle(tmp_path):
    path = save(Simulation(preset("migration", level=2)), tmp_path / "c")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
    assert meta["format"] == "cellenv-checkpoint" and meta["scene"]["name"] == "migration"


def test_bad_checkpoints_are_named(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        Simulation.from_checkpoint(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(CheckpointError, match="text.npz"):
        Simulation.from_checkpoint(tmp_path / "text.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a cellenv checkpoint"):
        Simulation.from_checkpoint(tmp_path / "foreign.npz")
    path = save(Simulation(preset("migration", level=2)), tmp_path / "v")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta["version"] = 99
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v99.npz", **arrays)
    with pytest.raises(CheckpointError, match="version 99"):
        Simulation.from_checkpoint(tmp_path / "v99.npz")


def test_unsavable_state_is_refused_and_nothing_is_written(tmp_path):
    sim = Simulation(preset("migration", level=2), flow=lambda x: np.zeros_like(x))
    with pytest.raises(CheckpointError, match="flow"):
        save(sim, tmp_path / "c")
    with pytest.raises(CheckpointError, match="does not exist"):
        save(Simulation(preset("migration", level=2)), tmp_path / "no" / "such" / "c")
    assert os.listdir(tmp_path) == []


def test_checkpoint_gets_ordinary_file_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        path = save(Simulation(preset("migration", level=2)), tmp_path / "c")
    finally:
        os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o644
