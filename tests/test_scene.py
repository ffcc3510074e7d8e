"""Scene validation: every bad value names the field, the value and what is allowed."""
import math

import pytest

from solver import PRESETS, Scene, preset


@pytest.mark.parametrize("field, value", [
    ("radius", -1.0), ("radius", 0.0), ("radius", math.nan), ("radius", math.inf),
    ("xi", -0.5), ("kappa", -1.0), ("gamma0", math.nan), ("gamma1", -0.1), ("eta_s", -1.0),
    ("zeta_s", math.inf), ("dt", 0.0), ("dt", -1e-3), ("pi0", 0.0), ("v_ref", -3.0),
    ("level", 9), ("level", 2.5), ("flow", "vortex"), ("geometry", "cube"), ("polarity", (0, 0, 0)),
    ("polarity", (1, math.nan, 0)), ("shear_rate", math.nan), ("solve_rtol", 0.5), ("dt_safety", 1.5),
    ("box", 3.0), ("box", (1.0, -2.0)), ("box", (1.0, 2.0, 3.0)), ("mesh_motion", "euler"),
    ("l_d", 0.0), ("remesh_lambda", 2.0), ("remesh_every", -1), ("remesh", "yes"),
])
def test_bad_values_raise_value_error_naming_field_and_value(field, value):
    with pytest.raises(ValueError) as info:
        Scene(**{field: value})
    msg = str(info.value)
    assert f"Scene.{field}" in msg
    assert "allowed" in msg


def test_xi_zero_needs_viscosity():
    with pytest.raises(ValueError, match="xi = 0"):
        Scene(xi=0.0)
    with pytest.raises(ValueError, match="zeta_s = 0"):
        Scene(xi=0.0, eta_s=1.0)
    Scene(xi=0.0, eta_s=1.0, zeta_s=1.0)


def test_periodic_patch_only_takes_planar_terms():
    with pytest.raises(ValueError, match="periodic_patch"):
        preset("poiseuille", kappa=1.0)
    with pytest.raises(ValueError, match="body_force"):
        Scene(body_force=0.1)


def test_presets_are_valid_and_list_their_terms():
    assert set(PRESETS) >= {"migration", "poiseuille", "shear"}
    assert preset("migration").terms == ("osmotic", "polarized_tension", "bending", "friction", "ale_mesh_motion")
    assert preset("poiseuille").terms == ("body_force", "viscosity")
    assert "friction+flow" in preset("shear").terms
    assert "bending" not in preset("migration", kappa=0.0).terms
    with pytest.raises(ValueError, match="unknown scene preset"):
        preset("nope")


def test_overrides_parse_by_field_type():
    s = preset("migration").with_overrides(["gamma1=0.25", "zeta_s=3", "level=2", "osmotic=false",
                                            "polarity=0,1,0", "pi0=none"])
    assert (s.gamma1, s.zeta_s, s.level, s.osmotic, s.polarity, s.pi0) == (0.25, 3.0, 2, False, (0.0, 1.0, 0.0), None)
    with pytest.raises(ValueError, match="unknown scene field"):
        preset("migration").with_overrides(["gamma=1"])
    with pytest.raises(ValueError, match="Scene.gamma1"):
        preset("migration").with_overrides(["gamma1=-2"])
    with pytest.raises(ValueError, match="NAME=VALUE"):
        preset("migration").with_overrides(["gamma1"])


def test_scene_is_frozen():
    s = Scene()
    with pytest.raises(Exception):
        s.xi = 2.0
