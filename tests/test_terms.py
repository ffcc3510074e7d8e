"""solver.Term: a user term enters every consumer of the model (forces, energies, dt limit, stabilizer,
remeshing, checkpoints) without a change to the solver (docs/theory/terms.md)."""
import numpy as np
import pytest

import solver
from solver.checkpoint import CheckpointError


# -- the new term: a harmonic trap on the vertices, U = k/2 Σ_i |x_i − c|² ------------------------------
@solver.register_term("test_trap")
class Trap(solver.Term):
    name = "trap"

    def __init__(self, k=0.02, center=(2.0, 0.0, 0.0)):
        self.k, self.center = float(k), np.asarray(center, dtype=np.float64)

    def add_forces(self, g, out):
        d = g.X - self.center
        out -= self.k * d
        return 0.5 * self.k * float(np.einsum("ij,ij->", d, d))

    def normal_stiffness(self, g):
        return np.full(g.n_vertices, self.k)

    def config(self):
        return {"type": "test_trap", "k": self.k, "center": self.center.tolist()}


def _fd_check(sim):
    x = np.array(sim.vertices)
    d = np.random.default_rng(1).standard_normal(x.shape)
    h = 1e-5 * float(np.abs(x).max())
    fd = (sim.energy_at(x + h * d).total - sim.energy_at(x - h * d).total) / (2 * h)
    assert fd == pytest.approx(-float(np.sum(sim.force_at(x) * d)), rel=1e-6)


@pytest.mark.parametrize("stepper", ["explicit", "semi-implicit"])
def test_trap_term_shows_up_passes_fd_and_pulls_the_cell(stepper):
    sim = solver.Simulation(solver.Scene(level=2, stepper=stepper), terms=[Trap(k=0.005)])
    en = sim.energies
    assert set(en) == {"osmotic", "tension", "bending", "trap"} and en.total == pytest.approx(sum(en.values()))
    _fd_check(sim)
    c0 = sim.centroid
    sim.run(steps=20)
    assert sim.centroid[0] - c0[0] > 0 and abs(sim.centroid[1] - c0[1]) < 1e-9    # towards the trap on x
    assert sim.energies["trap"] < en["trap"]
# ------------------------------------------------------------------------------------------------------


def test_trap_term_survives_lagrangian_remeshing():
    scene = solver.Scene(level=2, remesh=True, remesh_every=10**6, mesh_motion="lagrangian")
    sim = solver.Simulation(scene, terms=[Trap(k=0.05)])
    c0 = sim.centroid
    for _ in range(8):
        sim.run(steps=5)
        u = sim.energies.total
        rep = sim.remesh()
        assert rep.before["energy"] == pytest.approx(u, rel=1e-12)     # the remesher's U holds the trap
        if rep.n_operations == 0:                                      # relaxation only: projected
            assert abs(sim.last_remesh.gaps["energy"]) < 1e-5
    assert any(r.topology_changed for r in sim.remesh_history) and "trap" in sim.energies
    assert sim.centroid[0] > c0[0]
    _fd_check(sim)


def test_checkpoint_resumes_a_registered_term_bitwise_and_refuses_an_unregistered_one(tmp_path):
    scene = solver.Scene(level=2, remesh=True, remesh_every=4)
    a = solver.Simulation(scene, terms=[Trap()])
    a.run(steps=6)
    b = solver.Simulation.from_checkpoint(a.save_checkpoint(tmp_path / "c.npz"))
    assert isinstance(b.terms.terms[0], Trap) and b.terms.terms[0].center.tolist() == [2.0, 0.0, 0.0]
    a.run(steps=6)
    b.run(steps=6)
    assert np.array_equal(a.vertices, b.vertices) and a.energies == b.energies

    class Unsaved(solver.Term):
        name = "unsaved_trap"
        add_forces = Trap.add_forces
        k, center = 0.01, np.zeros(3)

    c = solver.Simulation(scene, terms=[Unsaved()])
    with pytest.raises(CheckpointError, match="unsaved_trap"):
        c.save_checkpoint(tmp_path / "d.npz")
    assert not (tmp_path / "d.npz").exists()


def test_checkpoint_with_a_term_type_that_is_not_registered_is_refused(tmp_path, monkeypatch):
    from solver.physics import term
    path = solver.Simulation(solver.Scene(level=1), terms=[Trap()]).save_checkpoint(tmp_path / "c.npz")
    monkeypatch.delitem(term._REGISTRY, "test_trap")
    with pytest.raises(CheckpointError, match="test_trap"):
        solver.Simulation.from_checkpoint(path)


