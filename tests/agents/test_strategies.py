"""Tests of the cooperation strategies (agents/strategies/) alone and inside a 2-agent team.

The team tests spy on the agent cores of an in-process run (analysis.launch.run.run_team): every
message an agent receives, every plan it sends, and every call of its planner, to check who
plans in which round against which plans, and that a planner only ever sees Plan objects that
were delivered to its agent.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from agents.core import AgentCore
from agents.planner import RecedingHorizonPlanner
from agents.runtime import AgentRuntime
from agents.strategies import (
    FullCooperation,
    GreedySequential,
    Independent,
    make_strategy,
)
from analysis.launch.run import run_team
from comms.messages import Plan, SensorSpec
from world.scenario import Scenario, with_overrides

SPEC = SensorSpec(kind="bearing", p_miss=0.1, sigma=0.05, altitude=100.0, fov=0.785)
SMALL = {"grid.width": 300.0, "grid.height": 300.0, "run.steps": 3, "planner.budget": 6,
         "planner.samples": 2, "team.agents": 2, "target.start": "fixed",
         "target.start_x": 150.0, "target.start_y": 150.0, "team.start_y": 60.0,
         "planner.max_rounds": 3}


def _plan(agent: int, step: int, rnd: int = 0) -> Plan:
    steps = 4
    return Plan(step=step, agent=agent, round=rnd, controls=np.zeros(steps),
                poses=np.zeros((steps, 3)), corners=np.zeros((steps, 4, 2)),
                individual_cost=0.0, sensor=SPEC)


# --- the strategies alone ----------------------------------------------------------------------

def test_greedy_rounds_and_visibility():
    """Greedy: agent r plans in round r, against the plans of agents before it only."""
    s = GreedySequential("bound")
    assert [s.plans_in_round(a, 3, 1) for a in range(3)] == [False, True, False]
    held = {0: _plan(0, 5), 2: _plan(2, 4)}
    assert s.visible(0, 5, 0, held) == []
    assert s.visible(1, 5, 1, held) == [held[0]]
    assert s.visible(1, 5, 1, {0: _plan(0, 6)}) == []           # not from the future
    assert s.visible(2, 5, 2, {0: held[0], 1: _plan(1, 5)})[0] is held[0]
    assert not s.done(3, 1, True) and s.done(3, 2, False)


def test_full_rounds_and_visibility():
    """Full: everyone plans every round; round 0 against last step's plans, round r against
    the others' round r - 1 plans of this step."""
    s = FullCooperation("bound", max_rounds=4)
    assert all(s.plans_in_round(a, 3, r) for a in range(3) for r in range(4))
    old, cur0, cur1 = _plan(1, 4, 2), _plan(1, 5, 0), _plan(1, 5, 1)
    assert s.visible(0, 5, 0, {1: old}) == [old]
    assert s.visible(0, 5, 0, {1: cur0}) == []                  # this step's: not in round 0
    assert s.visible(0, 5, 1, {1: cur0}) == [cur0]
    assert s.visible(0, 5, 1, {1: cur1}) == []                  # same round: not yet
    assert s.visible(0, 5, 2, {1: cur1, 0: _plan(0, 5, 1)}) == [cur1]
    assert not s.done(2, 0, True)
    assert s.done(2, 1, False) and not s.done(2, 1, True)
    assert s.done(2, 3, True)                                   # round limit


def test_independent_plans_alone_and_sends_nothing():
    """Independent: one round, no plans sent, seen or waited for."""
    s = make_strategy("independent", max_rounds=5)
    assert s.coupling == "individual" and s.round_cap(3) == 1
    assert not s.sends_to(0, 1, 2, None, fresh=True)
    assert s.plans_in_round(1, 2, 0) and not s.plans_in_round(1, 2, 1)
    assert s.visible(1, 5, 0, {0: _plan(0, 5)}) == []
    assert s.done(2, 0, True)


@pytest.mark.parametrize(("name", "cls"), [("independent", Independent),
                                           ("greedy", GreedySequential),
                                           ("full", FullCooperation)],
                         ids=["independent", "greedy", "full"])
