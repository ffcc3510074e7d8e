"""Bad input gets a clear error naming the field (face, edge, vertex), the value and what is allowed.

Table-driven over every numeric Scene field, every kind of broken user mesh (through
``Mesh.from_arrays`` and ``Simulation(scene, mesh=(V, F))``), the env's constructor, actions and
reset options, the Recorder's paths and stride, and ``cellenv run --set``.  Inputs that are not
caught cleanly today are ``xfail(strict=True)`` with the reason, so each flips when it is fixed.
"""
import dataclasses
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from cellenv import cli
from solver import Mesh, MeshError, Scene, Simulation, icosphere, preset

NAN, INF = math.nan, math.inf


def _value_named(msg: str, field: str, value) -> bool:
    """``Scene.field = <value>`` with the value as repr or %g (e.g. ``0.0`` or ``0``)."""
    forms = {repr(value)}
    if isinstance(value, float):
        forms.add(format(value, "g"))
    return any(f"{field} = {v}" in msg for v in forms)


def _rejects(fn, *needles, exc=(ValueError, TypeError)):
    """Call ``fn``; it must raise ``exc`` whose message contains every needle.  An accepted value
    is closed (if it can be) before the test fails, so no writer is left running."""
    try:
        obj = fn()
    except exc as e:
        msg = str(e)
    else:
        close = getattr(obj, "close", None)
        if callable(close):
            close()
        pytest.fail(f"accepted: {fn}")
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    return msg


# ==============================================================================================
# Scene: every numeric field
# ==============================================================================================

# name -> (negative allowed, zero allowed, upper bound or None); ``None`` values (pi0, v_ref, dt,
# l_d, remesh_lambda_acc) are allowed where the field is optional and not tested here.
SCALAR_FIELDS = {
    "radius": (False, False, None),
    "gamma0": (False, True, None),
    "gamma1": (False, True, None),
    "kappa": (False, True, None),
    "pi0": (False, False, None),
    "v_ref": (False, False, None),
    "xi": (False, False, None),               # 0 only together with viscosity
    "eta_s": (False, True, None),
    "zeta_s": (False, True, None),
    "shear_rate": (True, True, None),
    "body_force": (True, True, None),         # any finite value on the periodic patch (A1)
    "dt": (False, False, None),
    "dt_safety": (False, False, 1.0),
    "dt_displacement": (False, False, 1.0),
    "dt_tolerance": (False, False, 1.0),
    "solve_rtol": (False, False, 1e-3),
    "duration": (False, False, None),
    "l_d": (False, False, None),
    "remesh_lambda": (False, False, 1.0),
    "remesh_lambda_acc": (False, False, 1.0),
    "remesh_displacement": (False, False, 1.0),
    "remesh_min_angle": (False, True, 40.0),
    "regulator_diffusion": (False, True, None),
    "regulator_turnover": (False, True, None),
    "regulator_gain": (True, True, None),     # |Γ_a| < Γ₀ is checked only with regulator = True
    "regulator_noise": (False, True, 1.0),
    "wall_range": (False, False, None),
    "wall_adhesion": (False, True, None),
    "wall_friction": (False, True, None),
}
# name -> (smallest allowed, largest allowed or None)
INT_FIELDS = {"level": (0, 6), "patch_nx": (3, None), "remesh_every": (0, None), "regulator_seed": (0, None)}
# name -> (length, zero vector allowed, negative components allowed)
VECTOR_FIELDS = {"box": (2, False, False), "polarity": (3, False, True), "flow_velocity": (3, True, True)}


def _base(field):
    # body_force is the periodic-patch force; anywhere else only 0 is allowed
    return preset("poiseuille") if field == "body_force" else Scene()


def test_the_tables_cover_every_numeric_scene_field():
    numeric = {f.name for f in dataclasses.fields(Scene)
               if f.type in ("float", "int", "float | None", "tuple")}
    assert numeric == set(SCALAR_FIELDS) | set(INT_FIELDS) | set(VECTOR_FIELDS), \
        "a numeric Scene field was added or removed: extend the tables of tests/test_bad_input.py"


def _scalar_cases():
    for name, (neg_ok, zero_ok, hi) in SCALAR_FIELDS.items():
        bad = [NAN, INF, -INF]
        if not neg_ok:
            bad.append(-1.0)
        if not zero_ok:
            bad.append(0.0)
        if hi is not None:
            bad.append(2.0 * hi)
        for v in bad:
            yield pytest.param(name, v, id=f"{name}={v!r}")


@pytest.mark.parametrize("field, value", list(_scalar_cases()))
def test_bad_scalar_scene_values_name_the_field_the_value_and_what_is_allowed(field, value):
    msg = _rejects(lambda: _base(field).replace(**{field: value}), f"Scene.{field}")
    assert _value_named(msg, f"Scene.{field}", value), msg
    assert "allowed" in msg.lower()


@pytest.mark.parametrize("field", list(SCALAR_FIELDS))
def test_allowed_scalar_edge_values_are_accepted(field):
    neg_ok, zero_ok, hi = SCALAR_FIELDS[field]
    base = _base(field)
    good = [hi if hi is not None else 2.5]
    if zero_ok and field != "body_force":
        good.append(0.0)
    if neg_ok:
        good.append(-0.5)
    for v in good:
        assert getattr(base.replace(**{field: v}), field) == v


def _int_cases():
    for name, (lo, hi) in INT_FIELDS.items():
        for v in (lo - 1, -1, 2.5, NAN, INF, -INF, True, "3") + ((hi + 1,) if hi is not None else ()):
            yield pytest.param(name, v, id=f"{name}={v!r}")


