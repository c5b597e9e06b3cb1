"""Adaptive cooperation (agents/strategies/adaptive.py): plans go to a later teammate only
while the bound on the pair's coupling reaches the threshold.

- The decision's bound really bounds the coupling of *any* plan the teammate can fly from
  where it was last seen (Hypothesis over the teammate's heading and turn rates).
- Threshold 0 coordinates always: the same trajectories as greedy, with fewer bytes (the
  last agent's plan, which nobody plans against, is not sent).
- An unreachable threshold sends no plan after step 0.
- Lost plans and delayed announcements still give a complete, repeatable run.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from small_scenarios import small_scenario

from agents.bound import coupling_weights, horizon_bound
from agents.filter import predict
from agents.horizon import PredictedPrior
from analysis.launch.run import build_agent, run_team
from world.kinematics import rollout
from world.scenario import Scenario


def _scenario(**kw) -> Scenario:
    """The small scenario for six steps over a Gaussian prior around the target, the UAVs
    60 m apart 90 m north (within reach of each other's footprints), 2 sampled histories,
    no predicted costs."""
    return small_scenario({"run.steps": 6, "planner.samples": 2, "target.prior": "gaussian",
                           "team.start_y": 90.0, "team.spacing": 60.0,
                           "run.predictions": False, **kw},
                          defaults=("planner.prediction_samples",))


def _run(**kw) -> tuple[dict, list[dict]]:
    lines: list[dict] = []
    summary = run_team(_scenario(**kw), None, progress=lines.append)
    return summary, lines


# --- the decision's bound --------------------------------------------------------------------

@pytest.fixture(scope="module")
def decision():
    """Agent 0 of two, with a plan over a Gaussian belief, teammate last seen 2 steps ago."""
    sc = _scenario(**{"team.agents": 2, "team.strategy": "adaptive"})
    core = build_agent(sc, 0)
    pose = np.array([120.0, 110.0, np.pi / 2])
    dec = core.planner.plan(core.filter.belief, pose, 0, "individual", [],
                            np.random.default_rng(1))
    from comms.messages import Plan

    core.own_plan = Plan(step=0, agent=0, round=0, controls=dec.controls, poses=dec.poses,
                         corners=dec.corners, individual_cost=dec.individual_cost,
                         sensor=core.spec)
    seen = (-1, 175.0, 120.0)            # (step, x, y): two steps before the decided step 1
    core.last_seen[1] = seen
    next_pose = rollout(pose, dec.controls[:1], sc.uav.speed, sc.world.dt,
                        sc.uav.max_turn_rate)[0]
    core.strategy.coordination_set(core.view(), 0, next_pose)
    return core, next_pose, seen


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(heading=st.floats(-np.pi, np.pi),
       controls=st.lists(st.floats(-0.2, 0.2), min_size=6, max_size=6))
def test_decision_bound_holds_for_every_reachable_teammate_plan(decision, heading, controls):
    """Whatever the teammate flies from where it was last seen, the bound on the pair's
    coupling along its real footprints (it as the perfect sensor, Eq. 23) is no larger than
    the bound on the squares the decision used."""
    core, next_pose, (s, x, y) = decision
    p = core.planner
    u = np.array(controls)
    gap = 1 - s                                    # steps from last seen to the decided step
    start = rollout(np.array([x, y, heading]), u[:gap], core.scenario.uav.speed,
                    core.scenario.world.dt, core.scenario.uav.max_turn_rate)[-1]
    mate = p.track(start, u[gap:gap + p.steps][None])
    shifted = np.r_[core.own_plan.controls[1:], core.own_plan.controls[-1:]]
    own = p.track(next_pose, shifted[None])
    prior = PredictedPrior.build(core.grid, predict(core.filter.belief, p.kernel), p.kernel,
                                 p.steps)
    w = coupling_weights(p.steps)
    real = float(horizon_bound(prior, own, mate.corners)[0] @ w)
    assert real <= core.strategy.bounds[1] + 1e-9


def test_decision_bound_is_positive_when_the_teammate_is_near(decision):
    """The teammate last seen 55 m away can reach the footprints: the bound is not zero, and
    it falls as the teammate is seen farther away (down to zero out of reach)."""
    core, next_pose, _ = decision
    near = core.strategy.bounds[1]
    assert near > 0.1
    core.last_seen[1] = (-1, 290.0, 290.0)
    core.strategy.coordination_set(core.view(), 0, next_pose)
    far = core.strategy.bounds[1]
    assert far < near


# --- whole runs ---------------------------------------------------------------------------------

def test_threshold_zero_flies_greedy_with_fewer_bytes():
    """Threshold 0: every pair coordinates, so the team flies exactly the greedy plans; the
    last agent's plans (which nobody plans against) are not sent."""
    g_sum, g_lines = _run(**{"team.agents": 3, "team.strategy": "greedy"})
    a_sum, a_lines = _run(**{"team.agents": 3, "team.strategy": "adaptive",
                             "planner.coordination_threshold": 0.0})
    assert [x["controls"] for x in a_lines] == [x["controls"] for x in g_lines]
    assert [[a["entropy"] for a in x["agents"]] for x in a_lines] == \
        [[a["entropy"] for a in x["agents"]] for x in g_lines]
    assert a_sum["messages_sent"] == g_sum["messages_sent"] - len(g_lines)
    assert a_sum["bytes_sent"] < g_sum["bytes_sent"]
    assert all(x["agents"][0]["coordinate"] == [1, 2] for x in a_lines)
    assert all(x["agents"][2]["coordinate"] == [] for x in a_lines)


def test_unreachable_threshold_sends_no_plans_after_the_first_step():
    """A threshold no bound reaches: the plans of step 0 (sent before anything is known) are
    the only ones; the message count is the independent team's plus those."""
    m = 3
    i_sum, _ = _run(**{"team.agents": m, "team.strategy": "independent"})
    a_sum, a_lines = _run(**{"team.agents": m, "team.strategy": "adaptive",
                             "planner.coordination_threshold": 1e9})
    assert a_sum["messages_sent"] == i_sum["messages_sent"] + (m - 1)
    assert all(a["coordinate"] == [] for x in a_lines[1:] for a in x["agents"])
    # at step 0 both later teammates (60 m and 120 m away) are within reach, so their
    # bounds are positive, and below the threshold: that is why no plan goes to them
    bounds = a_lines[0]["agents"][0]["coordination_bounds"]
    assert set(bounds) == {"1", "2"} and all(0.0 < v < 1e9 for v in bounds.values())


def test_lossy_delayed_links_give_a_complete_repeatable_run():
    """Loss and latency over a step: announcements and plans are lost or late, and still the
    run completes and repeats byte for byte."""
    kw = {"team.agents": 3, "team.strategy": "adaptive", "comms.loss": 0.4,
          "comms.latency": 1.3, "planner.coordination_threshold": 0.5, "seed": 4}
    _, a = _run(**kw)
    _, b = _run(**kw)
    assert len(a) == _scenario(**kw).run.steps == 6

    def content(lines):  # the log lines without their wall-clock timings
        return [{k: v for k, v in x.items() if k != "_timing"} for x in lines]

    assert content(a) == content(b)
    assert any(a_["coordinate"] != [] for x in a for a_ in x["agents"][:2])
