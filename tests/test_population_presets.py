"""solver.population_preset: the named populations build, say what to expect, take overrides and
refuse bad ones by name."""
import dataclasses

import numpy as np
import pytest

import solver
from solver.population_presets import hexagonal_cluster
from solver.physics.doublet import doublet_shape


@pytest.mark.parametrize("name", sorted(solver.POPULATION_PRESETS))
def test_presets_build_populations_that_do_not_overlap(name):
    p = solver.population_preset(name, level=1)
    pop = p.build()
    assert isinstance(pop, solver.Population) and pop.k == p.k == len(p.scenes)
    assert np.allclose(pop.centroids, np.array(p.centers), atol=1e-9)
    assert p.duration > 0 and len(p.description) > 80
    pop.step(5)
    assert (pop.interpenetrations() == 0).all()


def test_doublet_and_cluster_are_what_their_descriptions_say():
    d = solver.population_preset("doublet")
    assert d.k == 2 and d.cell_adhesion > 0
    assert f"{doublet_shape(d.cell_adhesion)['cos_phi']:g}" in d.description
    c = solver.population_preset("cluster")
    assert c.k == 7 and c.cell_adhesion > 0
    assert all(s.gamma1 > 0 and s.polarity == c.scenes[0].polarity for s in c.scenes)   # one direction: it migrates
    gaps = np.linalg.norm(np.array(c.centers)[1:] - np.array(c.centers)[0], axis=1)
    assert np.allclose(gaps, gaps[0])                                                   # a hexagon around a centre


def test_overrides_change_preset_or_every_scene_and_bad_ones_are_named():
    p = solver.population_preset("cluster", level=2, cell_adhesion=0.1, duration=0.5)
    assert all(s.level == 2 for s in p.scenes) and p.cell_adhesion == 0.1 and p.duration == 0.5
    assert solver.population_preset("cluster").scenes[0].level == 3                     # the preset itself is frozen
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.duration = 2.0
    with pytest.raises(ValueError, match=r"unknown field\(s\) 'colour'.*allowed are"):
        solver.population_preset("cluster", colour="red")
    with pytest.raises(ValueError, match=r"unknown population preset 'triplet': allowed are doublet, cluster"):
        solver.population_preset("triplet")
    with pytest.raises(ValueError, match=r"duration=-1.*allowed is a finite number > 0"):
        solver.population_preset("doublet", duration=-1)
    with pytest.raises(ValueError, match=r"2 scenes but 3 centers"):
        solver.population_preset("doublet", centers=((0, 0, 0), (3, 0, 0), (6, 0, 0)))
    with pytest.raises(ValueError, match="overlap"):
        solver.population_preset("doublet", centers=((0, 0, 0), (1.0, 0, 0))).build()


@pytest.mark.parametrize("k", [1, 2, 3, 4, 7, 19])
def test_hexagonal_cluster_packs_neighbours_at_the_spacing(k):
    c = hexagonal_cluster(k, 2.1)
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    if k > 1:
        assert np.isclose(d[d > 0].min(), 2.1)
    assert c.shape == (k, 3) and (c[:, 2] == 0).all()
    with pytest.raises(ValueError, match="allowed is an int in 1..19"):
        hexagonal_cluster(0, 2.1)