@pytest.mark.parametrize("field, value", list(_int_cases()))
def test_bad_integer_scene_values_are_rejected(field, value):
    msg = _rejects(lambda: Scene(**{field: value}), f"Scene.{field} = {value!r}")
    assert "allowed is an integer" in msg


def _vector_cases():
    for name, (n, zero_ok, neg_ok) in VECTOR_FIELDS.items():
        ok = (1.0,) * n
        bad = [ok[:-1] + (NAN,), (INF,) + ok[1:], (-INF,) + ok[1:], ok + (1.0,), ok[:-1], 3.0]
        if not zero_ok:
            bad.append((0.0,) * n)
        if not neg_ok:
            bad.append((-1.0,) + ok[1:])
        for v in bad:
            yield pytest.param(name, v, id=f"{name}={v!r}")


@pytest.mark.parametrize("field, value", list(_vector_cases()))
def test_bad_vector_scene_values_are_rejected(field, value):
    msg = _rejects(lambda: Scene(**{field: value}), f"Scene.{field} = {value!r}")
    assert "allowed" in msg


@pytest.mark.parametrize("field", ["polarity", "flow_velocity"])
def test_non_numeric_vector_entries_name_the_field(field):
    _rejects(lambda: Scene(**{field: ("a", 0.0, 0.0)}), f"Scene.{field}", "allowed")


@pytest.mark.parametrize("field, value", [("radius", np.float32(10.0)), ("level", np.int64(3)),
                                          ("xi", np.float32(0.5))])
def test_numpy_scalars_are_accepted(field, value):
    assert getattr(Scene(**{field: value}), field) == value


def test_ill_posed_combinations_name_the_field():
    _rejects(lambda: Scene(xi=0.0), "Scene.xi = 0", "Allowed")
    _rejects(lambda: Scene(xi=0.0, zeta_s=1.0), "Scene.eta_s = 0", "Allowed")
    _rejects(lambda: Scene(body_force=0.1), "Scene.body_force = 0.1", "allowed is 0")
    _rejects(lambda: Scene(l_d=11.0), "Scene.l_d = 11.0", "allowed is a length <= radius")


# ==============================================================================================
# Meshes: through Mesh.from_arrays and Simulation(scene, mesh=(V, F))
# ==============================================================================================

SPHERE = icosphere(2, 10.0)                      # 162 vertices, 320 faces, the level-2 scene's mesh
N, NF = SPHERE.n_vertices, SPHERE.n_faces


def _v():
    return SPHERE.vertices.copy()


def _f():
    return SPHERE.faces.copy()


def _fin():
    """A third face on edge (i, j): a 'fin' with a new vertex."""
    i, j = (int(k) for k in SPHERE.topology.edges[0])
    v = np.vstack([_v(), 0.5 * (SPHERE.vertices[i] + SPHERE.vertices[j]) * 1.2])
    return v, np.vstack([_f(), [[j, i, N]]]), [rf"half-edge ({i}->{j}|{j}->{i}) occurs in faces \d+ and {NF}",
                                               "non-manifold edge"]


def _bow_tie():
    """The sphere and its mirror image through the tangent plane at vertex k: one shared vertex."""
    k = 7
    x = _v()
    n = x[k] / np.linalg.norm(x[k])
    mirror = x - 2.0 * ((x - x[k]) @ n)[:, None] * n
    keep = np.array([i for i in range(N) if i != k])
    remap = np.empty(N, np.int64)
    remap[keep] = N + np.arange(N - 1)
    remap[k] = k
    faces_b = remap[_f()][:, ::-1]               # a mirror image reverses the orientation
    return np.vstack([x, mirror[keep]]), np.vstack([_f(), faces_b]), [f"vertex {k} is non-manifold"]


def _open():
    a, b, c = (int(k) for k in SPHERE.faces[0])
    edge = "|".join(rf"\({min(p, q)}, {max(p, q)}\)" for p, q in ((a, b), (b, c), (c, a)))
    return _v(), _f()[1:], [rf"edge ({edge}) is a boundary edge \(the mesh is open\)"]


def _all_flipped():
    return _v(), _f()[:, ::-1], [r"enclosed volume is -[\d.]+ <= 0", "counter-clockwise", r"faces\[:, ::-1\]"]


def _one_flipped():
    f = _f()
    f[7] = f[7, ::-1]
    return _v(), f, [r"half-edge \d+->\d+ occurs in faces (\d+ and 7|7 and \d+)"]


def _zero_area():
    v = _v()
    a, b, c = SPHERE.faces[10]
    v[c] = 0.5 * (v[a] + v[b])
    return v, _f(), [rf"face 10 = \[{a}, {b}, {c}\] is degenerate \(area"]


def _coincident():
    v = _v()
    a, b = SPHERE.faces[10, :2]
    v[b] = v[a]
    both = [str(i) for i in np.flatnonzero((SPHERE.faces == a).any(1) & (SPHERE.faces == b).any(1))]
    return v, _f(), [rf"face ({'|'.join(both)}) = \[[\d, ]+\] is degenerate \(area 0"]


def _repeated_index():
    f = _f()
    f[10, 1] = f[10, 0]
    return _v(), f, [rf"face 10 = \[{f[10, 0]}, {f[10, 0]}, {f[10, 2]}\] repeats a vertex"]


def _coordinate(value):
    def build():
        v = _v()
        v[7, 1] = value
        return v, _f(), [rf"vertex 7 has a non-finite coordinate \[.*{value}"]
    return build


def _index(value):
    def build():
        f = _f()
        f[5, 2] = value
        return _v(), f, [rf"face 5 = \[{f[5, 0]}, {f[5, 1]}, {value}\] has a vertex index outside \[0, {N - 1}\]"]
    return build