def test_energies_is_a_mapping_with_the_old_attributes():
    sim = solver.Simulation(solver.preset("migration", level=2))
    en = sim.energies
    assert list(en) == ["osmotic", "tension", "bending"]
    assert en["bending"] == en.bending and en["tension"] == en.tension and en["osmotic"] == en.osmotic
    assert en.total == en.osmotic + en.tension + en.bending and np.isfinite(en.total_mean_curvature)
    d = sim.diagnostics()
    assert all(d["energy_" + k] == v for k, v in en.items())
    with pytest.raises(KeyError):
        en["trap"]


def test_body_force_is_a_term():
    sim = solver.Simulation(solver.preset("poiseuille"), check_stability=False)
    assert sim.terms.names == ("body_force",) and sim.energies["body_force"] == 0.0
    assert sim.terms.terms[0].config()["type"] == "counterflow_slabs"
    x = np.array(sim.vertices)
    assert np.abs(sim.force_at(x)).max() == 0.0          # a given force: not part of −∂U/∂x
    assert np.abs(sim.velocities[:, 0]).max() > 0


class _Friction(solver.Term):
    name = "drag"

    def add_forces(self, g, out):
        return 0.0

    def friction(self, g):
        return np.full(g.n_vertices, 3.0)


@pytest.mark.parametrize("over", [{}, {"stepper": "semi-implicit"}, {"eta_s": 1.0, "zeta_s": 1.0}])
def test_added_friction_is_the_scene_friction_raised(over):
    """A term adding ξ_i = 3 everywhere gives the velocities of a scene with ξ + 3 (no flow)."""
    scene = solver.preset("migration", level=2, mesh_motion="lagrangian", **over)
    sim = solver.Simulation(scene, terms=[_Friction()])
    ref = solver.Simulation(scene.replace(xi=scene.xi + 3.0, dt=sim.dt, pi0=sim.pi0))
    for _ in range(3):
        v, w = sim.velocities, ref.velocities
        assert np.allclose(v, w, rtol=0, atol=1e-8 * np.abs(w).max())
        sim.step(1)
        ref.step(1)
    assert np.allclose(sim.vertices, ref.vertices, rtol=0, atol=1e-10 * scene.radius)


class _AreaWeights(solver.Term):
    """U = c Σ_i A_i through the core's face pass: the same forces as a tension Γ₀ + c."""
    name = "extra_tension"

    def __init__(self, c):
        self.c = c

    def add_forces(self, g, out):
        return self.c * float(g.A.sum())

    def area_weights(self, g):
        return np.full(g.n_vertices, self.c)


def test_area_weights_enter_the_fused_face_pass():
    scene = solver.Scene(level=2, gamma0=1.0)
    sim = solver.Simulation(scene, terms=[_AreaWeights(0.5)])
    ref = solver.Simulation(scene.replace(gamma0=1.5, pi0=sim.pi0))
    x = np.array(sim.vertices)
    assert np.allclose(sim.force_at(x), ref.force_at(x), rtol=0, atol=1e-12 * np.abs(ref.force_at(x)).max())
    assert sim.energies.total == pytest.approx(ref.energies.total, rel=1e-12)
    _fd_check(sim)


class _HalfStep(solver.Term):
    name = "guard"

    def add_forces(self, g, out):
        return 0.0

    def max_step_fraction(self, g, displacement):
        return 0.5


def test_max_step_fraction_shortens_the_recorded_step():
    scene = solver.Scene(level=2, dt=0.01)
    sim = solver.Simulation(scene, terms=[_HalfStep()])
    ref = solver.Simulation(scene)
    v = sim.velocities
    x0 = np.array(sim.vertices)
    sim.step(1)
    ref.step(1)
    assert sim.dt_history[-1, 1] == 0.005 and sim.time == 0.005
    assert np.allclose(np.array(sim.vertices), x0 + 0.005 * v, rtol=0, atol=1e-15)


def test_stiffness_bounds_the_explicit_limit():
    scene = solver.Scene(level=2)
    free = solver.Simulation(scene).stability_limit()
    stiff = Trap(k=1e3)
    sim = solver.Simulation(scene, terms=[stiff])
    zeta = scene.xi * sim.vertex_areas
    assert sim.stability_limit() <= 2.0 * zeta.min() / stiff.k * (1 + 1e-12) < free


