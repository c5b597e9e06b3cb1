"""Tests of world.streets: the street network and the vehicle driving on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from world.streets import TURNS, StreetFleet, StreetNetwork, StreetTarget

BOX_LO = np.array([0.0, 0.0])
BOX_HI = np.array([1000.0, 1000.0])


def _grid() -> StreetNetwork:
    """Streets at 100, 300, ..., 900 along both axes of the 1 km box, 30 m wide."""
    return StreetNetwork.grid(BOX_LO, BOX_HI, 200.0, 30.0)


def _dist_to_segments(xy: np.ndarray, seg: np.ndarray) -> float:
    """Brute-force distance [m] of the point xy (2,) from the segments (S, 4)."""
    a, b = seg[:, :2], seg[:, 2:]
    d = b - a
    t = np.clip(((xy - a) * d).sum(axis=1) / (d * d).sum(axis=1), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * d - xy).T)))


def _edge_set(net: StreetNetwork) -> set:
    """The edges as unordered pairs of rounded node coordinates."""
    pts = [tuple(np.round(p, 9)) for p in net.nodes]
    return {frozenset((pts[a], pts[b])) for a, b in net.edges}


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    return a + math.pi if a <= 0.0 else a - math.pi


def _target(net, speed=10.0, speed_std=0.0, turn=(0.25, 0.25, 0.25, 0.25), stop_prob=0.0,
            stop_time=0.0, dt=1.0) -> StreetTarget:
    return StreetTarget(net, speed, speed_std, turn, stop_prob, stop_time, dt)


# ------------------------------------------------------------------- networks

def test_turn_names():
    """The turn classes, in the order of the turn probabilities."""
    assert TURNS == ("straight", "left", "right", "back")


def test_grid_counts_and_length():
    """1 km box, spacing 200: 5 + 5 streets, 25 crossings, 20 street ends, 60 edges, 10 km."""
    net = _grid()
    assert net.nodes.shape == (45, 2)
    assert net.edges.shape == (60, 2)
    assert net.edges.dtype == np.int64
    assert_allclose(net.length, 10000.0)
    deg = net.degree()
    assert np.sum(deg == 4) == 25 and np.sum(deg == 1) == 20 and np.all((deg == 1) | (deg == 4))
    cross = net.nodes[deg == 4]
    assert set(np.unique(cross[:, 0])) == {100.0, 300.0, 500.0, 700.0, 900.0}
    assert set(np.unique(cross[:, 1])) == {100.0, 300.0, 500.0, 700.0, 900.0}
    ends = net.nodes[deg == 1]
    assert np.all(np.isin(ends[:, 0], [0.0, 1000.0]) | np.isin(ends[:, 1], [0.0, 1000.0]))
    vec = net.edge_vectors()
    assert np.all((vec[:, 0] == 0.0) ^ (vec[:, 1] == 0.0))           # axis-aligned pieces
    assert set(np.round(np.abs(vec).sum(axis=1), 9)) == {100.0, 200.0}
    assert_allclose(np.abs(vec).sum(axis=1), net.edge_lengths)


def test_grid_offset_box():
    """A box not at the origin: streets start spacing/2 in from lo and stop before hi."""
    net = StreetNetwork.grid([-50.0, 200.0], [350.0, 500.0], 100.0, 8.0)
    deg = net.degree()
    cross = net.nodes[deg == 4]
    assert set(np.unique(cross[:, 0])) == {0.0, 100.0, 200.0, 300.0}
    assert set(np.unique(cross[:, 1])) == {250.0, 350.0, 450.0}
    assert len(net.nodes) == 12 + 2 * 3 + 2 * 4
    assert len(net.edges) == 3 * 5 + 4 * 4
    assert_allclose(net.length, 3 * 400.0 + 4 * 300.0)
    assert net.width == 8.0


def test_from_segments_reproduces_grid():
    """The grid's streets as whole segments split into exactly the grid's network."""
    segs = []
    for v in (100.0, 300.0, 500.0, 700.0, 900.0):
        segs += [[0.0, v, 1000.0, v], [v, 0.0, v, 1000.0]]
    net = StreetNetwork.from_segments(segs, 30.0)
    grid = _grid()
    assert len(net.nodes) == len(grid.nodes) and len(net.edges) == len(grid.edges)
    assert _edge_set(net) == _edge_set(grid)
    assert_allclose(net.length, grid.length)


def test_from_segments_plus_shape():
    """Two crossing segments: 5 nodes, 4 edges meeting at the crossing."""
    net = StreetNetwork.from_segments([[-1.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 1.0]], 0.2)
    assert net.nodes.shape == (5, 2) and net.edges.shape == (4, 2)
    assert_allclose(net.length, 4.0)
    centre = int(np.flatnonzero(net.degree() == 4)[0])
    assert_allclose(net.nodes[centre], [0.0, 0.0], atol=1e-12)
    assert_allclose(net.edge_lengths, 1.0)


def test_from_segments_oblique_crossing():
    """Segments crossing at an odd angle meet at the computed crossing point."""
    net = StreetNetwork.from_segments([[0.0, 0.0, 4.0, 2.0], [1.0, 3.0, 3.0, -1.0]], 1.0)
    assert len(net.nodes) == 5 and len(net.edges) == 4
    centre = net.nodes[net.degree() == 4][0]
    assert_allclose(centre, [2.0, 1.0], atol=1e-12)
    assert_allclose(net.length, math.hypot(4, 2) + math.hypot(2, 4))


@pytest.mark.parametrize("gap", [0.0, 1e-8, -1e-8], ids=["exact", "short", "over"])
def test_from_segments_t_junction(gap):
    """An end on (or within tol of) another segment splits it: 4 nodes, 3 edges."""
    net = StreetNetwork.from_segments([[0.0, 0.0, 10.0, 0.0], [5.0, gap, 5.0, 10.0]], 1.0)
    assert len(net.nodes) == 4 and len(net.edges) == 3
    deg = net.degree()
    assert sorted(deg) == [1, 1, 1, 3]
    assert_allclose(net.nodes[deg == 3][0], [5.0, gap])             # at the segment's end


def test_from_segments_gap_beyond_tol_stays_apart():
    """An end farther than tol from a segment does not join it."""
    net = StreetNetwork.from_segments([[0.0, 0.0, 10.0, 0.0], [5.0, 0.1, 5.0, 10.0]], 1.0,
                                      tol=1e-3)
    assert len(net.nodes) == 4 and len(net.edges) == 2
    assert np.all(net.degree() == 1)


def test_from_segments_merges_close_ends_and_overlaps():
    """Ends within tol become one node; collinear overlaps are kept once."""
    net = StreetNetwork.from_segments([[0.0, 0.0, 1.0, 0.0], [1.0 + 1e-9, 0.0, 1.0, 1.0]], 0.1)
    assert len(net.nodes) == 3 and len(net.edges) == 2
    assert sorted(net.degree()) == [1, 1, 2]
    over = StreetNetwork.from_segments([[0.0, 0.0, 10.0, 0.0], [5.0, 0.0, 15.0, 0.0],
                                        [15.0, 0.0, 5.0, 0.0]], 1.0)
    assert_allclose(np.sort(over.nodes[:, 0]), [0.0, 5.0, 10.0, 15.0])
    assert len(over.edges) == 3
    assert_allclose(over.length, 15.0)


def test_from_segments_random_is_planar():
    """Random segments: the length is kept and no two edges cross away from their nodes."""
    rng = np.random.default_rng(12)
    seg = rng.uniform(0.0, 100.0, (25, 4))
    net = StreetNetwork.from_segments(seg, 1.0)
    assert_allclose(net.length, np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]).sum())
    p, r = net.nodes[net.edges[:, 0]], net.edge_vectors()
    i, j = np.triu_indices(len(r), 1)
    den = r[i, 0] * r[j, 1] - r[i, 1] * r[j, 0]
    ok = np.abs(den) > 1e-12
    i, j, den = i[ok], j[ok], den[ok]
    qp = p[j] - p[i]
    t = (qp[:, 0] * r[j, 1] - qp[:, 1] * r[j, 0]) / den
    u = (qp[:, 0] * r[i, 1] - qp[:, 1] * r[i, 0]) / den
    eps = 1e-9
    inner = (t > eps) & (t < 1 - eps) & (u > -eps) & (u < 1 + eps)
    assert not np.any(inner | ((u > eps) & (u < 1 - eps) & (t > -eps) & (t < 1 + eps)))
    assert np.sum(net.degree() == 4) > 20                    # plenty of crossings were split


def test_from_segments_errors_name_the_segment():
    """Zero-length and non-finite segments are reported by index."""
    with pytest.raises(ValueError, match=r"segment 1 has zero length"):
        StreetNetwork.from_segments([[0, 0, 1, 0], [2, 2, 2, 2], [0, 0, 0, 1]], 1.0)
    with pytest.raises(ValueError, match=r"segment 2 has a non-finite"):
        StreetNetwork.from_segments([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, np.nan, 1]], 1.0)
    with pytest.raises(ValueError, match=r"segment 0 has a non-finite"):
        StreetNetwork.from_segments([[0, np.inf, 1, 0]], 1.0)
    with pytest.raises(ValueError, match=r"shape"):
        StreetNetwork.from_segments([[0, 0, 1]], 1.0)


def test_network_validation():
    """Duplicate, looping or zero-length edges and a bad width are refused."""
    nodes = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    with pytest.raises(ValueError, match="duplicate"):
        StreetNetwork(nodes, [[0, 1], [1, 0]], 1.0)
    with pytest.raises(ValueError, match="itself"):
        StreetNetwork(nodes, [[0, 1], [1, 1]], 1.0)
    with pytest.raises(ValueError, match="zero length"):
        StreetNetwork(nodes, [[0, 1], [1, 2]], 1.0)
    with pytest.raises(ValueError, match="width"):
        StreetNetwork(nodes, [[0, 1]], 0.0)
    with pytest.raises(ValueError, match="index nodes"):
        StreetNetwork(nodes, [[0, 3]], 1.0)
    net = StreetNetwork(nodes[:2], [[0, 1]], 1.0)
    with pytest.raises(ValueError):
        net.nodes[0, 0] = 5.0                                         # read-only


# ------------------------------------------------------------------- mask

def test_mask_grid():
    """Cells on a centre line are 1, far cells 0, edge cells partial; total area matches."""
    net = _grid()
    xs = np.arange(5.0, 1000.0, 10.0)
    mk = net.mask(xs, xs)
    assert mk.shape == (100, 100)
    assert np.all((mk >= 0.0) & (mk <= 1.0))
    ix = {x: i for i, x in enumerate(xs)}
    assert mk[ix[95.0], ix[505.0]] == 1.0 and mk[ix[105.0], ix[505.0]] == 1.0   # y = 100
    assert mk[ix[505.0], ix[295.0]] == 1.0                                      # x = 300
    assert mk[ix[205.0], ix[205.0]] == 0.0 and mk[ix[205.0], ix[405.0]] == 0.0
    assert mk[ix[85.0], ix[205.0]] == 0.5                       # half of it within 15 m
    expect = net.length * net.width - 25 * net.width**2      # minus the crossing squares
    assert abs(mk.sum() * 100.0 - expect) <= 0.01 * expect


def test_mask_oblique_street_area():
    """An oblique street's covered area is length x width plus the two round ends."""
    net = StreetNetwork.from_segments([[200.0, 300.0, 800.0, 700.0]], 20.0)
    xs = np.arange(5.0, 1000.0, 10.0)
    mk = net.mask(xs, xs, sub=8)
    expect = net.length * 20.0 + math.pi * 10.0**2
    assert abs(mk.sum() * 100.0 - expect) <= 0.03 * expect
    assert mk[50, 50] == 1.0                                 # (505, 505) lies on the line
    assert mk[10, 90] == 0.0