MESH_DEFECTS = {
    "edge in three faces": _fin,
    "bow-tie vertex": _bow_tie,
    "open (a face removed)": _open,
    "inverted (all faces flipped)": _all_flipped,
    "one face flipped": _one_flipped,
    "zero-area face": _zero_area,
    "coincident vertices": _coincident,
    "duplicate vertex in a face": _repeated_index,
    "NaN coordinate": _coordinate(NAN),
    "+inf coordinate": _coordinate(INF),
    "-inf coordinate": _coordinate(-INF),
    "face index = N": _index(N),
    "face index = -1": _index(-1),
    "face index = 10**12": _index(10 ** 12),
    "vertices (N, 2)": lambda: (_v()[:, :2], _f(), [rf"vertices must have shape \(N, 3\) with N >= 4, got \({N}, 2\)"]),
    "vertices (N, 3, 1)": lambda: (_v()[..., None], _f(), [rf"vertices must have shape \(N, 3\).*got \({N}, 3, 1\)"]),
    "vertices flat": lambda: (_v().ravel(), _f(), [rf"vertices must have shape \(N, 3\).*got \({3 * N},\)"]),
    "vertices empty": lambda: (np.zeros((0, 3)), _f(), [r"vertices must have shape \(N, 3\).*got \(0, 3\)"]),
    "faces (F, 4)": lambda: (_v(), np.hstack([_f(), _f()[:, :1]]), [rf"faces must have shape \(F, 3\).*got \({NF}, 4\)"]),
    "faces flat": lambda: (_v(), _f().ravel(), [rf"faces must have shape \(F, 3\).*got \({3 * NF},\)"]),
    "faces None": lambda: (_v(), None, [r"faces must have shape \(F, 3\)"]),
    "faces float 0.5": lambda: (_v(), _f() + 0.5, ["faces must hold integer vertex indices, got dtype float64"]),
    "faces bool": lambda: (_v(), _f().astype(bool), ["faces must hold integer vertex indices, got dtype bool"]),
    "faces str": lambda: (_v(), _f().astype(str), ["faces must hold integer vertex indices, got dtype <U"]),
    "vertices str": lambda: (_v().astype(str), _f(), ["vertices must be numeric, got dtype <U"]),
    "vertices object": lambda: (_v().astype(object), _f(), ["vertices must be numeric, got dtype object"]),
}
SCENE = preset("migration", level=2)
ENTRY_POINTS = {
    "Mesh.from_arrays": lambda v, f: Mesh.from_arrays(v, f),
    "Simulation": lambda v, f: Simulation(SCENE, mesh=(v, f), check_stability=False),
}


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
@pytest.mark.parametrize("defect", list(MESH_DEFECTS))
def test_broken_meshes_raise_a_mesh_error_naming_the_culprit(defect, entry):
    v, f, patterns = MESH_DEFECTS[defect]()
    with pytest.raises(MeshError) as info:
        ENTRY_POINTS[entry](v, f)
    for p in patterns:
        assert re.search(p, str(info.value)), f"{p!r} not in {str(info.value)!r}"


def test_the_unbroken_mesh_is_accepted_by_both_entry_points():
    for make in ENTRY_POINTS.values():
        make(_v(), _f())


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
def test_complex_vertices_are_rejected(entry):
    with pytest.raises(MeshError, match="vertices must be real"):
        ENTRY_POINTS[entry](_v() + 1j, _f())


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
def test_ragged_vertex_lists_raise_a_mesh_error(entry):
    with pytest.raises(MeshError, match="vertices"):
        ENTRY_POINTS[entry]([[0.0, 0.0, 0.0], [1.0, 0.0]] + _v()[2:].tolist(), _f())


@pytest.mark.parametrize("mesh", ["sphere.obj", 3, (SPHERE.vertices,), (SPHERE.vertices, SPHERE.faces, None)])
def test_simulation_rejects_a_mesh_argument_of_the_wrong_kind(mesh):
    with pytest.raises(MeshError, match=r"mesh must be a solver.Mesh or a \(vertices, faces\) pair"):
        Simulation(SCENE, mesh=mesh)


def test_simulation_rejects_a_closed_mesh_for_the_periodic_scene_and_a_non_scene():
    with pytest.raises(MeshError, match="mesh is closed but Scene.geometry = 'periodic_patch'"):
        Simulation(preset("poiseuille"), mesh=SPHERE)
    with pytest.raises(TypeError, match="scene must be a solver.Scene, got str"):
        Simulation("migration")


# ==============================================================================================
# The Gymnasium env
# ==============================================================================================

@pytest.fixture(scope="module")
def env():
    from cellenv.envs.cell_migration import CellMigrationEnv
    e = CellMigrationEnv()
    e.reset(seed=0)
    yield e
    e.close()


def _make_env(**kwargs):
    from cellenv.envs.cell_migration import CellMigrationEnv
    return CellMigrationEnv(**kwargs)


