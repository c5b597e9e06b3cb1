"""Unit tests of the agent core (agents/core.py, ``AgentCore``) through its public methods,
one behaviour each: the plan of a round and the control taken from it, the plans held
from teammates, late and too old likelihoods (against fusion by hand with a GridFilter),
the miss update over a footprint, the restore of a donated belief and the count of
unknown messages.

The cores are built as a run builds them (``analysis.launch.run.build_agent``) from a small
scenario; observations are made up where a closed form needs a known one, and taken from
the world (``WorldCore``) otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.filter import GridFilter, cell_likelihood_box, filter_motion
from agents.rounds import RoundProtocol
from analysis.launch.run import build_agent
from comms.messages import Control, Likelihood, Observation, Plan, Start
from world.core import WorldCore
from world.footprint import footprint_corners
from world.scenario import Scenario
from world.sensors import sensor_from_spec
from world.target import initial_belief

NORTH = math.pi / 2


def _scenario(**kw) -> Scenario:
    """The small scenario without predicted costs (they do not touch what is tested)."""
    return small_scenario({"run.predictions": False, **kw})


def _core(sc: Scenario, agent: int = 0):
    return build_agent(sc, agent, predictions=False)


def _observations(sc: Scenario, steps: int) -> list[dict[int, Observation]]:
    """Every agent's observations of ``steps`` steps of the world, flying straight."""
    world = WorldCore(sc)
    world.reset(sc.seed)
    return [world.step(dict.fromkeys(range(sc.team.agents), 0.0)) for _ in range(steps)]


def _likelihood(obs: Observation, spec) -> Likelihood:
    """The Likelihood message a teammate sends for its observation ``obs``."""
    return Likelihood(step=obs.step, agent=obs.agent, pose=obs.pose, roll=obs.roll, z=obs.z,
                      sensor=spec)


def _plan(agent: int, step: int, rnd: int, spec, u: float = 0.0) -> Plan:
    return Plan(step=step, agent=agent, round=rnd, controls=np.full(4, u),
                poses=np.zeros((4, 3)), corners=np.zeros((4, 4, 2)), individual_cost=1.0,
                sensor=spec)


# --- the plan and the control ------------------------------------------------------------------

def test_the_control_is_the_first_turn_rate_of_the_round_plan():
    """begin_step, then plan_round in the agent's round: a Plan of this step, agent and
    round, one turn rate per step of the horizon within +-max_turn_rate; control() sends
    its first one."""
    sc = _scenario()
    core = _core(sc)
    core.begin_step(0, np.array([110.0, 60.0, NORTH]))
    plan = core.plan_round(0, 0)
    assert (plan.step, plan.agent, plan.round) == (0, 0, 0)
    assert plan.controls.shape == (sc.planner.horizon + 1,)
    assert np.all(np.abs(plan.controls) <= sc.uav.max_turn_rate + 1e-12)
    control = core.control(0)
    assert isinstance(control, Control) and (control.step, control.agent) == (0, 0)
    assert control.u == plan.controls[0]


def test_no_control_before_a_plan():
    core = _core(_scenario())
    core.begin_step(0, np.array([110.0, 60.0, NORTH]))
    with pytest.raises(RuntimeError, match="agent 0 has no plan at step 0"):
        core.control(0)


def test_the_core_plans_in_the_rounds_the_protocol_names_it_for():
    """Greedy: the round protocol names agent 1 of two for round 1, not round 0; asked in
    round 1, its core plans that round's Plan."""
    core = _core(_scenario(**{"team.strategy": "greedy"}), agent=1)
    protocol = RoundProtocol(core.strategy, 2)
    assert protocol.planners(0) == [0] and protocol.planners(1) == [1]
    core.begin_step(0, np.array([190.0, 60.0, NORTH]))
    assert core.own_plan is None
    plan = core.plan_round(0, 1)
    assert (plan.agent, plan.round) == (1, 1) and core.own_plan is plan


# --- messages ------------------------------------------------------------------------------------