def test_mask_single_column_and_cell_keyword():
    """nx == 1 takes the cell side from ys; a single cell needs cell=."""
    net = _grid()
    xs = np.arange(5.0, 1000.0, 10.0)
    full = net.mask(xs, xs)
    assert_array_equal(net.mask([505.0], xs), full[:, 50:51])
    assert_array_equal(net.mask(xs[40:60], xs[5:15]), full[5:15, 40:60])
    assert net.mask([205.0], [85.0], cell=10.0)[0, 0] == 0.5
    with pytest.raises(ValueError, match="cell"):
        net.mask([505.0], [85.0])


# ------------------------------------------------------------------- nearest, point, sample

def test_nearest_point_round_trip():
    """point(nearest(p)) is p for points on the network; off-network points project."""
    net = StreetNetwork.from_segments([[0, 0, 500, 500], [0, 500, 500, 0], [0, 250, 500, 250]],
                                      5.0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        e, s = net.sample(rng)
        p = net.point(e, s)
        e2, s2 = net.nearest(p)
        assert 0.0 <= s2 <= net.edge_lengths[e2]
        assert_allclose(net.point(e2, s2), p, atol=1e-9)
    grid = _grid()
    e, s = grid.nearest([130.0, 170.0])                      # x = 100 is 30 m away
    assert_allclose(grid.point(e, s), [100.0, 170.0])
    a = grid.nodes[grid.edges[e, 0]]
    assert_allclose(np.hypot(*(grid.point(e, s) - a)), s)


def test_sample_uniform_over_length():
    """Edges are drawn in proportion to their length, positions uniform along them."""
    net = StreetNetwork([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]], [[0, 1], [1, 2]], 1.0)
    rng = np.random.default_rng(7)
    n = 20000
    draws = [net.sample(rng) for _ in range(n)]
    e = np.array([d[0] for d in draws])
    s = np.array([d[1] for d in draws])
    assert abs(np.mean(e == 0) - 0.25) <= 4 * math.sqrt(0.25 * 0.75 / n)
    s1 = s[e == 1]
    assert np.all((s1 >= 0) & (s1 <= 3.0))
    assert abs(s1.mean() - 1.5) <= 4 * math.sqrt(0.75 / len(s1))


