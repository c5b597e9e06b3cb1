"""agents/particles.py: the street particle filter drives its particles by the vehicle's own
rules (a StreetFleet of the truth's model) and keeps them on the centre lines."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from agents.grid import Grid
from agents.particles import StreetParticles
from world.scenario import load_scenario, with_overrides
from world.streets import TURNS, StreetNetwork, StreetTarget, street_target

SMALL = {"grid.width": 300.0, "grid.height": 300.0, "target.street_spacing": 100.0}


def test_particles_stay_on_the_centre_lines():
    """After many steps every particle lies on its edge's centre line, within the edge."""
    sc = with_overrides(load_scenario("scenarios/streets.toml"), SMALL)
    target = street_target(sc)
    pf = StreetParticles(target, 3000, np.random.default_rng([0, 7]))
    grid = Grid.from_params(sc.grid)
    pf.reset(np.ones(grid.shape), grid)
    net = target.network
    lengths = net.edge_lengths
    for _ in range(60):
        pf.predict()
        f = pf.fleet
        assert np.all((f.along >= 0.0) & (f.along <= lengths[f.edge]))
    xy = pf.xy
    assert_allclose(net.points(pf.fleet.edge, pf.fleet.along), xy, rtol=0, atol=0)
    edge, along = net.nearest_points(xy)
    assert_allclose(net.points(edge, along), xy, atol=1e-9)
    # every position is on a street of the 100 m grid: x or y is a centre line
    on_x = np.isclose(np.mod(xy[:, 0] - 50.0, 100.0), 0.0, atol=1e-9)
    on_y = np.isclose(np.mod(xy[:, 1] - 50.0, 100.0), 0.0, atol=1e-9)
    assert np.all(on_x | on_y)
    assert pf.fleet.stop_left.max() > 0          # some are standing in a stop


def test_particles_move_like_the_vehicle():
    """One step from mid-edge moves the speed's distance; at a crossing the turn classes
    come out in the turn probabilities (the fleet follows StreetTarget's rule)."""
    net = StreetNetwork.grid([0.0, 0.0], [300.0, 300.0], 100.0, 10.0)
    target = StreetTarget(net, 5.0, 1.0, (0.5, 0.2, 0.2, 0.1), 0.0, 20.0, 1.0)
    n = 40000
    pf = StreetParticles(target, n, np.random.default_rng(1))
    centre = np.flatnonzero(net.degree() == 4)[0]
    e = int(np.flatnonzero(net.edges[:, 1] == centre)[0])   # an edge into a crossing
    length = net.edge_lengths[e]
    pf.fleet.place(np.full(n, e), np.full(n, 0.5 * length), np.ones(n, dtype=bool))
    pf.predict()
    moved = pf.fleet.along - 0.5 * length
    assert abs(moved.mean() - 5.0) < 0.05 and abs(moved.std() - 1.0) < 0.05
    pf.fleet.place(np.full(n, e), np.full(n, length - 0.01), np.ones(n, dtype=bool))
    pf.predict()
    opts = net.turn_options(e, True)
    frac = [np.mean([(int(a), bool(b)) in opts[k]
                     for a, b in zip(pf.fleet.edge, pf.fleet.forward, strict=True)])
            for k in range(4)]
    assert_allclose(frac, target.turn, atol=0.01, err_msg=str(TURNS))


def test_resampling_keeps_the_heavy_particles():
    """predict resamples (systematic) once the effective sample size is below N/2: equal
    weights after, and the particles kept are the heavy ones, their states carried along."""
    net = StreetNetwork.grid([0.0, 0.0], [300.0, 300.0], 100.0, 10.0)
    target = StreetTarget(net, 0.0, 0.0, (0.5, 0.2, 0.2, 0.1), 0.0, 20.0, 1.0)
    n = 100
    pf = StreetParticles(target, n, np.random.default_rng(2))
    pf.fleet.place(np.arange(n) % len(net.edges), np.full(n, 3.0), np.ones(n, dtype=bool))
    w = np.full(n, 1e-9)
    w[[7, 42]] = 1.0
    pf.w = w / w.sum()
    assert pf.ess() < 0.5 * n
    pf.predict()                                   # speed 0: the particles stay put
    assert pf.resamples == 1 and np.all(pf.w == 1.0 / n)
    assert set(pf.fleet.edge.tolist()) <= {7 % len(net.edges), 42 % len(net.edges)}
    assert_allclose(pf.xy, net.points(pf.fleet.edge, pf.fleet.along))