ENV_KWARGS = [
    ("preset", "nope", ["preset = 'nope'", "allowed are fast, accurate"]),
    ("preset", None, ["preset = None", "allowed are fast, accurate"]),
    ("codec", "nope", ["codec = 'nope'", "allowed are polarity, harmonics, patches"]),
    ("codec", 3, ["codec = 3", "allowed are"]),
    ("codec_options", {"bogus": 1}, ["invalid options for the polarity codec: 'bogus'",
                                     "allowed are gamma0, max_delta"]),
    ("dt", NAN, ["dt = nan", "allowed is a finite number > 0"]),
    ("dt", -1.0, ["dt = -1.0", "allowed is a finite number > 0"]),
    ("dt", 0.0, ["dt = 0.0", "allowed"]),
    ("dt", INF, ["dt = inf", "allowed"]),
    ("dt_safety", 0.0, ["dt_safety = 0.0", "allowed is 0 < dt_safety <= 1"]),
    ("dt_safety", NAN, ["dt_safety = nan", "allowed"]),
    ("dt_safety", 2.0, ["dt_safety = 2.0", "allowed"]),
    ("substeps", 0, ["substeps = 0", "allowed is an integer >= 1"]),
    ("substeps", 2.5, ["substeps = 2.5", "allowed"]),
    ("substeps", True, ["substeps = True", "allowed"]),
    ("action_period", NAN, ["action_period = nan", "allowed is a number > 0"]),
    ("action_period", -1.0, ["action_period = -1.0", "allowed"]),
    ("action_period", INF, ["action_period = inf", "allowed"]),
    ("max_delta", -0.1, ["max_delta = -0.1", "allowed is 0 <= max_delta < gamma0"]),
    ("max_delta", NAN, ["max_delta = nan", "allowed"]),
    ("max_delta", 1.0, ["max_delta = 1.0", "allowed"]),
    ("target_distance", -1.0, ["target_distance = -1.0", "allowed is a distance >= 0"]),
    ("target_distance", (12.0, 8.0), ["target_distance = (12.0, 8.0)", "allowed"]),
    ("target_distance", NAN, ["target_distance = nan", "allowed"]),
    ("target_distance", INF, ["target_distance = inf", "allowed"]),
    ("target_radius", 0.0, ["target_radius = 0.0", "allowed is a number > 0"]),
    ("target_radius", NAN, ["target_radius = nan", "allowed"]),
    ("initial_perturbation", -0.1, ["initial_perturbation = -0.1", "allowed is 0 <= x < 0.3"]),
    ("initial_perturbation", NAN, ["initial_perturbation = nan", "allowed"]),
    ("n_shape_directions", 0, ["n_shape_directions = 0 is invalid", "allowed is an integer >= 1"]),
    ("observation_mode", "pixels", ["observation_mode = 'pixels'", "allowed are ('dict', 'flat')"]),
    ("action_cost", -1.0, ["action_cost = -1.0", "allowed is a number >= 0"]),
    ("action_cost", NAN, ["action_cost = nan", "allowed"]),
    ("diagnostics_every", -1, ["diagnostics_every = -1", "allowed is an integer >= 0"]),
    ("render_mode", "human", ["render_mode = 'human'", "allowed are ['rgb_array'] or None"]),
    ("render_size", (NAN, 100), ["render_size = (nan, 100)", "allowed"]),
    ("level", 9, ["Scene.level = 9", "allowed is an integer in [0, 6]"]),
    ("scene", {"kappa": NAN}, ["Scene.kappa = nan", "allowed"]),
    ("scene", {"xi": 0.0}, ["Scene.xi = 0", "Allowed"]),
    ("scene", {"geometry": "periodic_patch"}, ["periodic_patch", "allowed"]),
    ("scene", "x", ["scene must be a dict of Scene overrides or a solver.Scene, got str"]),
]


@pytest.mark.parametrize("name, value, needles", ENV_KWARGS, ids=[f"{n}={v!r}" for n, v, _ in ENV_KWARGS])
def test_bad_env_kwargs_name_the_kwarg_the_value_and_what_is_allowed(name, value, needles):
    _rejects(lambda: _make_env(**{name: value}), *needles)


# values that used to be coerced (2.5 -> 2, 'no' -> True, '0.1' -> 0.1) or to raise a foreign error
# (numpy's unpacking, float()'s conversion, Scene.__init__'s TypeError): now a ValueError each
ENV_KWARGS_STRICT = [
    ("codec_options", "x", ["codec_options = 'x' is invalid", "allowed is None or a dict"]),
    ("codec_options", {1: 2}, ["codec_options = {1: 2} is invalid", "allowed is None or a dict"]),
    ("target_distance", (1.0, 2.0, 3.0), ["target_distance = (1.0, 2.0, 3.0) is invalid",
                                          "allowed is a distance >= 0 or a (low, high) pair"]),
    ("target_distance", "far", ["target_distance = 'far' is invalid", "allowed is a distance >= 0"]),
    ("target_distance", True, ["target_distance = True is invalid", "allowed"]),
    ("n_shape_directions", 2.5, ["n_shape_directions = 2.5 is invalid", "allowed is an integer >= 1"]),
    ("n_shape_directions", NAN, ["n_shape_directions = nan is invalid", "allowed is an integer >= 1"]),
    ("n_shape_directions", "42", ["n_shape_directions = '42' is invalid", "allowed is an integer >= 1"]),
    ("diagnostics_every", 1.5, ["diagnostics_every = 1.5 is invalid", "allowed is an integer >= 0"]),
    ("diagnostics_every", NAN, ["diagnostics_every = nan is invalid", "allowed is an integer >= 0"]),
    ("diagnostics_every", True, ["diagnostics_every = True is invalid", "allowed is an integer >= 0"]),
    ("substeps", NAN, ["substeps = nan is invalid", "allowed is an integer >= 1"]),
    ("exact_velocities", "no", ["exact_velocities = 'no' is invalid", "allowed is True or False"]),
    ("exact_velocities", 1, ["exact_velocities = 1 is invalid", "allowed is True or False"]),
    ("scene", {"bogus": 1}, ["'bogus' is not a Scene field", "allowed are the solver.Scene fields",
                             "radius, ", "gamma0, ", "remesh_min_angle"]),
    ("dt", "0.1", ["dt = '0.1' is invalid", "allowed is a finite number > 0"]),
    ("dt", True, ["dt = True is invalid", "allowed is a finite number > 0"]),
    ("dt_safety", "0.5", ["dt_safety = '0.5' is invalid", "allowed is 0 < dt_safety <= 1"]),
    ("action_period", "0.2", ["action_period = '0.2' is invalid", "allowed is a number > 0"]),
    ("max_delta", "0.3", ["max_delta = '0.3' is invalid", "allowed is 0 <= max_delta < gamma0"]),
    ("target_radius", "1", ["target_radius = '1' is invalid", "allowed is a number > 0"]),
    ("initial_perturbation", "0.1", ["initial_perturbation = '0.1' is invalid", "allowed is 0 <= x < 0.3"]),
    ("action_cost", "0", ["action_cost = '0' is invalid", "allowed is a number >= 0"]),
    ("render_size", (100.5, 100), ["render_size = (100.5, 100) is invalid", "allowed is (height, width)"]),
    ("codec_options", {"degree": 2.5}, ["invalid options for the polarity codec: 'degree'",
                                        "allowed are gamma0, max_delta"]),
]