# ------------------------------------------------------------------- target

def test_target_stays_on_centre_lines():
    """2000 noisy steps with stops over oblique crossings never leave the centre lines."""
    segs = np.array([[0, 0, 500, 500], [0, 500, 500, 0], [0, 250, 500, 250], [250, 0, 250, 500],
                     [100, 0, 400, 450]], dtype=float)
    net = StreetNetwork.from_segments(segs, 6.0)
    tgt = _target(net, speed=12.0, speed_std=5.0, turn=(0.4, 0.25, 0.25, 0.1), stop_prob=0.02,
                  stop_time=5.0)
    rng = np.random.default_rng(11)
    tgt.reset([260.0, 130.0], rng)
    edges = set()
    worst = 0.0
    for _ in range(2000):
        xy = tgt.step(rng)
        worst = max(worst, _dist_to_segments(xy, segs))
        edges.add(tgt.edge)
        assert_array_equal(xy, tgt.position)
    assert worst <= 1e-9
    assert len(edges) >= 10                                     # it really went places


def test_target_reset_and_heading():
    """reset puts the target on the nearest point, heading along that edge."""
    net = _grid()
    tgt = _target(net)
    with pytest.raises(RuntimeError):
        tgt.step(np.random.default_rng(0))
    headings = set()
    for seed in range(20):
        xy = tgt.reset([130.0, 170.0], np.random.default_rng(seed))
        assert_allclose(xy, [100.0, 170.0])
        assert not tgt.stopped
        headings.add(round(tgt.heading, 12))
    assert headings == {round(math.pi / 2, 12), round(-math.pi / 2, 12)}


