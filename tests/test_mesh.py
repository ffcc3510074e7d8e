"""Mesh generators and the validity checks applied to user meshes."""
import numpy as np
import pytest

from solver import Mesh, MeshError, icosphere, icosphere_by_edge_length, periodic_patch
from solver.mesh.geometry import volume


@pytest.mark.parametrize("level", [0, 1, 2, 3, 4])
def test_icosphere_counts_and_orientation(level):
    m = icosphere(level, radius=3.0)
    assert m.n_vertices == 10 * 4 ** level + 2
    assert m.n_faces == 20 * 4 ** level
    assert m.topology.euler_characteristic == 2
    assert np.allclose(np.linalg.norm(m.vertices, axis=1), 3.0)
    # outward: every face normal points away from the centre
    p = m.vertices[m.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (np.einsum("ij,ij->i", n, p.mean(axis=1)) > 0).all()
    assert volume(m.vertices, m.faces) > 0
    val = m.topology.valence()
    assert (val == 5).sum() == 12 and ((val == 5) | (val == 6)).all()
    Mesh.from_arrays(m.vertices, m.faces)          # passes its own validation


def test_icosphere_by_edge_length_picks_nearest_level():
    for target, level in [(1.5, 3), (0.75, 4), (0.4, 5)]:
        m = icosphere_by_edge_length(10.0, target)
        assert m.n_vertices == 10 * 4 ** level + 2
        assert abs(np.log(m.edge_lengths().mean() / target)) < np.log(1.45)


def test_topology_quads_are_consistent():
    m = icosphere(2)
    t = m.topology
    faces = {tuple(np.roll(f, -k)) for f in m.faces for k in range(3)}
    for (i, j), (k, l) in zip(t.edges, t.edge_opposite):
        assert (i, j, k) in faces and (j, i, l) in faces


def test_periodic_patch_is_a_torus_of_near_equilateral_triangles():
    m = periodic_patch(12.2, 21.1, 12, 24)
    assert m.is_periodic and m.topology.euler_characteristic == 0
    assert m.n_vertices == 288 and m.n_faces == 576
    lengths = m.edge_lengths()
    assert lengths.max() / lengths.min() < 1.003          # the A1 box is equilateral to 0.1 %
    p = m.corner_positions()
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (n[:, 2] > 0).all()                           # all normals +z
    assert np.isclose(0.5 * np.linalg.norm(n, axis=1).sum(), 12.2 * 21.1)


def test_periodic_patch_rejects_bad_sizes():
    with pytest.raises(ValueError, match="ny must be even"):
        periodic_patch(1.0, 1.0, 4, 5)
    with pytest.raises(ValueError, match="lx"):
        periodic_patch(-1.0, 1.0, 4, 4)


# ---- validity checks on user input --------------------------------------------------------

def _octahedron(shift=0.0):
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v + shift, f


def test_octahedron_is_valid():
    v, f = _octahedron()
    m = Mesh.from_arrays(v, f)
    assert m.topology.euler_characteristic == 2


@pytest.mark.parametrize("mutate, message", [
    (lambda v, f: (v, f[:, ::-1]), "counter-clockwise"),
    (lambda v, f: (v, f[1:]), "boundary edge"),
    (lambda v, f: (np.vstack([v, [[5, 5, 5]]]), f), "vertex 6 is not used"),
    (lambda v, f: (v, np.vstack([f[:-1], [[0, 3, 9]]])), "outside"),
    (lambda v, f: (v, np.vstack([f[:-1], [[0, 0, 5]]])), "repeats a vertex"),
    (lambda v, f: (np.where(np.arange(6)[:, None] == 2, np.nan, v), f), "vertex 2 has a non-finite"),
    (lambda v, f: (v, np.vstack([f, f[:1]])), "half-edge"),
    (lambda v, f: (v[:, :2], f), "shape"),
])
def test_invalid_meshes_are_rejected_with_the_culprit_named(mutate, message):
    v, f = mutate(*_octahedron())
    with pytest.raises(MeshError, match=message):
        Mesh.from_arrays(v, f)


def test_inconsistent_orientation_of_one_face_is_rejected():
    v, f = _octahedron()
    f = f.copy()
    f[3] = f[3, ::-1]
    with pytest.raises(MeshError, match="half-edge"):
        Mesh.from_arrays(v, f)


def test_two_components_are_rejected():
    v1, f1 = _octahedron()
    v2, f2 = _octahedron(shift=5.0)
    with pytest.raises(MeshError, match="connected components"):
        Mesh.from_arrays(np.vstack([v1, v2]), np.vstack([f1, f2 + 6]))


def test_non_manifold_vertex_is_rejected():
    # two octahedra sharing one vertex (a "bow tie" of surfaces)
    v1, f1 = _octahedron()
    v2, f2 = _octahedron(shift=np.array([2.0, 0, 0]))
    v = np.vstack([v1, v2[[0, 2, 3, 4, 5]]])          # v2's vertex 1 (at x=1) is v1's vertex 0
    remap = np.array([6, 0, 7, 8, 9, 10])
    f = np.vstack([f1, remap[f2]])
    with pytest.raises(MeshError, match="non-manifold"):
        Mesh.from_arrays(v, f)


def test_genus_one_mesh_is_rejected_by_euler_characteristic():
    m = periodic_patch(3.0, 3.0, 3, 4)
    # a torus embedded in 3D: wrap the patch around (Euler characteristic 0)
    u = 2 * np.pi * m.vertices[:, 0] / 3.0
    w = 2 * np.pi * m.vertices[:, 1] / 3.0
    xyz = np.stack([(3 + np.cos(w)) * np.cos(u), (3 + np.cos(w)) * np.sin(u), np.sin(w)], axis=1)
    with pytest.raises(MeshError, match="Euler characteristic"):
        Mesh.from_arrays(xyz, m.faces)


def test_degenerate_and_inverted_faces_are_rejected():
    m = icosphere(2)
    v = m.vertices.copy()
    f0 = m.faces[0]
    v[f0[2]] = 0.5 * (v[f0[0]] + v[f0[1]])            # collapse face 0 onto its edge
    with pytest.raises(MeshError, match="degenerate"):
        Mesh.from_arrays(v, m.faces)
    v = m.vertices.copy()
    i = m.faces[0, 0]
    ring = m.topology.neighbor_idx[m.topology.neighbor_ptr[i]:m.topology.neighbor_ptr[i + 1]]
    ring = ring[ring != i]
    c = v[ring].mean(axis=0)
    v[i] = c + 1.6 * (v[ring[0]] - c)                 # drag the vertex across its one-ring: faces fold over
    with pytest.raises(MeshError, match="inverted"):
        Mesh.from_arrays(v, m.faces)
