"""The regulator's well-posedness check at construction (docs/theory/regulator.md §2).

With friction only (η_s = ζ_s = 0) the Marangoni flow carries c up its own gradient with strength
Γ_a/ξ; above Γ_a = ξD that anti-diffusion beats D at every short wavelength, the model has no continuum
limit and the result depends on the mesh.  Such a scene warns (``solver.IllPosedWarning``) naming the
condition; the warning can be silenced; a well-posed scene does not warn.
"""
from __future__ import annotations

import warnings

import pytest

import solver
from solver.validation.analytic import regulator_growth_rate


def _scenes_warnings(**over):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        solver.preset("self-polarization", **over)
    return [w for w in caught if issubclass(w.category, solver.IllPosedWarning)]


def test_an_ill_posed_scene_warns_at_construction_naming_the_condition():
    # the case of the report: level 4, Γ_a = 0.4, D = 0.5, ξ = 0.5 (ξD = 0.25), friction only
    (w,) = _scenes_warnings(level=4, regulator_gain=0.4, regulator_diffusion=0.5, xi=0.5)
    text = str(w.message)
    for part in ("regulator_gain Γ_a = 0.4", "xi × regulator_diffusion", "0.25", "friction only",
                 "anti-diffusive", "ill posed", "Γ_a ≤ ξD", "eta_s"):
        assert part in text, (part, text)
    assert w.filename == __file__                      # it points at the line that built the scene


@pytest.mark.parametrize("over", [
    {},                                                             # the preset: Γ_a = 0.8 < ξD = 1
    {"regulator_gain": 0.2, "regulator_diffusion": 0.5},            # below the bound
    {"regulator_gain": 0.4, "regulator_diffusion": 0.5, "eta_s": 1.0, "zeta_s": 1.0},   # viscosity bounds it
    {"regulator_gain": -0.4, "regulator_diffusion": 0.5},           # a negative gain adds diffusion
])
def test_a_well_posed_scene_does_not_warn(over):
    assert _scenes_warnings(**over) == []


def test_no_regulator_no_check():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solver.Scene(regulator=False, regulator_gain=0.4, regulator_diffusion=0.5)


def test_the_warning_can_be_silenced():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", category=solver.IllPosedWarning)
        solver.preset("self-polarization", regulator_gain=0.4, regulator_diffusion=0.5)
    assert not [w for w in caught if issubclass(w.category, solver.IllPosedWarning)]


@pytest.mark.parametrize("gain, ill_posed", [(0.2, False), (0.24, False), (0.26, True), (0.4, True)])
def test_the_condition_is_where_the_linear_theory_turns_short_wavelengths_unstable(gain, ill_posed):
    """The check's bound is the linear theory's: with friction only, the growth rate of a short
    wavelength (l = 60 on R = 10, a few mesh spacings at level 4) is positive above Γ_a = ξD and
    negative below, and it grows with l only above."""
    xi, D, R = 0.5, 0.5, 10.0
    rates = [regulator_growth_rate(l, gain, D, 0.0, xi, R, 1.0, 1.0) for l in (40, 60)]
    assert (rates[1] > 0) == ill_posed
    assert (rates[1] > rates[0]) == ill_posed
    assert bool(_scenes_warnings(regulator_gain=gain, regulator_diffusion=D, xi=xi)) == ill_posed