@pytest.mark.parametrize("name, value, needles", ENV_KWARGS_STRICT,
                         ids=[f"{n}={v!r}" for n, v, _ in ENV_KWARGS_STRICT])
def test_env_kwargs_are_not_coerced_and_raise_a_value_error_naming_them(name, value, needles):
    _rejects(lambda: _make_env(**{name: value}), *needles, exc=ValueError)


def test_strict_env_kwargs_still_take_numpy_numbers_and_json_lists():
    """What a sweep (numpy scalars) or a recording's metadata (JSON: lists for tuples) passes."""
    env = _make_env(dt=np.float64(0.02), target_distance=[5, np.float32(6.0)], n_shape_directions=np.int64(42),
                    diagnostics_every=np.int64(2), exact_velocities=np.bool_(True), render_size=[64, 64])
    assert (env.scene.dt, env.target_distance, env.shape_descriptor.n_directions) == (0.02, (5.0, 6.0), 42)
    assert env.diagnostics_every == 2 and env.exact_velocities is True and env.render_size == (64, 64)


def test_unknown_kwarg_through_gymnasium_make_names_it():
    import gymnasium as gym

    import cellenv  # noqa: F401
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        gym.make("cellenv/CellMigration-v0", bogus=1)


@pytest.mark.parametrize("action, needle", [
    (np.array([NAN, 0.0, 0.0]), r"non-finite entries at indices \[0\]"),
    (np.array([0.0, INF, 0.0]), r"non-finite entries at indices \[1\]"),
    (np.array([0.0, 0.0, -INF]), r"non-finite entries at indices \[2\]"),
    (np.zeros(2), r"must have shape \(3,\), got shape \(2,\)"),
    (np.zeros((2, 3)), r"must have shape \(3,\), got shape \(2, 3\)"),
    (None, r"must have shape \(3,\), got shape \(\)"),
    ("abc", "must be a numeric array of shape"),
    (np.array(["a", "b", "c"]), "must be a numeric array of shape"),
    (np.array(["1", "0", "0"]), "must be a numeric array of shape"),          # numpy would parse these
    (np.array([0.5j, 0.0, 0.0]), r"must be real numbers, got complex entries"),
    ([1.0, 0.0, 1j], r"must be real numbers, got complex entries"),
    (np.array([0.5j, 0.0, 0.0], dtype=object), "must be a numeric array of shape"),
    ([[1.0, 0.0], 0.0], "must be a numeric array of shape"),                  # ragged
], ids=["nan", "inf", "-inf", "shape (2,)", "shape (2, 3)", "None", "str", "str array", "numeric str array",
        "complex array", "complex list", "complex objects", "ragged"])
def test_bad_actions_raise_invalid_action_error_and_leave_the_episode_usable(env, action, needle):
    from cellenv.envs.actions import InvalidActionError
    t0, steps = env.sim.time, env.sim.step_count
    with pytest.raises(InvalidActionError, match=needle):
        env.step(action)
    assert (env.sim.time, env.sim.step_count) == (t0, steps)        # nothing was simulated
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert not truncated and np.isfinite(reward)


@pytest.mark.filterwarnings("error")          # no ComplexWarning: the action is never cast
@pytest.mark.parametrize("codec", ["polarity", "harmonics", "patches"])
def test_complex_actions_are_rejected_by_every_codec(codec):
    from cellenv.envs.actions import InvalidActionError, make_codec
    c = make_codec(codec)
    with pytest.raises(InvalidActionError, match=rf"{codec} action must be real numbers, got complex entries"):
        c.decode(np.full(c.dim, 0.1 + 0.5j))
    with pytest.raises(InvalidActionError, match="must be real numbers"):
        c.decode(np.full(c.dim, 0.1 + 0j))                  # even a zero imaginary part


def test_bad_reset_options_name_the_option(env):
    with pytest.raises(ValueError, match=r"options\['target'\] must be 3 finite numbers"):
        env.reset(seed=0, options={"target": [NAN, 0.0, 0.0]})


@pytest.mark.parametrize("target, got", [
    ([1.0, 2.0], r"got \[1.0, 2.0\] \(shape \(2,\)"),
    ([1.0, 2.0, 3.0, 4.0], r"got \[1.0, 2.0, 3.0, 4.0\] \(shape \(4,\)"),
    ([[1.0, 2.0, 3.0]], r"got \[\[1.0, 2.0, 3.0\]\] \(shape \(1, 3\)"),
    ("abc", r"got 'abc' \(shape \(\), dtype <U3\)"),
    ([1j, 0.0, 0.0], r"got \[1j, 0.0, 0.0\] \(shape \(3,\), dtype complex128\)"),
    ([[1.0], 2.0, 3.0], r"got \[\[1.0\], 2.0, 3.0\]"),          # ragged
    (None, r"got None \(shape \(\), dtype object\)"),
], ids=["length 2", "length 4", "shape (1, 3)", "str", "complex", "ragged", "None"])
def test_reset_target_of_the_wrong_shape_or_kind_names_the_option_and_the_shape(env, target, got):
    with pytest.raises(ValueError, match=r"options\['target'\] must be 3 finite numbers \(an \(x, y, z\) point "
                                         r"\[l\], shape \(3,\)\), " + got):
        env.reset(seed=0, options={"target": target})


