"""The round protocol (agents/rounds.py): who plans in each round, what each sees and waits
for, when a step's rounds are over, when a round happens, for the registered strategies;
play_rounds as the one loop; and a strategy sees an agent only as a frozen AgentView."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.core import AgentCore
from agents.rounds import RoundProtocol, play_rounds, run_rounds
from agents.strategies import make_strategy
from agents.strategies.base import CooperationStrategy
from agents.view import AgentView
from comms.messages import Plan, SensorSpec
from world.core import make_sensor, sensor_spec
from world.scenario import Scenario, with_overrides

SPEC = SensorSpec(kind="bearing", p_miss=0.1, sigma=0.05, altitude=50.0, fov=1.0)


def _plan(agent: int, step: int, rnd: int, u: float = 0.0) -> Plan:
    return Plan(step=step, agent=agent, round=rnd, controls=np.full(4, u),
                poses=np.zeros((4, 3)), corners=np.zeros((4, 4, 2)), individual_cost=0.0,
                sensor=SPEC)


def test_greedy_rounds_are_the_agents_in_index_order():
    """Greedy, M = 4: round r is agent r's, against agents 0 .. r - 1; over after round 3,
    whatever moved; round r at k dt + (dt / 2) r / 4."""
    p = RoundProtocol(make_strategy("greedy"), 4)
    assert p.cap == 4
    assert [p.planners(r) for r in range(4)] == [[0], [1], [2], [3]]
    assert p.planners(2, down=lambda a: a == 2) == []
    held = {a: _plan(a, 7, a) for a in range(4)}
    assert [q.agent for q in p.visible(2, 7, 2, held)] == [0, 1]
    assert [p.over(r, True) for r in range(4)] == [False, False, False, True]
    assert p.time(7.0, 1.0, 2) == pytest.approx(7.25)


def test_full_rounds_end_when_nothing_moves_or_at_the_cap():
    """Full cooperation: everyone every round; over after a round r > 0 in which nothing
    moved, and at planner.max_rounds whatever moved."""
    p = RoundProtocol(make_strategy("full", max_rounds=3), 3)
    assert p.planners(0) == p.planners(2) == [0, 1, 2]
    assert not p.over(0, False)               # round 0 always re-plans once
    assert p.over(1, False) and not p.over(1, True)
    assert p.over(2, True)                    # the cap
    # round 1 plans against the others' round-0 plans of this step, not their own
    held = {0: _plan(0, 5, 0), 1: _plan(1, 5, 0), 2: _plan(2, 5, 1)}
    assert [q.agent for q in p.visible(0, 5, 1, held)] == [1]


class _Forever(CooperationStrategy):
    """A strategy whose ``done`` never says so: the cap still ends the step."""

    def round_cap(self, n_agents):
        return 3

    def plans_in_round(self, agent, n_agents, rnd):
        return True

    def visible(self, agent, step, rnd, plans):
        return []

    def done(self, n_agents, rnd, changed):
        return False


def test_play_rounds_is_one_loop_that_stops_at_the_cap():
    played = []
    n = play_rounds(RoundProtocol(_Forever(), 2), lambda r: played.append(r) or True)
    assert n == 3 and played == [0, 1, 2]


def test_run_rounds_delivers_each_round_to_the_next():
    """In one process: greedy's agent r sees exactly the plans of agents before it made in
    this step's earlier rounds; every agent's final plan is returned."""
    seen = {}

    def plan(agent, rnd, visible):
        seen[agent] = [(q.agent, q.round) for q in visible]
        return _plan(agent, 3, rnd, u=0.1 * agent)

    final = run_rounds(make_strategy("greedy"), 3, 3, plan)
    assert sorted(final) == [0, 1, 2]
    assert seen == {0: [], 1: [(0, 0)], 2: [(0, 0), (1, 1)]}


def test_waits_for_exactly_the_plans_sent():
    """Adaptive: agent 2 waits for agent 0 only when 0 announced it among its recipients."""
    s = make_strategy("adaptive")
    p = RoundProtocol(s, 3)
    assert p.waits_for(2, [0], lambda a: s.sends_to(a, 2, 3, (1,), False)) == []
    assert p.waits_for(2, [0], lambda a: s.sends_to(a, 2, 3, (1, 2), False)) == [0]
    assert p.waits_for(2, [2], lambda a: True) == []          # never for itself


class _Spy(CooperationStrategy):
    """Greedy's rounds; records what it is handed where it is asked about the agent."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.seen = []

    def round_cap(self, n_agents):
        return 1

    def plans_in_round(self, agent, n_agents, rnd):
        return True

    def visible(self, agent, step, rnd, plans):
        return []

    def done(self, n_agents, rnd, changed):
        return True

    def begin_step(self, view):
        self.seen.append(view)
        return {}

    def policy(self, view):
        self.seen.append(view)
        return None


def test_a_strategy_sees_a_frozen_view_never_the_core():
    sc = with_overrides(Scenario(), {"grid.width": 300.0, "grid.height": 300.0,
                                     "planner.budget": 6, "planner.samples": 2,
                                     "team.agents": 1})
    spy = _Spy(coupling="individual")
    core = AgentCore(0, sc, spy, sensor_spec(sc, 0), make_sensor(sc, 0),
                     np.random.default_rng(0), predictions=False)
    pose = np.array([150.0, 60.0, np.pi / 2])
    core.begin_step(0, pose)
    core.plan_round(0, 0)
    assert len(spy.seen) == 2 and all(type(v) is AgentView for v in spy.seen)
    v = spy.seen[-1]
    assert v.id == 0 and v.n_agents == 1 and v.step == 0 and v.own_plan is None
    np.testing.assert_array_equal(v.pose, pose)
    assert v.belief is core.filter.belief
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.step = 1
