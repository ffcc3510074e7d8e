"""The soft-law continuum contact angle (solver/validation/adhesion_profile.py, docs/theory/confinement.md
§5.4): its limits are Young–Dupré (δ → 0, first order) and the planar first integral's W_eff (a large drop,
the line-tension shift ∝ 1/a ∝ p)."""
import math

import pytest

from solver.validation.adhesion_profile import soft_contact_angle
from solver.validation.confinement_analytic import young_dupre_cos
from solver.walls.law import evaluate


def _deg(c):
    return math.degrees(math.acos(c))


def test_soft_angle_tends_to_young_dupre_at_first_order_in_the_range():
    W, p = 0.7, 0.15
    a = [soft_contact_angle(p, d, W, iterations=22)["angle_deg"] for d in (0.5, 0.25, 0.125)]
    young = _deg(young_dupre_cos(W))
    assert all(t < young for t in a) and a[0] < a[1] < a[2]          # the band's line tension: below, rising
    q = math.log2((a[1] - a[0]) / (a[2] - a[1]))
    assert 0.85 < q < 1.15
    limit = a[2] + (a[2] - a[1]) / (2 ** q - 1)
    assert limit == pytest.approx(young, abs=0.05)


def test_soft_angle_tends_to_the_planar_first_integral_as_the_drop_grows():
    """At fixed δ the shift below Young–Dupré at W_eff = −φ(d₀) is the band's line tension over the contact
    radius, so it halves with the pressure (the radius doubles)."""
    W, delta = 0.4, 1.0
    shift = []
    for p in (0.02, 0.01):
        r = soft_contact_angle(p, delta, W, iterations=22)
        w_eff = -float(evaluate([r["d0"]], delta, W)[0][0])
        assert r["radius"] == pytest.approx(2.0 / p)
        shift.append(_deg(young_dupre_cos(w_eff)) - r["angle_deg"])
    assert shift[1] > 0
    assert shift[0] / shift[1] == pytest.approx(2.0, abs=0.15)


@pytest.mark.parametrize("kw, field", [(dict(pressure=0.0), "pressure"), (dict(delta=-1.0), "delta"),
                                       (dict(adhesion=2.5), "adhesion"), (dict(pressure=float("nan")), "pressure")])
def test_bad_input_names_the_field(kw, field):
    args = {**dict(pressure=0.2, delta=1.0, adhesion=0.4), **kw}
    with pytest.raises(ValueError, match=field):
        soft_contact_angle(**args)
