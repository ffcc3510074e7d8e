"""The force balance of each cell of a resting doublet (docs/theory/many_cells.md §4.5).

contact_forces() leaves nothing out of a cell's net force: Σ_i F_i over the cell (its own forces,
the contact's point part and its area part) equals Σ_b contact_forces()[a, b], and equals the
summed friction force Σ_i ζ_i v_i (no flow, no contact friction).  At rest under ALE the normal
velocities vanish, so what is left of the net contact force is carried by the tangential slip of
the membrane within the contact range — the pinning force of a contact line the mesh holds (§11a),
which shrinks as the mesh is refined at fixed δ."""
import numpy as np
import pytest

from solver.simulation import Simulation
from solver.validation.population import contact_balance, doublet_population


def _parts(pop, a):
    """(net contact force, Σ F_i, Σ ζ_i v_i, normal drag, tangential drag within range, scale) of cell a."""
    b = contact_balance(pop, a)
    return b["contact"], b["forces"], b["friction"], b["normal"], b["slip_near"], b["scale"]


def _relax(level, t_end, checks):
    pop = doublet_population(0.5, level=level, cell_range=0.25)      # from the lens of W/2: the disc grows
    seen = []
    marks = iter(np.linspace(0.0, t_end, checks + 1)[1:])
    mark = next(marks)
    while pop.time < t_end:
        pop.step(1)
        if pop.time >= mark:
            seen.append([_parts(pop, a) for a in range(2)])
            assert int(pop.interpenetrations().sum() + pop.edge_crossings().sum()) == 0
            mark = next(marks, np.inf)
    return pop, seen


def test_net_contact_force_is_the_cells_whole_net_force_and_at_rest_its_contact_slip():
    pop, seen = _relax(level=2, t_end=1.2, checks=3)
    for row in seen:
        for fc, fsum, drag, _, _, scale in row:
            assert np.abs(fc - fsum).max() <= 1e-12 * scale        # nothing left out of contact_forces()
            assert np.abs(fsum - drag).max() <= 1e-12 * scale      # ζ_i v_i = F_i vertex by vertex
    # the area part of the contact gradient sums to zero over the cell: the cell's forces less its
    # own forces (a bare cell at the same positions) less the point part
    c = pop.cells[0]
    x = c.vertices.copy()
    bare = Simulation(c.scene, (x, c.mesh.faces))
    st = pop.field.state()
    point = st.force[:x.shape[0]]
    area_part = c.force_at(x) - bare.force_at(x) - point
    assert np.abs(area_part).max() > 1e-3                         # it is there (the rim's tension drop)
    assert np.abs(area_part.sum(axis=0)).max() <= 1e-12 * np.abs(area_part).sum()
    # converging: the normal drag decays; the net contact force is then the in-range tangential slip
    first, last = seen[0][0], seen[-1][0]
    fc, _, _, drag_n, drag_t, _ = last
    assert np.linalg.norm(drag_n) <= 0.2 * np.linalg.norm(first[3])
    assert np.linalg.norm(drag_n) <= 0.02 * np.linalg.norm(fc)
    assert np.linalg.norm(fc - drag_t - drag_n) <= 0.01 * np.linalg.norm(fc)   # (the rest: slip out of range)


@pytest.mark.slow
def test_the_contact_slip_at_rest_shrinks_as_the_mesh_is_refined():
    """At fixed δ = 0.25 the resting doublet's net contact force falls from 162 to 642 vertices per cell."""
    net = {}
    for level in (2, 3):
        pop, seen = _relax(level=level, t_end=2.0, checks=1)
        net[level] = float(np.linalg.norm(seen[-1][0][0]))
    assert net[3] <= 0.6 * net[2]
