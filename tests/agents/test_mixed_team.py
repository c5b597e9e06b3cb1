"""A team of different sensors and platforms ([[team.members]]): the world senses with each
UAV's own sensor and flies each on its own platform, and every agent rebuilds a teammate's
likelihood with that teammate's model (from the SensorSpec its messages carry), so that the
team's beliefs agree; the planner's joint coupling simulates a teammate with its announced
model, while the bound uses its footprint alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from small_scenarios import small_scenario

from analysis.launch.api import run_team
from analysis.launch.run import build_agent
from comms.messages import Plan
from world.core import WorldCore, sensor_spec
from world.scenario import Scenario
from world.sensors import BearingSensor, RangeSensor

MIXED = [{"kind": "bearing"}, {"kind": "range", "sigma": 4.0, "altitude": 150.0, "speed": 25.0}]


def _mixed(**overrides) -> Scenario:
    """The small scenario flown by a bearing UAV and a range UAV 40 m apart, 110 m north,
    over a Gaussian prior around the target; the default run length (each test sets its
    own) and predicted costs off."""
    return small_scenario({"team.members": MIXED, "target.prior": "gaussian",
                           "team.start_y": 110.0, "team.spacing": 40.0,
                           "run.predictions": False, **overrides},
                          defaults=("run.steps", "planner.prediction_samples"))


def test_the_world_senses_and_flies_each_uav_with_its_own_sensor_and_platform():
    """Target under both UAVs: the bearing UAV reports an angle, the range UAV the slant
    range from its altitude (within a few sigma); each flies its own speed."""
    sc = _mixed(**{"sensor.p_miss": 0.0, "team.members": [
        {"kind": "bearing", "p_miss": 0.0},
        {"kind": "range", "p_miss": 0.0, "sigma": 1.0, "altitude": 150.0, "speed": 25.0}]})
    world = WorldCore(sc)
    world.reset()
    world.target = np.array([150.0, 110.0])
    world.poses[:, :2] = [[150.0, 110.0], [150.0, 110.0]]          # right above the target
    obs = world.step({0: 0.0, 1: 0.0})
    assert isinstance(world.sensors[0], BearingSensor)
    assert isinstance(world.sensors[1], RangeSensor) and world.sensors[1].altitude == 150.0
    assert abs(obs[0].z) < 5 * sc.team.members[0].sigma            # atan2(0, 0) = 0 + noise
    assert abs(obs[1].z - 150.0) < 5.0                              # slant range ~ altitude
    moved = np.hypot(*(np.array([o.next_pose[:2] - o.pose[:2] for o in obs.values()]).T))
    np.testing.assert_allclose(moved, [20.0, 25.0])


@pytest.mark.parametrize(("strategy", "coupling"), [("greedy", "bound"), ("greedy", "joint"),
                                                    ("independent", None), ("full", "bound")])
def test_a_mixed_team_runs_and_its_beliefs_agree(strategy, coupling):
    """Every agent fuses the same likelihoods, each rebuilt with its sender's model, so all
    agents hold the same belief at every step (their entropies agree to round-off); the
    range UAV's likelihoods are not read as bearings."""
    overrides = {"team.strategy": strategy, "run.steps": 25}
    if coupling:
        overrides["team.coupling"] = coupling
    run = run_team(_mixed(**overrides))
    assert run.summary["steps"] == 25
    for rec in run.records:
        e = [a["entropy"] for a in rec["agents"]]
        assert e[0] == pytest.approx(e[1], abs=1e-9), rec["step"]
    assert any(a["detected"] for rec in run.records for a in rec["agents"])


def test_a_mixed_run_is_a_function_of_its_config_and_seed():
    """Two runs of the same mixed scenario give the same log."""
    a, b = (run_team(_mixed(**{"run.steps": 8})).records for _ in range(2))
    assert len(a) == 8 and a == b


def test_each_agent_plans_with_its_own_model_and_a_teammate_with_its_announced_one():
    """Agent 1's planner is built on its own sensor and platform; the teammate views of its
    joint coupling use the model a plan announces (a bearing teammate for agent 1)."""
    sc = _mixed()
    a0, a1 = build_agent(sc, 0), build_agent(sc, 1)
    assert isinstance(a1.planner.sensor, RangeSensor) and a1.planner.uav.speed == 25.0
    assert isinstance(a0.planner.sensor, BearingSensor) and a0.planner.uav.speed == 20.0
    assert a0.planner.fastest == a1.planner.fastest == 25.0
    pose = np.array([150.0, 110.0, math.pi / 2])
    d = a0.planner.plan(a0.filter.belief, pose, 0, "individual", [], np.random.default_rng(0))
    plan = Plan(step=0, agent=0, round=0, controls=d.controls, poses=d.poses,
                corners=d.corners, individual_cost=d.individual_cost,
                sensor=sensor_spec(sc, 0))
    (view, _), = a1.planner.teammate_views([plan], 0)
    assert isinstance(view.sensor, BearingSensor)
    assert a1.spec.kind == "range" and a1.spec.altitude == 150.0
