"""Work done ahead of time (agents/planner.py DecisionContext, AgentCore.prepare / idle): an
agent that waits for the plans before its round evaluates its individual costs meanwhile.
However much of that work gets done before the plans arrive, the decisions and the whole
log are the same as computing everything when the round comes."""

from __future__ import annotations

import numpy as np
import pytest

from agents.core import AgentCore
from agents.planner import DecisionContext
from analysis.launch.run import run_team
from world.scenario import Scenario, with_overrides

TRACK = {"grid.width": 400.0, "grid.height": 400.0, "run.steps": 12, "team.agents": 3,
         "target.start": "fixed", "target.start_x": 200.0, "target.start_y": 200.0,
         "target.prior": "gaussian", "target.prior_std": 20.0, "team.start_y": 120.0,
         "team.spacing": 30.0, "planner.budget": 16, "planner.samples": 8}


def _run(tmp_path, name: str, sc: Scenario) -> bytes:
    run_team(sc, tmp_path / name)
    return (tmp_path / name / "steps.jsonl").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["greedy", "adaptive"])
def test_log_is_the_same_however_much_was_evaluated_ahead(tmp_path, monkeypatch, strategy):
    """Three UAVs tracking: the log is byte-identical with the work ahead left to the
    timing of the run, with all of it done before the plans are awaited, and with none."""
    sc = with_overrides(Scenario(), {**TRACK, "team.strategy": strategy})
    timed = _run(tmp_path, "timed", sc)

    real_prepare = AgentCore.prepare

    def eager(self, step):   # every batch ahead, before the first round
        work = real_prepare(self, step)
        while work and self.idle():
            pass
        return False

    monkeypatch.setattr(AgentCore, "prepare", eager)
    assert _run(tmp_path, "eager", sc) == timed
    monkeypatch.setattr(AgentCore, "prepare", lambda self, step: False)
    assert _run(tmp_path, "none", sc) == timed


def test_speculation_fills_the_memo_the_decision_then_uses():
    """Speculating runs the individual-only search; a plan with no coupling then evaluates
    nothing new and chooses what the search found."""
    from analysis.launch.run import build_agent

    sc = with_overrides(Scenario(), {**TRACK, "team.agents": 2})
    core = build_agent(sc, 1)
    core.begin_step(0, np.array([215.0, 120.0, np.pi / 2]))
    ctx = core.planner.begin(core.filter.belief, core.pose, np.random.default_rng(0))
    assert isinstance(ctx, DecisionContext)
    while ctx.speculate():
        pass
    assert 0 < ctx.speculated <= sc.planner.budget
    evaluated = len(ctx._memo)
    alone = core.planner.plan(core.filter.belief, core.pose, 0, "individual", [],
                              np.random.default_rng(0))
    with_ctx = core.planner.plan(core.filter.belief, core.pose, 0, "individual", [],
                                 np.random.default_rng(0), context=ctx)
    assert len(ctx._memo) == evaluated
    np.testing.assert_array_equal(with_ctx.controls, alone.controls)
    assert with_ctx.objective == alone.objective
    assert with_ctx.individual_cost == alone.individual_cost


def test_prepared_decision_only_for_a_later_round():
    """Agent 0 of a greedy team, any agent of an independent or full team, and a joint
    coupling open nothing ahead; agent 1 of a greedy team does."""
    from analysis.launch.run import build_agent

    pose = np.array([215.0, 120.0, np.pi / 2])
    for strategy, coupling, agent, expected in [("greedy", "bound", 0, False),
                                                ("greedy", "bound", 1, True),
                                                ("greedy", "joint", 1, False),
                                                ("independent", "individual", 1, False),
                                                ("full", "bound", 1, False)]:
        sc = with_overrides(Scenario(), {**TRACK, "team.agents": 2, "team.strategy": strategy,
                                         "team.coupling": coupling})
        core = build_agent(sc, agent)
        core.begin_step(0, pose)
        assert core.prepare(0) is expected, (strategy, coupling, agent)
