"""A UAV outside the area flies back in (agents/planner.py return_seed, agents/core.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.launch.run import build_agent
from world.scenario import Scenario, with_overrides

SC = with_overrides(Scenario(), {"grid.width": 300.0, "grid.height": 300.0,
                                 "planner.budget": 8, "planner.samples": 4,
                                 "run.predictions": False})


def test_return_seed_heads_for_the_most_probable_box_not_an_edge_cell():
    """With a belief whose largest cell value is on the edge but whose mass is inside, the
    return seed steers to the inside; from outside, heading away, it turns at full rate."""
    core = build_agent(SC, 0)
    p = core.planner
    belief = np.full(p.grid.shape, 1.0)
    belief[:, -1] = 3.0                       # one bright column on the east edge
    belief[20:40, 0:20] = 2.5                 # a block of mass inside, to the south-west
    belief /= belief.sum()
    pose = np.array([150.0, 320.0, math.pi / 2])   # 20 m north of the area, heading north
    assert not p.inside_area(pose)
    back = p.return_seed(pose, belief)
    plain = p.proportional_seed(pose, belief)   # the paper's seed: toward the bright cell
    assert back[0] == SC.uav.max_turn_rate      # a full left turn, back toward the block
    assert plain[0] < 0                         # right, toward the east edge


def test_agent_outside_the_area_flies_back_and_logs_it():
    """An agent core outside the area plans the return seed (one evaluation, no refinement)
    and its step log says it is returning; inside, it optimises as usual."""
    core = build_agent(SC, 0)
    core.begin_step(0, np.array([150.0, 340.0, math.pi / 2]))
    plan = core.plan_round(0, 0)
    assert core._log.get("returning") is True and core._log["evaluations"] == 1
    np.testing.assert_allclose(plan.controls,
                               core.planner.return_seed(plan.poses[0], core.filter.belief))
    core.begin_step(1, np.array([150.0, 150.0, math.pi / 2]))
    core.plan_round(1, 0)
    assert "returning" not in core._log and core._log["evaluations"] > 1


def test_steps_outside_and_the_preference_for_staying_over_the_area():
    """steps_outside counts a candidate's poses beyond the edge; planner.outside_cost adds
    that many times itself to a plan's cost while searching (the reach term on; the default
    scenario searches), and a UAV at the north edge heading out then plans no more steps
    outside than without it."""
    core = build_agent(SC, 0)
    p = core.planner
    pose = np.array([150.0, 290.0, math.pi / 2])        # 10 m inside, heading north
    straight = np.zeros(p.steps)
    assert p.steps_outside(pose, straight[None])[0] == p.steps - 1
    assert Scenario().planner.outside_cost == 0.2

    def cost(c):
        planner = build_agent(with_overrides(SC, {"planner.outside_cost": c}), 0).planner
        return planner.plan(core.filter.belief, pose, 0, "individual", [],
                            np.random.default_rng(0), start=straight[None],
                            refine=False).objective

    assert cost(0.5) - cost(0.0) == pytest.approx(0.5 * (p.steps - 1), rel=1e-9)

    def outside_of_plan(c):
        a = build_agent(with_overrides(SC, {"planner.outside_cost": c}), 0)
        a.begin_step(0, pose)
        return a.planner.steps_outside(pose, a.plan_round(0, 0).controls[None])[0]

    assert outside_of_plan(1.0) <= outside_of_plan(0.0)