def test_bad_terms_are_refused_naming_the_problem():
    with pytest.raises(TypeError, match="solver.Term"):
        solver.Simulation(solver.Scene(level=1), terms=[object()])
    with pytest.raises(ValueError, match="'bending'"):
        solver.Simulation(solver.Scene(level=1), terms=[type("B", (Trap,), {"name": "bending"})()])
    with pytest.raises(ValueError, match="'trap'"):
        solver.Simulation(solver.Scene(level=1), terms=[Trap(), Trap()])


class _ForceOnly(Trap):
    """The trap without its stiffness bound (the bench reference takes forces and area weights only)."""
    name = "trap_forces"
    normal_stiffness = solver.Term.normal_stiffness


def test_bench_reference_iterates_the_same_terms():
    from cellenv.bench.reference_step import ReferenceStep
    scene = solver.preset("migration", level=2)
    sim = solver.Simulation(scene, terms=[_ForceOnly(), _AreaWeights(0.3)])
    ref = ReferenceStep.from_simulation(sim)
    v = sim.velocities
    assert np.abs(ref.velocity() - v).max() <= 1e-10 * np.abs(v).max()
    assert all(ref.energies[k] == pytest.approx(e, rel=1e-10, abs=1e-10 * sim.energies.total)
               for k, e in sim.energies.items())
    with pytest.raises(ValueError, match="'trap'.*normal_stiffness"):
        ReferenceStep.from_simulation(solver.Simulation(scene, terms=[Trap()]))


class _Shell(solver.Term):
    """U = k/2 Σ_i (|x_i| − R)²: stiff along the normals of a sphere about the origin."""
    name = "shell"

    def __init__(self, k, R):
        self.k, self.R = k, R

    def add_forces(self, g, out):
        r = np.sqrt(np.einsum("ij,ij->i", g.X, g.X))
        out -= (self.k * (r - self.R) / r)[:, None] * g.X
        return 0.5 * self.k * float((r - self.R) @ (r - self.R))

    def normal_stiffness(self, g):
        return np.full(g.n_vertices, self.k)


class _UndeclaredShell(_Shell):
    normal_stiffness = solver.Term.normal_stiffness


def test_declared_stiffness_is_treated_implicitly_by_the_stabilizer():
    """At 20× the term's explicit limit 2ζ/k the semi-implicit step is stable only if the term
    declares its normal stiffness (then it relaxes to the shell), and the explicit dt respects it."""
    scene = solver.Scene(level=2)
    k = 50.0
    dt = 20 * 2 * scene.xi * solver.Simulation(scene).vertex_areas.min() / k
    semi = scene.replace(stepper="semi-implicit", dt=dt)
    sim = solver.Simulation(semi, terms=[_Shell(k, 10.1)], check_stability=False)
    sim.run(steps=40)
    r = np.linalg.norm(np.asarray(sim.vertices), axis=1)
    assert np.abs(r - 10.1).max() < 0.01
    with pytest.raises(solver.SolverError):
        solver.Simulation(semi, terms=[_UndeclaredShell(k, 10.1)], check_stability=False).run(steps=40)
    explicit = solver.Simulation(scene, terms=[_Shell(k, 10.1)])
    assert explicit.dt <= scene.dt_safety * dt / 20 * (1 + 1e-12)
    explicit.run(steps=40)
    assert np.isfinite(explicit.energies.total)


def test_negative_friction_is_refused_naming_the_term():
    bad = type("Bad", (_Friction,), {"friction": lambda self, g: np.full(g.n_vertices, -1.0)})()
    with pytest.raises(ValueError, match="'drag'.*friction.*-1.0 at vertex 0"):
        solver.Simulation(solver.Scene(level=1), terms=[bad]).velocities


class _Buffered(solver.Term):
    """A term with a per-vertex buffer, rebuilt for every topology."""
    name = "buffered"

    def __init__(self, n=None):
        self.buf = None if n is None else np.zeros(n)

    def add_forces(self, g, out):
        assert self.buf.shape == (g.n_vertices,) == (g.topology.n_vertices,)
        return 0.0

    def for_topology(self, topology):
        return _Buffered(topology.n_vertices)


def test_for_topology_rebuilds_a_term_for_every_new_mesh():
    m = solver.icosphere(2, 10.0)
    l_d = 0.7 * float(m.edge_lengths(m.vertices).mean())       # finer than the mesh: the passes split
    sim = solver.Simulation(solver.Scene(level=2, remesh=True, remesh_every=2, l_d=l_d), terms=[_Buffered()])
    sim.run(steps=6)
    assert sim.remesh_history[0].topology_changed and sim.mesh.n_vertices > m.n_vertices
    assert sim.terms.terms[0].buf.shape == (sim.mesh.n_vertices,)
