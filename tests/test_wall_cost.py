"""The wall term's fast paths give what the plain evaluation gives: the fused per-point pass (forces, φ, s,
energy) against signed_distance + the contact law wall by wall; a Grid's per-vertex memory against a fresh
interpolation along a random walk; the gradient bound the memory relies on; the step guard's shortcut
against its rules; the lazily made vertex normals; the bench rows that measure the cost."""
import numpy as np
import pytest

from solver.physics.term import TermGeometry
from solver.physics.walls import GAP_FRACTION, GRID_FAR, RANGE_FRACTION, WallTerm
from solver.walls import Box, Cylinder, Grid, Plane, Sphere
from solver.walls.distance import GridMemory, _grid, grid_gradient_bound, signed_distance
from solver.walls.law import evaluate


def _grid_sphere(radius=10.6, n=29, lo=-14.0):
    x = np.linspace(lo, -lo, n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    return Grid(radius - np.sqrt(X ** 2 + Y ** 2 + Z ** 2), (lo, lo, lo), x[1] - x[0])


WALLS = (Plane((0, 0, -10.6), (0, 0.1, 1)), Cylinder(10.5, (1, 0, 0)), Sphere((11.0, 0, 0), 0.5),
         Sphere((0, 0, 0), 10.6, inside=True), Box((10.3, -2, -2), (14, 2, 2), rounding=0.5),
         Box((-10.6, -10.6, -10.6), (10.6, 10.6, 10.6), inside=True, rounding=3.0), _grid_sphere())


def _points(n=600, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1)[:, None] * rng.uniform(9.0, 10.3, size=(n, 1))


def _geometry(X, A):
    F = np.array([[0, 1, 2]])
    return TermGeometry(X, A, np.zeros_like(X), np.zeros((1, 3)), np.ones(1), 1.0, np.zeros(3), F, None)


def test_the_fused_pass_gives_the_per_wall_evaluation_bit_for_bit():
    X = _points()
    A = np.random.default_rng(1).uniform(0.1, 0.3, size=X.shape[0])
    delta, W, xi_w = 0.8, 0.3, 0.7
    term = WallTerm(WALLS, range=delta, adhesion=W, friction=xi_w)
    geo = _geometry(X, A)
    out = np.zeros_like(X)
    energy = term.add_forces(geo, out)
    force, phi, s = np.zeros_like(X), np.zeros(X.shape[0]), np.zeros(X.shape[0])
    d_all = []
    for w in WALLS:
        d, g = np.empty(X.shape[0]), np.empty_like(X)
        signed_distance(w, X, d, g)
        p, dp, _, sw = evaluate(d, delta, W)
        near = d < GRID_FAR * delta                    # a Grid reports a bound beyond 1.5 δ, with φ = φ' = s = 0
        force -= np.where(near & (dp != 0), A * dp, 0.0)[:, None] * g
        phi += p
        s += sw
        d_all.append(np.where(near, d, np.nan))
    assert np.array_equal(out, force) and np.array_equal(term.area_weights(geo), phi)
    assert np.array_equal(term.friction(geo), xi_w * s)
    in_order = 0.0                                     # U_c summed over the vertices in range, in index order
    for i in np.flatnonzero(phi):
        in_order += A[i] * phi[i]
    assert energy == in_order and energy == pytest.approx(float(np.dot(A, phi)), rel=1e-13)
    assert (phi != 0).sum() > 50                       # the points do meet the walls
    d_term = term._d
    ok = ~np.isnan(np.array(d_all))
    assert np.array_equal(d_term[ok], np.array(d_all)[ok])   # the distances read later (stiffness, guard)
    assert np.all(d_term[-1][~ok[-1]] >= GRID_FAR * delta)


@pytest.mark.parametrize("kind", ["sphere", "zigzag"])
def test_a_grid_memory_gives_what_a_fresh_interpolation_gives_along_a_random_walk(kind):
    rng = np.random.default_rng(7)
    if kind == "sphere":
        wall, far = _grid_sphere(), 0.75
        X = _points(500, seed=2)
    else:                                              # rough data: the gradient bound matters
        wall, far = Grid(rng.uniform(-1.0, 3.0, size=(9, 8, 10)), (0.0, 0.0, 0.0), (0.5, 0.6, 0.4)), 0.5
        X = rng.uniform(0.0, 3.5, size=(500, 3))
    n = X.shape[0]
    mem = GridMemory(wall, n, far)
    d_mem, g_mem = np.empty(n), np.empty((n, 3))
    remembered = 0
    for step in range(40):
        X = X + rng.normal(size=X.shape) * (0.3 if step % 10 == 9 else 0.01)
        signed_distance(wall, X, d_mem, g_mem, far=far, memory=mem)
        remembered += int((mem.radius2 > 0).sum())
        d, g = np.empty(n), np.empty((n, 3))
        _grid(X, wall.params(), wall.values, wall.cell_lower_bound, np.inf, d, g)     # every point interpolated
        within = d < far
        assert np.array_equal(d_mem[within], d[within]) and np.array_equal(g_mem[within], g[within])
        lb = np.empty(n)
        _grid(X, wall.params(), wall.values, wall.cell_lower_bound, -np.inf, lb, np.empty((n, 3)))  # cell bounds
        beyond = ~within & np.isfinite(d)
        assert np.array_equal(d_mem[beyond], np.maximum(lb[beyond], far))
        assert np.array_equal(np.isinf(d_mem), np.isinf(d))
    assert remembered > 0


def test_the_grid_gradient_bound_holds_on_rough_data():
    rng = np.random.default_rng(11)
    worst = 0.0
    for trial in range(6):
        V = rng.normal(size=(6, 7, 6)) if trial % 2 else np.indices((6, 7, 6)).sum(axis=0) % 2 * 2.0 - 1.0
        wall = Grid(V, (0.0, 0.0, 0.0), (0.7, 0.5, 0.9))
        P = rng.uniform(0.0, 1.0, size=(4000, 3)) * (np.array(V.shape) - 1) * np.array(wall.spacing)
        d, g = np.empty(P.shape[0]), np.empty_like(P)
        signed_distance(wall, P, d, g)
        ratio = np.linalg.norm(g, axis=1).max() / grid_gradient_bound(wall)
        assert ratio <= 1.0
        assert wall.lipschitz >= grid_gradient_bound(wall)   # what the step guard uses
        worst = max(worst, ratio)
    assert worst > 0.3                                 # the bound is not vacuous


def test_the_local_gradient_bound_holds_over_a_cells_neighbours():
    rng = np.random.default_rng(12)
    for trial in range(3):
        V = rng.normal(size=(7, 6, 8)) * (1 + 3 * (np.indices((7, 6, 8))[0] > 3))   # rougher on one side
        wall = Grid(V, (0.0, 0.0, 0.0), (0.7, 0.5, 0.9))
        n = np.array(V.shape)
        X = rng.uniform(0.0, 1.0, size=(1500, 3)) * (n - 1) * np.array(wall.spacing)
        step = rng.normal(size=X.shape)
        step *= (rng.uniform(0, min(wall.spacing), size=(X.shape[0], 1)) / np.linalg.norm(step, axis=1)[:, None])
        Y = X + step
        inside = np.all((Y >= 0) & (Y <= (n - 1) * np.array(wall.spacing)), axis=1)
        X, Y = X[inside], Y[inside]
        s = np.linspace(0.0, 1.0, 9)
        P = (X[:, None, :] + s[None, :, None] * (Y - X)[:, None, :]).reshape(-1, 3)
        d, g = np.empty(P.shape[0]), np.empty_like(P)
        signed_distance(wall, P, d, g)
        steepest = np.linalg.norm(g, axis=1).reshape(X.shape[0], -1).max(axis=1)
        bound = np.array([_step_bound(wall, x, min(wall.spacing)) for x in X])
        assert np.all(steepest <= bound)
        assert bound.min() < 0.8 * wall.gradient_bound          # the local bound is tighter somewhere


def test_the_catmull_rom_sums_behind_the_gradient_bound():
    from solver.walls.shapes import CR_SLOPE_SUM, CR_WEIGHT_SUM
    t = np.linspace(0.0, 1.0, 100001)
    w = 0.5 * np.array([-t**3 + 2 * t**2 - t, 3 * t**3 - 5 * t**2 + 2, -3 * t**3 + 4 * t**2 + t, t**3 - t**2])
    c = 0.5 * np.array([3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t + 1, 3 * t**2 - 2 * t])   # p' = Σ_j c_j Δ_j
    dw = 0.5 * np.array([-3 * t**2 + 4 * t - 1, 9 * t**2 - 10 * t, -9 * t**2 + 8 * t + 1, 3 * t**2 - 2 * t])
    # Σ_m w'_m v_m = Σ_j c_j (v_{j+1} − v_j) with c_j = −Σ_{m ≤ j} w'_m, and Σ_j c_j = 1 (linear data exact)
    assert np.allclose(-np.cumsum(dw, axis=0)[:3], c, atol=1e-12) and np.allclose(c.sum(axis=0), 1.0)
    assert np.allclose(w.sum(axis=0), 1.0)
    assert np.abs(c).sum(axis=0).max() == pytest.approx(CR_SLOPE_SUM, abs=1e-12)
    assert np.abs(w).sum(axis=0).max() == pytest.approx(CR_WEIGHT_SUM, abs=1e-12)


def test_the_gradient_bound_is_tight_for_linear_data_and_holds_where_the_old_rule_did_not():
    # two plates as one Grid (the bench's walls-grid): slope 1 along z, a kink midway between them
    n, lo = 26, -13.0
    z = np.broadcast_to((lo + np.arange(n))[None, None, :], (n, n, n))
    wall = Grid(np.minimum(z + 10.25, 10.25 - z), (lo, lo, lo), 1.0)
    P = np.random.default_rng(5).uniform(lo, -lo, size=(100000, 3))
    d, g = np.empty(P.shape[0]), np.empty_like(P)
    signed_distance(wall, P, d, g)
    steepest = np.linalg.norm(g, axis=1).max()
    assert steepest > 1.25                             # the previous rule (1.25 × the largest sample slope) failed
    assert steepest <= grid_gradient_bound(wall) == wall.lipschitz
    # linear data: away from the box's faces (where the interpolation clamps its indices) the local
    # bound is the slope itself
    lin = Grid(0.5 * np.indices((8, 8, 8))[2] + 1.0, (0.0, 0.0, 0.0), 0.5)
    assert np.allclose(lin.local_gradient_bound[2:5, 2:5, 2:5], 1.0)
    assert grid_gradient_bound(lin) > 1.0                 # the clamped faces overshoot


def _step_bound(wall, x, step):
    """The guard's bound on |∇d| along a step of length ``step`` from x: 1 for an analytic wall; for a
    Grid the local bound of x's cell if the step is no longer than the smallest spacing, else its
    global bound (wall.lipschitz)."""
    if not isinstance(wall, Grid):
        return 1.0
    u = (x - np.array(wall.origin)) / np.array(wall.spacing)
    n = np.array(wall.values.shape)
    if step > min(wall.spacing) or not np.all((u >= 0) & (u <= n - 1)):
        return wall.lipschitz
    c = np.minimum(np.floor(u).astype(int), n - 2)
    return min(wall.lipschitz, wall.local_gradient_bound[tuple(c)])


def _guard_rules(d, u, walls, X, f, delta, r):
    """The step guard's two rules, vertex by vertex (the specification of WallTerm.max_step_fraction)."""
    alpha = 1.0
    for dk, w in zip(d, walls):
        a = 1.0
        for i in range(u.shape[0]):
            un = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
            m = _step_bound(w, X[i], un) * un
            if m * a > f * dk[i]:
                a = f * dk[i] / m
            if dk[i] - m * a < delta and m * a > r * delta:
                a = r * delta / m
        alpha = min(alpha, a)
    return alpha


@pytest.mark.parametrize("scale", [1e-5, 1e-2, 0.3, 3.0])
def test_the_step_guard_gives_its_rules_for_small_and_large_steps(scale):
    walls = (WALLS[0], WALLS[1], WALLS[3], WALLS[6])
    X = _points(300, seed=3)
    A = np.full(X.shape[0], 0.2)
    term = WallTerm(walls, range=0.8)
    geo = _geometry(X, A)
    u = np.random.default_rng(4).normal(size=X.shape) * scale
    got = term.max_step_fraction(geo, u)
    want = _guard_rules(term._d, u, walls, X, GAP_FRACTION, 0.8, RANGE_FRACTION)
    assert got == want
    assert (got == 1.0) if scale == 1e-5 else (scale < 0.3 or got < 1.0)


def test_vertex_normals_are_made_when_first_read():
    calls = []

    def normals():
        calls.append(1)
        return np.tile([0.0, 0.0, 1.0], (3, 1))

    X = np.eye(3)
    geo = TermGeometry(X, np.ones(3), normals, np.zeros((1, 3)), np.ones(1), 1.0, [0, 0, 0], np.array([[0, 1, 2]]), None)
    assert not calls and geo.X.base is X and not geo.X.flags.writeable
    n = geo.vertex_normals
    assert calls == [1] and geo.vertex_normals is n and not n.flags.writeable
    assert geo.centroid.dtype == np.float64


def test_bench_step_has_wall_rows_with_their_overhead():
    from cellenv.bench.step import bench_step, step_table
    out = bench_step(levels=(1,), repeats=3, scenes=("walls", "walls-grid"), steppers=("explicit",), verbose=False,
                     budget_s=0.2)
    for name in ("walls", "walls-grid"):
        (row,) = out["results"][name]
        assert row["overhead"] == pytest.approx(row["median_ms"] / row["reference_median_ms"] - 1.0)
        assert f"| {name} | explicit | {row['n_vertices']} |" in step_table(out)
    assert "overhead" in step_table(out)
