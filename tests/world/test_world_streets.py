"""The world with a vehicle on streets (target.model = 'streets'): where it starts, that it
stays on the map, and that a run is a function of its seed."""

from __future__ import annotations

import numpy as np
import pytest

from world.core import WorldCore
from world.scenario import Scenario, with_overrides
from world.streets import street_mask, street_network


def _on_map(network, xy) -> float:
    """Distance [m] from xy (2,) to the nearest centre line."""
    edge, along = network.nearest(xy)
    return float(np.hypot(*(network.point(edge, along) - xy)))


def _world(**kw) -> WorldCore:
    return WorldCore(with_overrides(Scenario(), {"target.model": "streets", **kw}))


@pytest.mark.parametrize("start", ["random", "fixed", "prior"])
def test_the_vehicle_starts_and_stays_on_the_streets(start):
    kw = {"target.start": start, "target.start_x": 433.0, "target.start_y": 520.0}
    if start == "prior":
        kw.update({"target.prior": "lkp", "target.prior_x": 433.0, "target.prior_y": 520.0})
    w = _world(**kw)
    w.reset(4)
    net = w.vehicle.network
    assert _on_map(net, w.target) < 1e-9
    if start == "fixed":   # the nearest street point: the street y = 500, 20 m south
        np.testing.assert_allclose(w.target, [433.0, 500.0])
    path = [w.target.copy()]
    for _ in range(200):
        w.step({0: 0.0, 1: 0.0})
        path.append(w.target.copy())
    assert max(_on_map(net, p) for p in path) < 1e-9
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= 5.0 + 6 * 1.0 + 1e-9          # speed 5 +- 1 m/s, dt 1 s
    assert steps.mean() > 2.0                            # it drives


@pytest.mark.slow
def test_random_starts_spread_along_the_streets():
    """target.start = 'random' on streets: uniform along the map, so each street of the
    default grid (10 streets of equal length) gets about a tenth of the starts."""
    counts = np.zeros(10)
    for seed in range(400):
        w = _world()
        w.reset(seed)
        x, y = w.target
        on_ns = abs((x - 100.0) / 200.0 - round((x - 100.0) / 200.0)) < 1e-9   # x = const
        counts[round((x - 100.0) / 200.0) if on_ns else 5 + round((y - 100.0) / 200.0)] += 1
    assert counts.min() > 20 and counts.max() < 65     # 40 expected each, sd about 6


def test_a_street_run_is_a_function_of_its_seed():
    a, b = _world(), _world()
    a.reset(9)
    b.reset(9)
    for _ in range(50):
        oa, ob = a.step({0: 0.1, 1: -0.1}), b.step({0: 0.1, 1: -0.1})
        assert np.array_equal(a.target, b.target)
        assert np.array_equal([o.z for o in oa.values()], [o.z for o in ob.values()],
                              equal_nan=True)


def test_the_mask_covers_the_map():
    sc = with_overrides(Scenario(), {"target.model": "streets"})
    m = street_mask(sc)
    assert m.shape == (sc.grid.ny, sc.grid.nx)
    net = street_network(sc)
    assert m.sum() * sc.grid.cell**2 == pytest.approx(net.length * 10.0 - 25 * 100.0, rel=1e-6)
    assert m[0, 0] == 0.0 and m[20, 20] == 1.0        # (102.5, 102.5) m is on a crossing
