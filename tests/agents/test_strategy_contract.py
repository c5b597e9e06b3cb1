"""The contract every registered cooperation strategy meets (agents/strategies/base.py), in
the manner of PettingZoo's api_test: parametrised by ``strategy_names()``, so a strategy
registered in agents/strategies/registry.py is checked here without a line added.

For teams of 1 to 4 agents:

- the rounds: at least one round a step; planning is over within ``round_cap`` rounds
  whatever moves (every pattern of ``changed``), and by then every agent has planned;
- ``visible``: only teammates' plans (never the agent's own), of this step or earlier, each
  one of the plans held;
- :func:`agents.rounds.run_rounds` with a stand-in ``plan`` ends, after at most
  ``round_cap`` rounds, with the last plan of every agent;
- messages: an agent waits for a teammate's plan (``sends_to``) exactly when the teammate
  sends it (``recipients``): at step 0, at a later step after its announcement, and at a
  rejoin;
- each coupling the registry accepts for it builds an agent that plans.

Only the strategy's public methods are called; where one needs an agent core
(``begin_step``, ``recipients``, ``announce``), it is a real one built from a small
scenario (``analysis.launch.run.build_agent``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.rounds import run_rounds
from agents.strategies.base import CooperationStrategy
from agents.strategies.registry import entry, make_strategy, strategy_class, strategy_names
from analysis.launch.run import build_agent
from comms.messages import Plan, SensorSpec
from world.core import WorldCore

NAMES = strategy_names()
TEAMS = (1, 2, 3, 4)
CASES = [(n, m) for n in NAMES for m in TEAMS]
IDS = [f"{n}-{m}" for n, m in CASES]
COUPLED = [(n, c) for n in NAMES for c in entry(n).couplings]
SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)
T = 4          # turn rates in a stand-in plan (the default horizon's N + 1)
STEP = 5       # the step the stand-in rounds are played at


def _plan(agent: int, step: int, rnd: int, u: float = 0.0) -> Plan:
    """A stand-in Plan of ``agent`` (constant turn rate ``u`` [rad/s])."""
    return Plan(step=step, agent=agent, round=rnd, controls=np.full(T, u),
                poses=np.zeros((T, 3)), corners=np.zeros((T, 4, 2)), individual_cost=1.0,
                sensor=SPEC)


@pytest.mark.parametrize(("name", "m"), CASES, ids=IDS)
def test_a_step_holds_at_least_one_round(name, m):
    cap = make_strategy(name).round_cap(m)
    assert isinstance(cap, int) and cap >= 1


@pytest.mark.parametrize(("name", "m"), CASES, ids=IDS)
def test_planning_ends_within_the_round_cap_and_every_agent_plans(name, m):
    """For every pattern of ``changed`` over the rounds, the rounds as the runtime plays
    them (stop when ``done``) stop by round ``round_cap - 1``, and every agent has planned
    in one of them; ``first_round`` names a round within the cap for each agent."""
    s = make_strategy(name)
    cap = s.round_cap(m)
    for changed in itertools.product((False, True), repeat=cap):
        planned: set[int] = set()
        rnd = 0
        while True:
            planned |= {a for a in range(m) if s.plans_in_round(a, m, rnd)}
            if s.done(m, rnd, changed[rnd]):
                break
            rnd += 1
            assert rnd < cap, f"not done after round_cap = {cap} rounds ({changed})"
        assert planned == set(range(m)), changed
    for a in range(m):
        first = s.first_round(a, m)
        assert first is not None and 0 <= first < cap and s.plans_in_round(a, m, first)


def _held_sets(m: int, cap: int) -> list[dict[int, Plan]]:
    """Sets of plans an agent may hold at step STEP, its own among them: everybody's of one
    (step, round) for the steps before, at and after STEP, and mixtures of those."""
    sets = [{b: _plan(b, STEP + ds, q) for b in range(m)}
            for ds in (-2, -1, 0, 1) for q in range(cap)]
    rng = np.random.default_rng(7)
    for _ in range(20):
        sets.append({b: _plan(b, STEP + int(rng.integers(-2, 2)), int(rng.integers(cap)))
                     for b in range(m) if rng.random() < 0.8})
    return sets


@pytest.mark.parametrize(("name", "m"), CASES, ids=IDS)
def test_visible_holds_only_teammates_plans_up_to_the_step(name, m):
    """Whatever an agent holds, the plans it plans against are teammates' (never its own),
    of this step or earlier, each one of those it holds, once."""
    s = make_strategy(name)
    cap = s.round_cap(m)
    for held in _held_sets(m, cap):
        for a, rnd in itertools.product(range(m), range(cap)):
            seen = s.visible(a, STEP, rnd, held)
            assert all(isinstance(p, Plan) for p in seen)
            agents = [p.agent for p in seen]
            assert a not in agents, (a, rnd)
            assert len(set(agents)) == len(agents)
            assert all(p.step <= STEP for p in seen), [(p.agent, p.step) for p in seen]
            assert all(held.get(p.agent) is p for p in seen)


@pytest.mark.parametrize("moving", [False, True], ids=["settled", "moving"])
@pytest.mark.parametrize(("name", "m"), CASES, ids=IDS)
def test_run_rounds_ends_with_the_last_plan_of_every_agent(name, m, moving):
    """run_rounds with a stand-in ``plan`` (plans that settle after round 0, or move every
    round) plays at most ``round_cap`` rounds, never shows an agent its own plan, and
    returns the last plan each agent made; every agent made one."""
    s = make_strategy(name)
    cap = s.round_cap(m)
    calls: list[tuple[int, int]] = []
    last: dict[int, Plan] = {}

    def plan(agent: int, rnd: int, visible: list[Plan]) -> Plan:
        assert all(p.agent != agent for p in visible)
        calls.append((agent, rnd))
        last[agent] = _plan(agent, STEP, rnd, 0.01 * rnd if moving else 0.05)
        return last[agent]

    held = {b: _plan(b, STEP - 1, 0) for b in range(m)}      # the previous step's plans
    final = run_rounds(s, m, STEP, plan, held=held)
    assert max(r for _, r in calls) < cap
    assert len(calls) == len(set(calls))                      # one plan per agent a round
    assert set(final) == {a for a, _ in calls} == set(range(m))
    assert all(final[a] is last[a] for a in final)


def _team(name: str, m: int):
    """The agents of a small run of ``name`` with ``m`` agents, told the start poses, and a
    world for their observations. The coordination threshold lies between the couplings of
    the small team's pairs (1.4 to 2.0 nats at step 0 for three agents), so that a strategy
    that chooses recipients by it sends to some teammates and not to others."""
    sc = small_scenario({"team.strategy": name, "team.agents": m, "run.predictions": False,
                         "planner.coordination_threshold": 1.5})
    world = WorldCore(sc)
    world.reset(sc.seed)
    cores = [build_agent(sc, j, predictions=False) for j in range(m)]
    for core in cores:
        core.know_start(world.poses)
    return sc, world, cores


def _waits_for(s: CooperationStrategy, src: int, m: int, announced, fresh: bool) -> set[int]:
    """The teammates that wait for ``src``'s plans, by ``sends_to``."""
    return {r for r in range(m) if r != src and s.sends_to(src, r, m, announced, fresh)}