@pytest.mark.slow
def test_turn_frequencies_at_crossings():
    """At the 4-way crossings of a grid the turn classes occur with probabilities `turn`."""
    net = StreetNetwork.grid([0.0, 0.0], [100.0, 100.0], 20.0, 4.0)   # edges 10 and 20 m
    deg = net.degree()
    turn = np.array([0.4, 0.3, 0.2, 0.1])
    tgt = _target(net, speed=7.0, turn=turn)                 # < one node per step
    rng = np.random.default_rng(2024)
    tgt.reset([50.0, 43.0], rng)
    counts = np.zeros(4)
    dead_end_backs = dead_ends = 0
    for _ in range(30000):
        e0, f0, h0 = tgt.edge, tgt.forward, tgt.heading
        tgt.step(rng)
        if (tgt.edge, tgt.forward) == (e0, f0):
            continue
        node = net.edges[e0, 1] if f0 else net.edges[e0, 0]
        start = net.edges[tgt.edge, 0] if tgt.forward else net.edges[tgt.edge, 1]
        assert node == start
        k = {0: 0, 1: 1, -1: 2, 2: 3, -2: 3}[round(_wrap(tgt.heading - h0) / (math.pi / 2))]
        if deg[node] == 4:
            counts[k] += 1
        else:
            assert deg[node] == 1
            dead_ends += 1
            dead_end_backs += k == 3 and tgt.edge == e0
    n = counts.sum()
    assert n > 5000 and dead_ends > 100 and dead_end_backs == dead_ends
    sigma = np.sqrt(n * turn * (1 - turn))
    assert np.all(np.abs(counts - n * turn) <= 4 * sigma), (counts / n, turn)


