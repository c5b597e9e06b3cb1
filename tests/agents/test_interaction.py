"""The interaction graph and its rounds (agents.interaction, agents.strategies.rsp), against
closed forms from the scenario's own values."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.interaction import colour_greedy, half_sides, interaction_graph, known_positions
from agents.strategies.rsp import partitions
from analysis.launch.run import build_agent
from world.footprint import max_reach
from world.scenario import Scenario


def test_half_sides_are_the_flight_since_the_known_position_plus_the_reach():
    """V dt (k + T - 1 - s) + r: 20 m/s for 1 s over 5 + 3 - 3 = 5 steps, plus the reach."""
    sc = Scenario()
    reach = max_reach(sc.uav, sc.world.gravity)
    h = half_sides(np.array([3.0, 5.0, -np.inf]), step=5, steps=4, dt=1.0,
                   speeds=np.full(3, 20.0), reaches=np.full(3, reach))
    assert h[0] == 20.0 * 5 + reach and h[1] == 20.0 * 3 + reach and math.isinf(h[2])


def test_two_squares_touch_at_the_sum_of_their_half_sides():
    xy = np.array([[0.0, 0.0], [300.0, 10.0], [300.001, -50.0]])
    adj = interaction_graph(xy, np.array([100.0, 200.0, 200.0]))
    assert adj[0, 1] and adj[1, 0]            # |dx| = 300 = 100 + 200: touching
    assert not adj[0, 2] and not adj[2, 0]    # 300.001 > 300
    assert adj[1, 2] and not adj.diagonal().any()


def test_an_unknown_position_interacts_with_everyone():
    xy, since = known_positions(3, {0: (4, 0.0, 0.0), 2: (4, 5000.0, 0.0)})
    assert np.isnan(xy[1]).all() and since[1] == -np.inf
    adj = interaction_graph(xy, half_sides(since, 5, 4, 1.0, np.full(3, 20.0), np.full(3, 100.0)))
    assert adj[1, 0] and adj[1, 2] and not adj[0, 2]


def test_colouring_closed_forms():
    n = 5
    assert colour_greedy(~np.eye(n, dtype=bool)).tolist() == [0, 1, 2, 3, 4]
    assert colour_greedy(np.zeros((n, n), bool)).tolist() == [0] * n
    path = np.zeros((4, 4), bool)
    for a in range(3):
        path[a, a + 1] = path[a + 1, a] = True
    assert colour_greedy(path).tolist() == [0, 1, 0, 1]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 24).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.booleans(), min_size=n * n, max_size=n * n))))
def test_a_colour_never_holds_an_edge(case):
    """Any graph: agents of one colour are pairwise non-adjacent, and no more colours are
    used than the largest degree + 1."""
    n, bits = case
    upper = np.triu(np.array(bits, dtype=bool).reshape(n, n), 1)
    adj = upper | upper.T
    c = colour_greedy(adj)
    assert not (adj & (c[:, None] == c[None, :])).any()
    assert c.max() + 1 <= adj.sum(axis=1).max() + 1


def test_what_the_graph_leaves_out_is_the_normalisation_term():
    """Two default footprints that never overlap: the bound (Eq. 21-23) keeps only the
    term of the normalisation, three orders below two footprints that coincide."""
    core = build_agent(Scenario(), 0, predictions=False)
    p = core.planner
    prior = p.prior(p.predict(core.filter.belief))
    from agents.bound import horizon_bound
    own = p.track(np.array([200.0, 200.0, 0.0]), np.zeros((1, p.steps)))
    same = horizon_bound(prior, own, own.corners)[0]
    far = horizon_bound(prior, own, p.track(np.array([700.0, 200.0, 0.0]),
                                           np.zeros((1, p.steps))).corners)[0]
    assert (far > 0).all() and (far < 1e-3 * same).all()


def test_rsp_partitions_are_the_seeds_and_steps_alone():
    a = partitions(7, 3, 64, 4)
    assert a.tolist() == partitions(7, 3, 64, 4).tolist()
    assert a.min() >= 0 and a.max() <= 3 and len(set(a.tolist())) == 4
    assert a.tolist() != partitions(7, 4, 64, 4).tolist()
    assert a.tolist() != partitions(8, 3, 64, 4).tolist()