def test_make_strategy_builds_by_name(name, cls):
    """make_strategy returns the named class with the given coupling and round limit, and
    the strategy's own coupling when none is given."""
    coupling = "individual" if name == "independent" else "joint"
    s = make_strategy(name, coupling, max_rounds=3)
    assert isinstance(s, cls) and s.name == name and s.coupling == coupling
    assert make_strategy(name).coupling == ("individual" if name == "independent" else "bound")


def test_make_strategy_rejects_a_meaningless_coupling():
    """A strategy whose agents plan alone takes no coupling but 'individual'; the error names
    the field, the value and what the strategy accepts."""
    with pytest.raises(ValueError, match=r"team.coupling = 'bound'.*'individual'"):
        make_strategy("independent", "bound")
    with pytest.raises(ValueError, match="'bound', 'joint'"):
        make_strategy("greedy", "individual")


def test_make_strategy_rejects_unknown_name():
    """An unknown strategy name raises ValueError naming the allowed ones."""
    with pytest.raises(ValueError, match="independent") as err:
        make_strategy("anarchy", "bound")
    assert all(n in str(err.value) for n in ("full", "greedy", "independent", "anarchy"))


# --- the strategies in a team ------------------------------------------------------------------

def _spy_run(monkeypatch, strategy: str, coupling: str | None = None) -> dict:
    """Run a 2-agent team, recording received messages, sent plans and planner calls."""
    log: dict = {"received": {}, "sent": [], "plan": [], "predict": []}
    stacks: dict = {}        # agents run in threads: one call stack per thread

    class _Who:
        def _stack(self):
            return stacks.setdefault(threading.get_ident(), [])

        def append(self, item):
            self._stack().append(item)

        def pop(self):
            return self._stack().pop()

        def __getitem__(self, i):
            return self._stack()[i]

    who = _Who()
    orig_receive, orig_round = AgentCore.receive, AgentCore.plan_round
    orig_account = AgentCore.account
    orig_send = AgentRuntime._send
    orig_plan, orig_pred = RecedingHorizonPlanner.plan, RecedingHorizonPlanner.predictions

    def receive(self, msg):
        log["received"].setdefault(self.id, []).append(msg)
        return orig_receive(self, msg)

    def plan_round(self, step, rnd):
        who.append((self.id, step, rnd))
        try:
            out = orig_round(self, step, rnd)
        finally:
            who.pop()
        return out

    def send(self, dest, msg, *args, **kwargs):
        if isinstance(msg, Plan):
            log["sent"].append(msg)
        return orig_send(self, dest, msg, *args, **kwargs)

    def account(self, step):
        who.append((self.id, step, None))
        try:
            return orig_account(self, step)
        finally:
            who.pop()

    def _delivered(agent, plans):
        got = log["received"].get(agent, [])
        return [any(p is m for m in got) for p in plans]

    def plan(self, belief, pose, step, coupling, plans, rng, previous=None, start=None,
             **kw):
        agent, st, rnd = who[-1]
        log["plan"].append({"agent": agent, "step": st, "round": rnd, "coupling": coupling,
                            "plans": [(p.agent, p.step, p.round) for p in plans],
                            "delivered": _delivered(agent, plans)})
        return orig_plan(self, belief, pose, step, coupling, plans, rng, previous, start, **kw)

    def predictions(self, belief, pose, step, controls, plans, rng):
        agent, st, _ = who[-1]
        log["predict"].append({"agent": agent, "step": st,
                               "delivered": _delivered(agent, plans)})
        return orig_pred(self, belief, pose, step, controls, plans, rng)

    monkeypatch.setattr(AgentCore, "receive", receive)
    monkeypatch.setattr(AgentCore, "plan_round", plan_round)
    monkeypatch.setattr(AgentCore, "account", account)
    monkeypatch.setattr(AgentRuntime, "_send", send)
    monkeypatch.setattr(RecedingHorizonPlanner, "plan", plan)
    monkeypatch.setattr(RecedingHorizonPlanner, "predictions", predictions)
    sc = with_overrides(Scenario(), {**SMALL, "team.strategy": strategy,
                                     **({} if coupling is None else {"team.coupling": coupling})})
    log["summary"] = run_team(sc, None)
    log["scenario"] = sc
    return log