def _star() -> StreetNetwork:
    """Arrival edge 0 from the west into the origin; onward edges at 30, -40, 100, -170 deg."""
    ang = np.radians([30.0, -40.0, 100.0, -170.0])
    nodes = np.vstack([[0.0, 0.0], [-10.0, 0.0], 10.0 * np.c_[np.cos(ang), np.sin(ang)]])
    return StreetNetwork(nodes, [[1, 0], [0, 2], [0, 3], [0, 4], [0, 5]], 1.0)


def test_turn_classes_by_angle():
    """Edges are classed by the turn angle from the arrival heading."""
    opts = _star().turn_options(0, True)
    assert opts == (((1, True), (2, True)), ((3, True),), ((4, True),), ((0, False),))
    # Arriving along 30 deg edge 1 backwards (towards the origin, heading 210 deg).
    back_in = _star().turn_options(1, False)
    assert back_in[3] == ((1, True),)
    assert back_in[0] == ((0, False), (4, True))         # 180 and -170 deg: -30 and -20 off
    assert back_in[1] == ((2, True),)                    # -40 deg: 110 deg left of 210
    assert back_in[2] == ((3, True),)                    # 100 deg: 110 deg right of 210


def _first_choices(net, turn, n, seed):
    """The onward (edge, forward) taken at node 0 on arrival along edge 0 (which must run
    forward into node 0), n times: reset at node 0, keep only forward starts, one step."""
    tgt = _target(net, speed=1.0, turn=turn)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        tgt.reset(net.nodes[0], rng)                         # edge 0 at its end node 0
        if tgt.edge != 0 or not tgt.forward:
            continue
        tgt.step(rng)
        out.append((tgt.edge, tgt.forward))
    return out


def test_turn_choice_within_and_across_classes():
    """A class is picked by `turn`, then an edge uniformly within it."""
    net = _star()
    n = 4000
    picks = _first_choices(net, (0.5, 0.5, 0.0, 0.0), n, seed=5)
    freq = {e: sum(p == (e, True) for p in picks) / n for e in (1, 2, 3, 4)}
    assert freq[4] == 0.0 and not any(p[0] == 0 for p in picks)
    for e, p in ((1, 0.25), (2, 0.25), (3, 0.5)):
        assert abs(freq[e] - p) <= 4 * math.sqrt(p * (1 - p) / n), freq
    assert set(_first_choices(net, (0.0, 0.0, 1.0, 0.0), 50, seed=6)) == {(4, True)}