@pytest.mark.parametrize(("name", "m"), CASES, ids=IDS)
def test_an_agent_waits_for_exactly_the_plans_sent_to_it(name, m):
    """At step 0 (nothing announced, every agent fresh), at step 1 (after each agent
    announced with its likelihood of step 0) and for an agent restarted at step 3 (fresh
    again), the teammates ``sends_to`` says wait for a plan are the plan's
    ``recipients``; nobody sends to itself."""
    sc, world, cores = _team(name, m)
    for core in cores:
        core.begin_step(0, world.poses[core.id])
        to = core.strategy.recipients(core.view())
        assert core.id not in to and len(set(to)) == len(to) and set(to) <= set(range(m))
        assert set(to) == _waits_for(core.strategy, core.id, m, None, fresh=True)
    for core in cores:                      # each agent's own decision of its first round
        plan = core.plan_round(0, core.strategy.first_round(core.id, m))
        assert plan is not None
    obs = world.step({core.id: core.control(0).u for core in cores})
    announced = {core.id: core.observe(obs[core.id]).coordinate for core in cores}
    for core in cores:
        core.finish_step(0)
        core.begin_step(1, obs[core.id].next_pose)
        to = core.strategy.recipients(core.view())
        assert set(to) == _waits_for(core.strategy, core.id, m, announced[core.id],
                                     fresh=False)
    restarted = build_agent(sc, m - 1, predictions=False, restart=3)
    restarted.begin_step(3, world.poses[m - 1])
    assert set(restarted.strategy.recipients(restarted.view())) == _waits_for(
        restarted.strategy, m - 1, m, None, fresh=True)


@pytest.mark.parametrize(("name", "coupling"), COUPLED, ids=[f"{n}-{c}" for n, c in COUPLED])
def test_each_accepted_coupling_builds_an_agent_that_plans(name, coupling):
    """A scenario with the strategy and any coupling its entry accepts loads; its agent 0
    holds the registered class with that coupling and makes a plan in its first round: one
    turn rate per step of the horizon, within the turn-rate bound."""
    sc = small_scenario({"team.strategy": name, "team.coupling": coupling,
                         "run.predictions": False})
    core = build_agent(sc, 0, predictions=False)
    assert type(core.strategy) is strategy_class(name)
    assert core.strategy.coupling == sc.team.coupling == coupling
    world = WorldCore(sc)
    world.reset(sc.seed)
    core.begin_step(0, world.poses[0])
    rnd = core.strategy.first_round(0, sc.team.agents)
    plan = core.plan_round(0, rnd)
    assert (plan.step, plan.agent, plan.round) == (0, 0, rnd)
    assert plan.controls.shape == (sc.planner.horizon + 1,)
    assert np.all(np.abs(plan.controls) <= sc.uav.max_turn_rate + 1e-12)
