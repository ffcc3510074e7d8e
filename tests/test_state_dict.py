"""Simulation.state_dict() / from_state_dict(): the run's state as one object, continued bitwise in memory
(the checkpoint file is this object plus a checked header, tests/test_checkpoint.py)."""
import numpy as np
import pytest

import solver


@pytest.mark.parametrize("over", [
    dict(stepper="semi-implicit", remesh=True, remesh_every=3),
    dict(eta_s=1.0, zeta_s=1.0, dt_control="error"),
])
def test_state_dict_round_trip_continues_bitwise(over):
    scene = solver.preset("migration", level=2, **over)
    a = solver.Simulation(scene)
    a.run(steps=7)
    state = a.state_dict()
    x_saved = state["arrays"]["vertices"].copy()
    b = solver.Simulation.from_state_dict(state)
    a.run(steps=7)
    b.run(steps=7)
    assert np.array_equal(state["arrays"]["vertices"], x_saved)     # a copy, not a view of the run
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.dt_history, b.dt_history) and a.time == b.time and a.step_count == b.step_count
    assert a.energies == b.energies


def test_state_dict_is_plain_json_and_arrays():
    import json
    state = solver.Simulation(solver.preset("migration", level=1)).state_dict()
    json.dumps(state["meta"])
    assert all(isinstance(v, np.ndarray) and v.dtype.kind in "fi" for v in state["arrays"].values())
    assert state["meta"]["scene"] == solver.preset("migration", level=1).to_dict()