@pytest.mark.parametrize("strategy", ["independent", "greedy", "full"])
def test_planners_only_use_delivered_plans(monkeypatch, strategy):
    """Every Plan an agent's planner is given was delivered to that agent through receive."""
    log = _spy_run(monkeypatch, strategy)
    assert log["plan"] and log["predict"]
    for call in log["plan"] + log["predict"]:
        assert all(call["delivered"]), call
    for agent, msgs in log["received"].items():          # and nobody hears its own plans
        assert all(m.agent != agent for m in msgs if isinstance(m, Plan))


def test_greedy_team_plans_in_index_order(monkeypatch):
    """Greedy: agent 0 plans against nothing, agent 1 against agent 0's plan of this step."""
    log = _spy_run(monkeypatch, "greedy")
    steps = log["scenario"].run.steps
    calls = log["plan"]
    assert [(c["agent"], c["step"], c["round"]) for c in calls] == [
        (a, k, a) for k in range(steps) for a in (0, 1)]
    for c in calls:
        assert c["coupling"] == "bound"
        assert c["plans"] == ([] if c["agent"] == 0 else [(0, c["step"], 0)]), c


def test_full_team_plans_against_previous_round(monkeypatch):
    """Full: every agent plans every round, against the others' previous-round plans (the
    previous step's final plans in round 0)."""
    log = _spy_run(monkeypatch, "full")
    calls = log["plan"]
    last_round = {}
    for c in calls:
        last_round[c["step"]] = max(last_round.get(c["step"], 0), c["round"])
    for c in calls:
        other = 1 - c["agent"]
        k, r = c["step"], c["round"]
        if r == 0:
            expected = [] if k == 0 else [(other, k - 1, last_round[k - 1])]
        else:
            expected = [(other, k, r - 1)]
        assert c["plans"] == expected, c
    for k, top in last_round.items():
        for r in range(top + 1):                          # both agents in every round
            assert sorted(c["agent"] for c in calls if (c["step"], c["round"]) == (k, r)) \
                == [0, 1]
    assert any(top > 0 for top in last_round.values())


def test_independent_team_shares_no_plans(monkeypatch):
    """Independent: no Plan is ever sent or received and every call uses 'individual'."""
    log = _spy_run(monkeypatch, "independent")
    assert log["sent"] == []
    assert not any(isinstance(m, Plan) for msgs in log["received"].values() for m in msgs)
    assert log["plan"]
    for c in log["plan"]:
        assert c["coupling"] == "individual" and c["plans"] == [] and c["round"] == 0
    sc = log["scenario"]
    # only likelihoods travel between agents: one per agent per step to every other agent
    assert log["summary"]["messages_delivered"] == \
        sc.run.steps * sc.team.agents * (sc.team.agents - 1)


def test_pursuit_baseline_flies_the_proportional_seed(tmp_path):
    """Pursuit: every applied control is the first turn rate of the proportional seed toward
    the most likely cell, no cost evaluated (a baseline follows its policy), no plans sent."""
    import json

    from analysis.launch.run import build_agent

    sc = with_overrides(Scenario(), {**SMALL, "team.strategy": "pursuit",
                                     "run.steps": 3})
    run_team(sc, tmp_path)
    lines = [json.loads(x) for x in (tmp_path / "steps.jsonl").read_text().splitlines()]
    planner = build_agent(sc, 0).planner
    for line in lines:
        for agent in line["agents"]:
            assert agent["evaluations"] == 0 and agent["rounds"] == 1
            assert agent["objective"] is None
    # the first decision is reproducible from the prior alone
    core = build_agent(sc, 0)
    seed = planner.proportional_seed(np.array(lines[0]["poses"][0]), core.filter.belief)
    assert lines[0]["agents"][0]["control"] == pytest.approx(seed[0])
    assert lines[-1]["agents"][0]["comms"]["team_msgs"] == \
        sc.run.steps * (sc.team.agents - 1)               # likelihoods only
