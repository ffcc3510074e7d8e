"""Property-based tests of the remesher (hypothesis): random perturbations and operation sequences.

``REMESH_EXAMPLES=500 python -m pytest tests/test_remesh_properties.py`` runs a longer search.
"""
import os

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import solver
from solver.errors import MeshError
from solver.mesh.halfedge import HalfEdgeMesh
from solver.mesh.checks import check_combinatorics, check_geometry
from solver.remesh.remesher import RemeshParams, Remesher
from solver.remesh.ops import collapse_edge, flip_edge, split_edge

_SPHERE = solver.icosphere(2, 10.0)          # 162 vertices, mean edge ≈ 3
_L = float(_SPHERE.edge_lengths().mean())

SETTINGS = dict(max_examples=int(os.environ.get("REMESH_EXAMPLES", 40)), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _perturbed(seed, smooth, noise, radial):
    """The icosphere moved by a smooth tangential field, per-vertex tangential noise and a radial
    bump (amplitudes in units of the mean edge length)."""
    rng = np.random.default_rng(seed)
    X = _SPHERE.vertices
    r = X / np.linalg.norm(X, axis=1, keepdims=True)
    k = rng.normal(size=(3, 3)) / 10.0
    u = smooth * _L * np.sin(X @ k + rng.uniform(0, 2 * np.pi, 3))
    u += noise * _L * rng.uniform(-1, 1, X.shape)
    u -= (u * r).sum(axis=1, keepdims=True) * r
    bump = 1.0 + radial * np.sin(3 * r[:, 0]) * np.cos(2 * r[:, 1])
    return (X + u) * bump[:, None]


def _outward(X, F):
    """Every face normal points away from the volume centroid (no inverted face on a star-shaped cell)."""
    c = solver.mesh.geometry.volume_centroid(X, F)
    p = X[F]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return bool((np.einsum("ij,ij->i", n, p.mean(axis=1) - c) > 0).all())


@settings(**SETTINGS)
@given(seed=st.integers(0, 10_000), smooth=st.floats(0.0, 0.6), noise=st.floats(0.0, 0.15),
       radial=st.floats(0.0, 0.08), ratio=st.floats(0.6, 1.5), lam=st.sampled_from([0.001, 0.01, 0.1, 0.5]),
       correction=st.sampled_from(["full", "project", "off"]), floor=st.sampled_from([0.0, 15.0, 25.0]))
def test_random_perturbations_keep_a_valid_mesh(seed, smooth, noise, radial, ratio, lam, correction, floor):
    X = _perturbed(seed, smooth, noise, radial)
    F = _SPHERE.faces
    try:
        check_geometry(X, F)
    except MeshError:
        assume(False)
    assume(_outward(X, F))
    rng = np.random.default_rng(seed)
    fields = rng.uniform(0.0, 1.0, (X.shape[0], 2))
    labels = rng.integers(1, 4, X.shape[0])
    params = RemeshParams(l_d=ratio * _L, lam_relax=lam, lam_acc=lam, correction=correction,
                          min_angle_deg=floor, check=True)          # half-edge invariants every pass
    rm = Remesher(params, kappa=1.0)
    topo = solver.mesh.topology.build_topology(F, X.shape[0])
    for _ in range(3):
        res = rm.run(X, F, topo, fields=fields, labels=labels)
        n_old = X.shape[0]
        X, F, topo = res.vertices, res.faces, res.topology
        check_combinatorics(F, X.shape[0])                         # closed, oriented, manifold, χ = 2
        check_geometry(X, F)                                       # no degenerate or folded face
        assert _outward(X, F)
        assert topo.n_vertices - topo.n_edges + topo.n_faces == 2
        assert res.fields.min() >= -1e-12 and res.fields.max() <= 1.0 + 1e-12
        kept = res.vertex_map >= 0
        assert res.vertex_map.shape == (n_old,)
        assert (res.labels[res.vertex_map[kept]] == labels[kept]).all()
        assert set(np.unique(res.labels)) <= {1, 2, 3}
        assert 3 <= topo.valence().min() and topo.valence().max() <= 12
        fields, labels = res.fields, res.labels


_OPS = st.lists(st.tuples(st.sampled_from(["split", "flip", "collapse"]), st.floats(0.0, 1.0,
                                                                                    exclude_max=True)),
                min_size=1, max_size=60)


@settings(**SETTINGS)
@given(ops=_OPS, level=st.sampled_from([1, 2]))
def test_random_operation_sequences_keep_the_invariants(ops, level):
    m = solver.icosphere(level, 1.0)
    f0 = np.linspace(0.0, 1.0, m.n_vertices)[:, None]
    he = HalfEdgeMesh(m.vertices, m.faces, fields=f0)
    done = 0
    for op, where in ops:
        e = int(where * he.cnt[2])
        if op == "split":
            done += split_edge(he, e) >= 0
        elif op == "flip":
            done += flip_edge(he, e)
        else:
            done += collapse_edge(he, e) >= 0
        msg = he.invariant_violation()
        assert msg is None, f"after {op} of edge {e}: {msg}"
        assert he.n_vertices - he.n_edges + he.n_faces == 2
        assert he.n_vertices >= 4
    live = he.vh[: he.cnt[0]] >= 0
    vals = he.fields[: he.cnt[0]][live]
    assert vals.min() >= 0.0 and vals.max() <= 1.0                  # convex combinations only
    he.compact()
    faces, topo = he.dense_arrays()
    check_combinatorics(faces, he.n_vertices)
    assert (np.diff(topo.neighbor_ptr) - 1 == he.val[: he.n_vertices]).all()