def test_unknown_or_malformed_reset_options_are_rejected_and_leave_the_episode_running(env):
    env.reset(seed=0)
    t0 = env.sim.time
    env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"reset option 'targte' is invalid: allowed keys are 'target'"):
        env.reset(seed=1, options={"targte": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match=r"reset options 'a', 'b' are invalid: allowed keys are 'target'"):
        env.reset(seed=1, options={"a": 1, "b": 2, "target": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match=r"options = \[\('target', 1\)\] is invalid: allowed is None or a dict"):
        env.reset(seed=1, options=[("target", 1)])
    assert env.sim.time > t0                        # the rejected resets changed nothing
    env.step(np.zeros(3, np.float32))
    _, info = env.reset(seed=0, options={"target": np.array([5, 0, 0])})     # integers are fine
    np.testing.assert_array_equal(info["target"], [5.0, 0.0, 0.0])


# ==============================================================================================
# The recorder
# ==============================================================================================

def _recorder(**kw):
    from cellenv.recording import Recorder
    return Recorder(backend="thread", **kw)


@pytest.mark.parametrize("stride", [0, -1])
def test_bad_stride_names_it(tmp_path, stride):
    _rejects(lambda: _recorder(mcap=tmp_path / "r.mcap", stride=stride), f"stride {stride} is invalid",
             "allowed is an integer >= 1")


@pytest.mark.parametrize("stride", [1.5, True, "2", NAN, INF, None])
def test_non_integer_strides_are_rejected_naming_stride(tmp_path, stride):
    """Not truncated (1.5 -> 1), not coerced (True -> 1, '2' -> 2), not int()'s own error."""
    _rejects(lambda: _recorder(mcap=tmp_path / "r.mcap", stride=stride), f"stride {stride!r} is invalid",
             "allowed is an integer >= 1", exc=ValueError)
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.parametrize("name, value", [("preview_every", 2.5), ("queue_size", "8"), ("flush_interval", NAN),
                                         ("flush_interval", "1")])
def test_other_recorder_numbers_are_not_coerced(tmp_path, name, value):
    _rejects(lambda: _recorder(mcap=tmp_path / "r.mcap", **{name: value}), f"{name} {value!r} is invalid",
             "allowed", exc=ValueError)


def test_record_trajectory_rejects_a_non_integer_stride(tmp_path):
    from cellenv.recording import RecordTrajectory
    _rejects(lambda: RecordTrajectory(_make_env(), tmp_path, stride=1.5), "stride 1.5 is invalid",
             "allowed is an integer >= 1", exc=ValueError)


def test_an_existing_directory_as_output_is_reported_with_its_path(tmp_path):
    from cellenv.recording import RecordingError
    target = tmp_path / "taken.mcap"
    target.mkdir()
    _rejects(lambda: _recorder(mcap=target), str(target), exc=RecordingError)


def test_no_output_at_all_is_rejected():
    _rejects(lambda: _recorder(), "at least one output")


@pytest.mark.parametrize("below", ["run.rrd", "deeper/run.rrd"])
def test_an_output_below_a_regular_file_names_the_output(tmp_path, below):
    (tmp_path / "plain").write_text("x")
    out = tmp_path / "plain" / below
    _rejects(lambda: _recorder(rrd=out), f"rrd = '{out}' is invalid", f"'{tmp_path / 'plain'}' is a file, not a folder",
             "allowed is a path whose parent folders exist or can be created", exc=ValueError)
    assert (tmp_path / "plain").read_text() == "x"


def test_the_same_path_for_both_outputs_is_rejected(tmp_path):
    _rejects(lambda: _recorder(rrd=tmp_path / "run.bin", mcap=tmp_path / "sub" / ".." / "run.bin"),
             f"rrd = mcap = '{tmp_path / 'run.bin'}' is invalid", "allowed are two different files", exc=ValueError)
    assert not (tmp_path / "run.bin").exists()


# -- non-finite data: refused frame by frame, the files stay readable and finite ------------------

def _frame(step, sphere=SPHERE):
    n = sphere.n_vertices
    return dict(time=0.1 * step, step=step, vertices=sphere.vertices * (1 + 0.01 * step), faces=sphere.faces,
                tension=np.full(n, 1.0), velocities=np.zeros((n, 3)), centroid=np.zeros(3),
                action=np.zeros(3), reward=0.5, diagnostics={"energy": 1.0, "net_force": [0.0, 0.0, 0.0]})


def _poisoned(field, bad):
    f = _frame(3)
    if field in ("vertices", "velocities"):
        f[field] = f[field].copy()
        f[field][7, 1] = bad
        return f, rf"non-finite {field}: 1 of {f[field].size} entries are not finite \(first at index \(7, 1\): {bad}\)"
    if field in ("tension", "centroid", "action"):
        f[field] = f[field].copy()
        f[field][0] = bad
        return f, rf"non-finite {field}: 1 of {f[field].size} entries are not finite \(first at index 0: {bad}\)"
    if field in ("reward", "time"):
        f[field] = bad
        return f, rf"non-finite {field}: {bad}"
    if field == "energy":
        f["diagnostics"] = {**f["diagnostics"], "energy": bad}
        return f, rf"non-finite diagnostics\['energy'\]: {bad}"
    f["diagnostics"] = {**f["diagnostics"], "net_force": [0.0, bad, 0.0]}
    return f, r"non-finite diagnostics\['net_force'\]: 1 of 3 entries"


NON_FINITE_FIELDS = ["vertices", "velocities", "tension", "centroid", "action", "reward", "time", "energy",
                     "net_force"]


@pytest.mark.parametrize("bad", [NAN, INF, -INF], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("field", NON_FINITE_FIELDS)
def test_a_frame_with_nan_or_inf_is_refused_naming_the_field_and_the_frame(tmp_path, field, bad):
    from cellenv.recording import load_trajectory
    from cellenv.recording.errors import NonFiniteFrameError
    rec = _recorder(mcap=tmp_path / "r.mcap")
    for k in range(3):
        assert rec.record(**_frame(k))
    frame, detail = _poisoned(field, bad)
    t = format(frame["time"], ".6g")                        # 0.3, or the non-finite time itself
    with pytest.raises(NonFiniteFrameError, match=rf"the frame at step 3 \(t = {t}\) has " + detail) as info:
        rec.record(**frame)
    assert "it is not recorded (allowed are finite numbers only" in str(info.value)
    assert info.value.step == 3 and info.value.field.split("[")[0] in (field, "diagnostics")
    assert rec.frames == 3
    assert rec.record(**_frame(4))                          # the recorder is still usable
    rec.close()
    tr = load_trajectory(tmp_path / "r.mcap")
    assert tr.step.tolist() == [0, 1, 2, 4]
    for k in range(len(tr)):
        for a in (tr.vertices[k], tr.tension[k], tr.velocities[k], tr.centroid[k], tr.action[k], [tr.reward[k]]):
            assert np.isfinite(a).all()
        assert all(np.isfinite(v).all() for v in tr.diagnostics[k].values())


def test_a_refused_first_frame_of_a_topology_does_not_lose_its_faces(tmp_path):
    """The faces of a refused frame are not marked as sent: the next frame carries them."""
    from cellenv.recording import load_trajectory
    from cellenv.recording.errors import NonFiniteFrameError
    other = icosphere(1, 10.0)
    rec = _recorder(mcap=tmp_path / "r.mcap", rrd=tmp_path / "r.rrd")
    rec.record(**_frame(0))
    bad = _frame(1, other)
    bad["tension"] = bad["tension"].copy()
    bad["tension"][3] = NAN
    with pytest.raises(NonFiniteFrameError):
        rec.record(**bad)
    rec.record(**_frame(2, other))
    rec.close()
    for fmt in ("mcap", "rrd"):
        tr = load_trajectory(tmp_path / f"r.{fmt}")
        assert tr.step.tolist() == [0, 2] and len(tr.faces[1]) == other.n_faces, fmt
        np.testing.assert_array_equal(tr.faces[1], other.faces)


def test_undefined_diagnostics_are_recorded_as_none_and_nan_ones_are_refused(tmp_path):
    """A periodic patch has no enclosed volume: record_simulation stores it as None, not NaN."""
    from cellenv.recording import load_trajectory, record_simulation_run
    from cellenv.recording.errors import NonFiniteFrameError
    sim = Simulation(preset("poiseuille"))
    summary = record_simulation_run(sim, tmp_path / "p", steps=3, every=1, diagnostics_every=1, backend="thread")
    assert summary["failure"] is None and summary["frames"] == 4
    tr = load_trajectory(tmp_path / "p.mcap")
    assert {d["volume"] for d in tr.diagnostics} == {None} and all(np.isfinite(d["area"]) for d in tr.diagnostics)
    rec = _recorder(mcap=tmp_path / "r.mcap")
    frame = _frame(0)
    frame["diagnostics"] = {"volume": NAN}
    with pytest.raises(NonFiniteFrameError, match=r"non-finite diagnostics\['volume'\]: nan.*None marks an "
                                                  r"undefined diagnostic"):
        rec.record(**frame)
    frame["diagnostics"] = {"volume": None}
    assert rec.record(**frame)
    rec.close()


class _TensionReadoutTurningNaN(Simulation):
    """A producer handing the recorder a NaN tension from step 5 on, which the solver itself does
    not see (its forces stay finite): only the recorder's own check can catch it."""

    @property
    def tension_values(self):
        g = super().tension_values
        if self.step_count >= 5:
            g[0] = NAN
        return g


@pytest.mark.parametrize("every", [1, 2])
def test_a_run_whose_tension_turns_nan_records_only_finite_frames_and_stores_the_failure(tmp_path, every):
    from cellenv.recording import load_trajectory, record_simulation_run
    sim = _TensionReadoutTurningNaN(preset("migration", level=2))
    summary = record_simulation_run(sim, tmp_path / "run", steps=20, every=every, diagnostics_every=1,
                                    backend="thread")
    f = summary["failure"]
    assert f["reason"] == "non_finite" and f["field"] == "tension" and f["source"] == "recorder"
    assert f["step"] == (5 if every == 1 else 6)
    assert f"the frame at step {f['step']} (t = " in f["message"] and "non-finite tension" in f["message"]
    steps = list(range(0, 5, every)) if every == 1 else [0, 2, 4]
    assert summary["frames"] == len(steps)
    for fmt in ("mcap", "rrd"):
        tr = load_trajectory(tmp_path / f"run.{fmt}")
        assert tr.step.tolist() == steps, fmt
        assert all(np.isfinite(tr.vertices[k]).all() and np.isfinite(tr.tension[k]).all() for k in range(len(tr)))
    tr = load_trajectory(tmp_path / "run.mcap")
    assert tr.failure == {k: (v if not isinstance(v, float) else pytest.approx(v)) for k, v in f.items()}


def test_a_solver_failure_whose_last_state_cannot_be_recorded_keeps_the_files_valid(tmp_path):
    """A tension turning NaN inside the forces: the solver raises NonFiniteError (or the recorder
    refuses the frame); the last state is not recorded again and the files hold finite frames."""
    from cellenv.extremes_rows import TensionTurningNaN
    from cellenv.recording import load_trajectory, record_simulation_run
    scene = preset("migration", level=2)
    for every in (1, 3):
        out = tmp_path / f"every{every}"
        sim = Simulation(scene, tension=TensionTurningNaN(scene.gamma0, scene.gamma1, 0.3))
        with np.errstate(all="ignore"):
            summary = record_simulation_run(sim, out, steps=50, every=every, backend="thread")
        assert summary["failure"]["reason"] == "non_finite", every
        for fmt in ("mcap", "rrd"):
            tr = load_trajectory(out.with_name(out.name + "." + fmt))
            assert len(tr) == summary["frames"] >= 2
            assert all(np.isfinite(tr.tension[k]).all() for k in range(len(tr)))
        assert load_trajectory(out.with_name(out.name + ".mcap")).failure["reason"] == "non_finite"


def test_record_trajectory_ends_the_episode_recording_at_a_non_finite_frame(tmp_path):
    """An env whose info turns NaN: the env keeps running, the recording keeps the finite frames
    and stores the failure (like a solver failure)."""
    import gymnasium as gym

    from cellenv.recording import RecordTrajectory, load_trajectory

    class NaNInfoAtStep3(gym.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            if self.env.unwrapped._steps >= 3:
                info["tension"] = info["tension"].copy()
                info["tension"][0] = NAN
            return obs, r, term, trunc, info

    env = RecordTrajectory(NaNInfoAtStep3(_make_env(target_distance=1e3)), tmp_path, instance="t", backend="thread")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 0.0, 0.0], np.float32))
    env.close()
    for fmt in ("mcap", "rrd"):
        tr = load_trajectory(tmp_path / f"cellenv-t-ep00000.{fmt}")
        assert len(tr) == 3 and all(np.isfinite(tr.tension[k]).all() for k in range(3)), fmt
    tr = load_trajectory(tmp_path / "cellenv-t-ep00000.mcap")
    assert tr.failure["reason"] == "non_finite" and tr.failure["field"] == "tension"
    assert tr.summary["ended"] == "non-finite frame" and "step" in tr.summary["refused_frame"]


# ==============================================================================================
# cellenv run --set
# ==============================================================================================

BAD_SETS = [
    (["gamma1=-1"], "Scene.gamma1 = -1.0"),
    (["bogus=1"], "--set bogus: unknown scene field; allowed are"),
    (["level=abc"], "--set level=abc: allowed is an integer"),
    (["level=9"], "Scene.level = 9 is invalid"),
    (["dt=nan"], "Scene.dt = nan"),
    (["radius=inf"], "Scene.radius = inf"),
    (["xi=0"], "Scene.xi = 0"),
    (["polarity=1,2"], "Scene.polarity = (1.0, 2.0)"),
    (["polarity=a,b,c"], "--set polarity=a,b,c: allowed is a comma-separated list of numbers"),
    (["osmotic=maybe"], "--set osmotic=maybe: allowed values are true or false"),
    (["stepper=bogus"], "Scene.stepper = 'bogus'"),
    (["gamma1"], "allowed form is NAME=VALUE"),
]


@pytest.mark.parametrize("sets, needle", BAD_SETS, ids=[s[0] for s, _ in BAD_SETS])
def test_cellenv_run_with_a_bad_set_exits_2_with_the_message_and_writes_nothing(tmp_path, capsys, sets, needle):
    out = tmp_path / "out"
    argv = ["run", "migration", "--out", str(out), "--quiet", "--steps", "2"]
    for s in sets:
        argv += ["--set", s]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("cellenv run: ") and needle in err
    assert not out.exists()


def _run_cli_cleanly(argv):
    """cli.main must return (no traceback); returns its status."""
    try:
        return cli.main(argv)
    except Exception as e:                                  # a traceback is not a clean exit
        pytest.fail(f"cellenv {' '.join(argv)} raised {type(e).__name__}: {e}")


def test_a_scene_rejected_by_the_simulation_leaves_no_directory(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", "migration", "--out", str(out), "--quiet", "--set", "level=2"]
    for s in ("kappa=0", "gamma0=0", "gamma1=0", "osmotic=false"):
        argv += ["--set", s]
    assert _run_cli_cleanly(argv) == 2
    assert "Scene.dt = None" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("t_end", ["nan", "inf", "-5"])
def test_bad_t_end_is_rejected_naming_it_and_writes_nothing(tmp_path, capsys, t_end):
    out = tmp_path / "out"
    assert _run_cli_cleanly(["run", "migration", "--out", str(out), "--quiet", "--set", "level=2",
                             f"--t-end={t_end}"]) == 2
    assert "--t-end" in capsys.readouterr().err
    assert not out.exists()


def test_the_cellenv_executable_exits_non_zero_on_a_bad_set(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "cellenv", "run", "migration", "--out", str(out), "--quiet",
                        "--set", "kappa=-1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    assert "Scene.kappa = -1.0 is invalid: allowed is a finite number >= 0" in r.stderr
    assert not out.exists()


def test_validate_with_a_bad_set_names_the_field(capsys):
    assert cli.main(["validate", "migration", "--level", "2", "--set", "gamma1=nan", "--json"]) == 2
    err = capsys.readouterr().err
    assert "Scene.gamma1 = nan" in err and "allowed" in err