def test_receive_keeps_the_latest_plan_of_each_teammate_and_ignores_its_own():
    """Per teammate the plan of the latest (step, round) is held, whatever the order of
    arrival; a plan under the agent's own id is not held."""
    sc = _scenario(**{"team.agents": 3})
    core = _core(sc)
    spec = core.spec
    newer, older = _plan(1, 2, 1, spec, 0.1), _plan(1, 2, 0, spec, 0.2)
    core.receive(newer)
    core.receive(older)                                  # arrives late: not held
    core.receive(_plan(2, 1, 0, spec))
    later = _plan(2, 2, 0, spec, 0.3)
    core.receive(later)
    core.receive(_plan(0, 5, 0, spec))                   # its own id
    assert core.plans == {1: newer, 2: later}
    assert core.rejected == 0


def test_an_unknown_message_is_counted_and_dropped():
    """Anything but a Plan or a Likelihood is counted in ``rejected`` and changes nothing."""
    core = _core(_scenario())
    for msg in (Control(step=0, agent=1, u=0.1), Start(poses=np.zeros((2, 3))), "hello"):
        core.receive(msg)
    assert core.rejected == 3
    assert core.plans == {} and core.fusion.held == {} and core.last_seen == {}


# --- fusion --------------------------------------------------------------------------------------

def _drive(core, obs: list[dict[int, Observation]], deliver: dict[int, list[Likelihood]]):
    """Steps 0 .. len(obs) - 1 of ``core``'s agent: its own observation, and at step k the
    teammates' likelihoods ``deliver[k]``; returns the step records."""
    records = []
    for k, o in enumerate(obs):
        core.begin_step(k, o[core.id].pose)
        for msg in deliver.get(k, []):
            core.receive(msg)
        core.observe(o[core.id])
        records.append(core.finish_step(k))
    return records


def _by_hand(sc: Scenario, core, obs, fused: list[list[Observation]]):
    """The belief predicted past the last step by fusing, at each step k, the observations
    ``fused[k]`` in agent order with a fresh GridFilter (Eq. 27-29)."""
    f = GridFilter(core.grid, filter_motion(sc),
                   initial_belief(sc.target, core.grid.xs, core.grid.ys))
    for at_k in fused:
        boxes = []
        for o in sorted(at_k, key=lambda o: o.agent):
            spec = core.spec
            corners = footprint_corners(o.pose, o.roll, spec.altitude, spec.fov)
            boxes.append(cell_likelihood_box(sensor_from_spec(spec), o.z, o.pose, corners,
                                             core.grid))
        f.update_boxes(boxes)
        f.predict()
    return f.belief


def test_a_late_likelihood_within_the_window_is_refiltered_in_order():
    """The teammate's likelihood of step 0 arrives at step 2 (its others on time): the
    belief after step 2 is the one of fusing every likelihood at its own step, in agent
    order (by hand), not the one of never getting it; it is counted in late_fused."""
    sc = _scenario(**{"comms.oosm_window": 3})
    obs = _observations(sc, 3)
    core = _core(sc)
    mate = [_likelihood(o[1], core.spec) for o in obs]
    records = _drive(core, obs, {1: [mate[1]], 2: [mate[0], mate[2]]})
    expected = _by_hand(sc, core, obs, [[o[0], o[1]] for o in obs])
    np.testing.assert_allclose(core.filter.belief, expected, rtol=0, atol=1e-15)
    without = _by_hand(sc, core, obs, [[obs[0][0]], [obs[1][0], obs[1][1]],
                                       [obs[2][0], obs[2][1]]])
    assert np.abs(expected - without).max() > 1e-9          # the late one mattered
    assert core.late_fused == 1 and records[-1]["late_fused"] == 1
    assert [r["fused"] for r in records] == [[0], [0, 1], [0, 1]]
    assert core.too_old == 0


