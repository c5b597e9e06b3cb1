"""The per-step check of the coupling bound on a two-agent run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from small_scenarios import small_scenario

from analysis.boundcheck import bound_check
from analysis.launch.run import run_team

# a Gaussian prior around the target, the UAVs 40 m apart 90 m north: coupled from step 0
CLOSE = {"target.prior": "gaussian", "team.start_y": 90.0, "team.spacing": 40.0}


def test_bound_check_reports_every_step(tmp_path):
    """Every checked step has both costs, the gap, the bound (>= 0) and a verdict that
    matches gap <= bound; on this run the bound holds at every step, for the independent
    and for the greedy team; the summary is written as JSON."""
    sc = small_scenario(CLOSE)
    run_team(sc, tmp_path)
    res = bound_check(tmp_path)
    assert res["steps"] == sc.run.steps - 1 == 3
    for r in res["rows"]:
        assert r["gap"] == pytest.approx(r["J_independent"] - r["J_full"])
        assert r["bound"] >= -1e-9
        assert r["within"] == (r["gap"] <= r["bound"] + 1e-9)
        assert r["gap_greedy"] == pytest.approx(r["J_greedy"] - r["J_full"])
        assert r["within_greedy"] == (r["gap_greedy"] <= r["bound"] + 1e-9)
    rows = res["rows"]
    assert res["fraction_within"] == np.mean([r["within"] for r in rows]) == 1.0
    assert res["fraction_within_greedy"] == np.mean([r["within_greedy"] for r in rows]) == 1.0
    assert res["failures"] == []
    saved = json.loads((tmp_path / "bound_check.json").read_text())
    assert saved["fraction_within"] == res["fraction_within"]


def test_bound_check_needs_two_agents(tmp_path):
    """A team of three is refused with the reason."""
    run_team(small_scenario({**CLOSE, "team.agents": 3, "run.steps": 2}), tmp_path)
    with pytest.raises(ValueError, match="two agents"):
        bound_check(tmp_path)


def test_bound_check_of_a_mixed_team_plans_each_agent_with_its_own_sensor(tmp_path,
                                                                          monkeypatch):
    """A bearing camera and a range sensor: each agent's decisions are made by its own
    planner (its sensor model), and the bound holds at every checked step."""
    from agents.planner import RecedingHorizonPlanner

    kinds: set = set()
    orig = RecedingHorizonPlanner.plan

    def plan(self, *args, **kwargs):
        kinds.add(type(self.sensor).__name__)
        return orig(self, *args, **kwargs)

    sc = small_scenario({**CLOSE, "team.strategy": "independent", "team.members": [
        {"kind": "bearing"}, {"kind": "range", "sigma": 4.0}]})
    run_team(sc, tmp_path)
    monkeypatch.setattr(RecedingHorizonPlanner, "plan", plan)
    res = bound_check(tmp_path)
    assert kinds == {"BearingSensor", "RangeSensor"}
    assert res["steps"] == sc.run.steps - 1 and res["fraction_within"] == 1.0