def test_turn_renormalised_over_present_classes():
    """At a straight-through node only straight and back exist: `turn` renormalised; with
    both zero the target turns back."""
    net = StreetNetwork([[10.0, 0.0], [0.0, 0.0], [20.0, 0.0]], [[1, 0], [0, 2]], 1.0)
    n = 3000
    picks = _first_choices(net, (0.2, 0.5, 0.2, 0.1), n, seed=8)
    straight = sum(p == (1, True) for p in picks) / n
    assert sum(p == (0, False) for p in picks) / n == pytest.approx(1 - straight)
    assert abs(straight - 2 / 3) <= 4 * math.sqrt(2 / 9 / n)
    assert set(_first_choices(net, (0.0, 0.5, 0.5, 0.0), 30, seed=9)) == {(0, False)}


def test_dead_end_turns_back_carrying_leftover():
    """At a dead end the target turns back with the distance left over."""
    net = StreetNetwork([[0.0, 0.0], [100.0, 0.0]], [[0, 1]], 2.0)
    tgt = _target(net, speed=3.0, turn=(1.0, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    while True:
        tgt.reset([90.0, 0.0], rng)
        if tgt.forward:
            break
    xs = [tgt.step(rng)[0] for _ in range(5)]
    assert_allclose(xs, [93.0, 96.0, 99.0, 98.0, 95.0])
    assert tgt.heading == math.pi


def test_leftover_carried_over_several_edges():
    """One step crosses several short edges and rounds a corner."""
    segs = [[float(k), 0.0, k + 1.0, 0.0] for k in range(5)] + [[5.0, 0.0, 5.0, 5.0]]
    net = StreetNetwork.from_segments(segs, 0.5)
    assert len(net.edges) == 6
    # Right and back impossible: straight through the chain, left at the corner (5, 0).
    tgt = _target(net, speed=3.5, turn=(0.5, 0.5, 0.0, 0.0))
    rng = np.random.default_rng(1)
    while True:
        tgt.reset([0.25, 0.0], rng)
        if abs(tgt.heading) < 1e-12:
            break
    assert_allclose(tgt.step(rng), [3.75, 0.0], atol=1e-12)   # over nodes 1, 2 and 3
    assert_allclose(tgt.step(rng), [5.0, 2.25], atol=1e-12)   # round the corner
    assert tgt.heading == pytest.approx(math.pi / 2)


@pytest.mark.slow
def test_mean_speed_with_stops():
    """Mean speed = speed x fraction of steps moving; stops last stop_time / dt steps."""
    net = StreetNetwork([[0.0, 0.0], [1e6, 0.0]], [[0, 1]], 5.0)
    p, stop_time, dt, speed = 0.05, 10.0, 1.0, 5.0
    tgt = _target(net, speed=speed, speed_std=1.0, stop_prob=p, stop_time=stop_time, dt=dt)
    rng = np.random.default_rng(42)
    tgt.reset([5e5, 0.0], rng)
    n = 60000
    x = np.empty(n + 1)
    x[0] = tgt.position[0]
    stopped = np.empty(n, bool)
    for k in range(n):
        x[k + 1] = tgt.step(rng)[0]
        stopped[k] = tgt.stopped
    step = np.abs(np.diff(x))
    assert np.all(step[stopped] == 0.0)
    m = stop_time / dt
    moving = (1 - p) / ((1 - p) + p * m)                     # renewal: moving fraction
    assert abs(np.mean(~stopped) - moving) <= 0.02
    assert abs(step.sum() / (n * dt) - speed * moving) <= 0.03 * speed * moving
    assert abs(step[~stopped].mean() - speed * dt) <= 0.02
    runs = _runs(stopped)                 # a stop may start right after one: M / (1 - p)
    assert abs(runs.mean() - m / (1 - p)) <= 4 * runs.std() / math.sqrt(len(runs))


def _runs(flags: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean sequence."""
    edges = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


@pytest.mark.parametrize(("stop_time", "dt", "m"), [(0.3, 1.0, 1.0), (2.5, 0.5, 5.0)])
def test_stop_duration(stop_time, dt, m):
    """Stops last a geometric number of steps of mean max(1, stop_time / dt)."""
    net = StreetNetwork([[0.0, 0.0], [1e6, 0.0]], [[0, 1]], 5.0)
    p = 0.2
    tgt = _target(net, speed=2.0, stop_prob=p, stop_time=stop_time, dt=dt)
    rng = np.random.default_rng(int(10 * stop_time))
    tgt.reset([5e5, 0.0], rng)
    stopped = np.empty(20000, bool)
    for k in range(len(stopped)):
        tgt.step(rng)
        stopped[k] = tgt.stopped
    runs = _runs(stopped)
    assert abs(runs.mean() - m / (1 - p)) <= 4 * runs.std() / math.sqrt(len(runs))
    if m == 1.0:
        assert runs.std() > 0 and np.mean(runs == 1) == pytest.approx(1 - p, abs=0.03)


def test_speed_is_truncated_at_zero():
    """The distance per step is max(0, speed + speed_std N(0, 1)) dt."""
    net = StreetNetwork([[0.0, 0.0], [1e6, 0.0]], [[0, 1]], 5.0)
    tgt = _target(net, speed=1.0, speed_std=1.0, dt=0.5)
    rng = np.random.default_rng(4)
    tgt.reset([5e5, 0.0], rng)
    x = np.array([tgt.position[0]] + [tgt.step(rng)[0] for _ in range(20000)])
    step = np.abs(np.diff(x))
    phi1 = math.exp(-0.5) / math.sqrt(2 * math.pi)
    cdf1 = 0.5 * (1 + math.erf(1 / math.sqrt(2)))
    assert abs(step.mean() - 0.5 * (cdf1 + phi1)) <= 0.01   # E max(0, 1 + N) = 1.083
    assert abs(np.mean(step == 0.0) - (1 - cdf1)) <= 0.01


def test_determinism():
    """Equal seeds give equal trajectories; different seeds do not."""
    def run(seed):
        tgt = _target(_grid(), speed=9.0, speed_std=3.0, turn=(0.5, 0.2, 0.2, 0.1),
                      stop_prob=0.03, stop_time=4.0)
        rng = np.random.default_rng(seed)
        tgt.reset([333.0, 444.0], rng)
        return np.array([tgt.step(rng) for _ in range(1000)])

    a, b, c = run(17), run(17), run(18)
    assert_array_equal(a, b)
    assert not np.array_equal(a, c)


class _LoneVehicle:
    """The slow, obvious oracle of one vehicle: the rule of StreetTarget's Notes written as a
    scalar loop (one draw at a time), for the fleet of one to be checked against."""

    def __init__(self, net, speed, speed_std, turn, stop_prob, stop_time, dt):
        self.net, self.speed, self.std, self.turn = net, speed, speed_std, list(turn)
        self.p, self.dt = stop_prob, dt
        self.geo = 1.0 / max(1.0, stop_time / dt)
        self.left = 0

    def reset(self, xy, rng):
        self.e, self.s = self.net.nearest(xy)
        self.f = bool(rng.random() < 0.5)
        self.left = 0

    def step(self, rng):
        if self.left > 0:
            self.left -= 1
            return
        if self.p > 0.0 and rng.random() < self.p:
            self.left = int(rng.geometric(self.geo)) - 1
            return
        v = self.speed + self.std * rng.standard_normal() if self.std > 0.0 else self.speed
        dist = max(0.0, v) * self.dt
        while True:
            L = float(self.net.edge_lengths[self.e])
            to_go = L - self.s if self.f else self.s
            if dist <= to_go:
                self.s = min(max(self.s + dist if self.f else self.s - dist, 0.0), L)
                return
            dist -= to_go
            opts = self.net.turn_options(self.e, self.f)
            w = [self.turn[k] if opts[k] else 0.0 for k in range(4)]
            live = [k for k in range(4) if w[k] > 0.0]
            k = 3 if not live else live[0]
            if len(live) > 1:
                x, acc, k = rng.random() * sum(w), 0.0, live[-1]
                for c in live:
                    acc += w[c]
                    if x < acc:
                        k = c
                        break
            group = opts[k]
            self.e, self.f = group[int(rng.integers(len(group)))] if len(group) > 1 \
                else group[0]
            self.s = 0.0 if self.f else float(self.net.edge_lengths[self.e])


@pytest.mark.parametrize("stop_prob", [0.0, 0.05])
def test_fleet_of_one_draws_as_the_lone_vehicle_rule(stop_prob):
    """StreetTarget (a StreetFleet of one) takes the same draws in the same order as the
    scalar rule of its Notes: equal states at every step and an equal generator after
    1500 steps over oblique crossings, T-junctions and dead ends (classes of two edges)."""
    segs = np.array([[0, 0, 500, 500], [0, 500, 500, 0], [0, 250, 500, 250],
                     [250, 0, 250, 500], [100, 0, 400, 450], [60, 300, 60, 420]], dtype=float)
    net = StreetNetwork.from_segments(segs, 6.0)
    args = (net, 14.0, 6.0, (0.4, 0.25, 0.25, 0.1), stop_prob, 3.0, 1.0)
    tgt, lone = StreetTarget(*args), _LoneVehicle(*args)
    ra, rb = np.random.default_rng(21), np.random.default_rng(21)
    tgt.reset([260.0, 130.0], ra)
    lone.reset([260.0, 130.0], rb)
    turns = 0
    for _ in range(1500):
        e0 = tgt.edge
        xy = tgt.step(ra)
        lone.step(rb)
        assert (tgt.edge, tgt.along, tgt.forward) == (lone.e, lone.s, lone.f)
        assert_array_equal(xy, net.point(lone.e, lone.s))
        turns += tgt.edge != e0
    assert turns > 40
    assert ra.bit_generator.state == rb.bit_generator.state


def test_fleet_drives_each_vehicle_as_a_lone_one():
    """Without randomness (no speed noise, no stops, straight on where it is unique, back
    at dead ends) a fleet of N moves every vehicle exactly as N lone vehicles; it draws
    nothing, and a stop left to stand is stood."""
    net = _grid()
    args = (net, 37.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 1.0)
    rng = np.random.default_rng(3)
    starts = rng.uniform(0.0, 1000.0, (40, 2))
    lone = [StreetTarget(*args) for _ in starts]
    fwd = [v.reset(xy, rng) is not None and v.forward for v, xy in zip(lone, starts,
                                                                        strict=True)]
    fleet = StreetFleet(*args, n=len(starts))
    fleet.place([v.edge for v in lone], [v.along for v in lone], fwd)
    state = rng.bit_generator.state
    for _ in range(200):
        xy = fleet.step(rng)
        assert_array_equal(xy, [v.step(rng) for v in lone])
    assert rng.bit_generator.state == state
    fleet.stop_left[:5] = 2
    before = fleet.xy.copy()
    for k in range(3):
        fleet.step(rng)
        assert np.array_equal(fleet.stopped[:5], [k < 2] * 5)
        assert np.array_equal(np.any(fleet.xy[:5] != before[:5], axis=1), [k == 2] * 5)
    with pytest.raises(RuntimeError, match="place"):
        StreetFleet(*args, n=2).step(rng)
    with pytest.raises(ValueError, match="at least one vehicle"):
        StreetFleet(*args, n=0)


@pytest.mark.parametrize(("turn", "match"), [
    ((0.5, 0.3, 0.1, 0.0), "sum to 1"),
    ((0.7, 0.4, -0.1, 0.0), "'right' is negative"),
    ((0.5, 0.5, 0.0), "4 probabilities"),
    ((0.5, np.nan, 0.5, 0.0), "finite"),
])
def test_bad_turn_probabilities(turn, match):
    """Turn probabilities are validated with a message naming the problem."""
    with pytest.raises(ValueError, match=match):
        _target(_grid(), turn=turn)


@pytest.mark.parametrize(("kw", "name"), [({"dt": 0.0}, "dt"), ({"stop_prob": 1.5}, "stop_prob"),
                                          ({"speed": -1.0}, "speed"),
                                          ({"speed_std": np.inf}, "speed_std")])
def test_bad_motion_parameters(kw, name):
    """Speeds, stop parameters and dt are validated by name."""
    with pytest.raises(ValueError, match=name):
        _target(_grid(), **kw)