def test_a_likelihood_older_than_the_window_is_counted_and_not_fused():
    """Window 2: at step 4 a likelihood of step 2 (two steps old) is still taken, one of
    step 1 (three) is counted in too_old and dropped: the belief is the one of a core that
    never got it."""
    sc = _scenario(**{"comms.oosm_window": 2})
    obs = _observations(sc, 5)
    core, never = _core(sc), _core(sc)
    spec = core.spec
    mate = [_likelihood(o[1], spec) for o in obs]
    on_time = {k: [mate[k]] for k in (0, 3, 4)}
    records = _drive(core, obs, {**on_time, 4: [mate[4], mate[1], mate[2]]})
    _drive(never, obs, {**on_time, 4: [mate[4], mate[2]]})
    assert core.too_old == 1 and records[-1]["too_old"] == 1
    assert core.late_fused == 1                              # the one of step 2
    assert 1 not in core.fusion.held
    np.testing.assert_array_equal(core.filter.belief, never.filter.belief)


def test_a_miss_scales_the_belief_in_the_footprint_by_p_miss():
    """An own miss (z = NaN) over a footprint, nothing else fused: relative to the belief
    predicted to the step, the posterior is P_miss / Z on every cell wholly inside the
    footprint and 1 / Z on every cell it does not touch (Eq. 27, 29), Z < 1 the
    probability of the miss."""
    sc = _scenario(**{"team.agents": 1})
    core = _core(sc)
    posteriors = []
    core.belief_observer = lambda agent, step, belief: posteriors.append(belief.copy())
    # step 0: a miss to the south-west, so that the belief predicted to step 1 is not flat
    first, pose = np.array([100.0, 100.0, NORTH]), np.array([150.0, 150.0, NORTH])
    core.begin_step(0, first)
    core.observe(Observation(step=0, agent=0, pose=first, roll=0.0, z=math.nan,
                             next_pose=pose))
    core.finish_step(0)
    before = core.filter.belief.copy()
    core.begin_step(1, pose)
    core.observe(Observation(step=1, agent=0, pose=pose, roll=0.0, z=math.nan,
                             next_pose=pose))
    core.finish_step(1)
    ratio = posteriors[1] / before
    corners = footprint_corners(pose, 0.0, sc.uav.altitude, sc.uav.fov)   # a square, at roll 0
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    g = core.grid
    x0, y0 = g.xs - g.cell / 2, g.ys - g.cell / 2                          # cell edges [m]
    inside = (((y0 >= lo[1]) & (y0 + g.cell <= hi[1]))[:, None]
              & ((x0 >= lo[0]) & (x0 + g.cell <= hi[0]))[None, :])
    outside = (((y0 + g.cell <= lo[1]) | (y0 >= hi[1]))[:, None]
               | ((x0 + g.cell <= lo[0]) | (x0 >= hi[0]))[None, :])
    half = sc.uav.altitude * math.tan(sc.uav.fov / 2)                     # 41.4 m
    assert inside.sum() == (2 * math.floor(half / g.cell)) ** 2 == 256
    assert np.ptp(before[inside]) > 0                   # the step-0 miss shaped it there
    np.testing.assert_allclose(ratio[inside], ratio[inside][0], rtol=1e-12)
    np.testing.assert_allclose(ratio[outside], ratio[outside][0], rtol=1e-12)
    assert ratio[inside][0] / ratio[outside][0] == pytest.approx(sc.sensor.p_miss, rel=1e-12)
    assert ratio[outside][0] > 1.0                                          # 1 / Z, Z < 1


def test_restore_normalises_a_donated_belief_and_refuses_another_grid():
    sc = _scenario()
    core = _core(sc)
    rng = np.random.default_rng(0)
    donated = rng.uniform(0.0, 1.0, core.grid.shape)
    core.restore(3.0 * donated)
    assert core.filter.belief.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(core.filter.belief, donated / donated.sum(), rtol=1e-12)
    with pytest.raises(ValueError, match=r"agent 0: a belief of shape \(3, 3\) for a grid "
                                         r"of \(60, 60\)"):
        core.restore(np.ones((3, 3)))
