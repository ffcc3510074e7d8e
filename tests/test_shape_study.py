"""examples/shape_study.py: the pattern actions and a short constant-pattern run."""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "shape_study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("shape_study", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["shape_study"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("shape_study", None)


def test_pattern_action_sets_one_coefficient(study):
    from cellenv.envs.actions import real_harmonic_index
    index = real_harmonic_index(3)
    a = study.pattern_action("Y20-", 0.5)
    assert a.shape == (15,) and a[index.index((2, 0))] == -0.5 and np.count_nonzero(a) == 1
    assert study.pattern_action("Y2-1+", 1.0)[index.index((2, -1))] == 1.0
    assert study.pattern_action("Y33+", 1.0)[index.index((3, 3))] == 1.0


def test_gyration_aspect_of_an_ellipsoid(study):
    rng = np.random.default_rng(0)
    u = rng.standard_normal((4000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    assert study.gyration_aspect(u) == pytest.approx(1.0, abs=0.05)
    assert study.gyration_aspect(u * [2.0, 1.0, 1.0]) == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("mesh", ["remesh", "remesh-follow"])
def test_a_slack_pole_pattern_elongates_the_cell(study, mesh):
    res = study.run_case("Y20-", 1.0, mesh, t_end=6.0, every=2.0, steady_tol=0.01)
    assert res["failure"] is None and res["t_final"] >= 6.0
    r = [row["rmax_rmin"] for row in res["rows"]]
    assert r[0] == pytest.approx(1.0, abs=1e-6)                  # an exact sphere at t = 0
    assert all(b > a for a, b in zip(r, r[1:]))                  # elongating monotonically
    assert 1.05 < r[-1] < 1.5
