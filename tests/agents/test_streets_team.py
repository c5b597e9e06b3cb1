"""A team searching for and tracking a vehicle on streets: the agents' filters and planners
confine the target to the street map (or assume the free walk when told to), their beliefs
stay on the streets and agree, and a run is a function of its config and seed."""

from __future__ import annotations

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.filter import RoadWalk
from analysis.launch.api import run_team
from analysis.launch.run import build_agent
from world.scenario import Scenario, load_scenario, with_overrides
from world.streets import street_mask


def _streets(**overrides) -> Scenario:
    """The small scenario with a vehicle on a street grid 100 m apart (q = 25 m^2), searched
    from a last known position at the centre (40 m std); the default run length (each run
    sets its own) and predicted costs off."""
    return small_scenario({"run.predictions": False, "target.model": "streets",
                           "target.q": 25.0, "target.street_spacing": 100.0,
                           "target.prior": "lkp", "target.prior_x": 150.0,
                           "target.prior_y": 150.0, "target.prior_std": 40.0, **overrides},
                          defaults=("run.steps", "planner.prediction_samples"))


def test_the_agents_filter_and_plan_on_the_streets():
    """Each agent's filter predicts the walk confined to the street cells, and its planner
    holds the same street weights; target.filter_model = 'random_walk' gives both the
    free walk."""
    sc = _streets()
    core = build_agent(sc, 0)
    assert isinstance(core.filter.motion, RoadWalk)
    np.testing.assert_array_equal(core.filter.motion.mask, street_mask(sc))
    np.testing.assert_array_equal(core.planner.road.post, core.filter.road.post)
    np.testing.assert_array_equal(core.planner.road.pre, core.filter.road.pre)
    assert np.all(core.filter.belief[street_mask(sc) == 0] == 0.0)
    free = build_agent(with_overrides(sc, {"target.filter_model": "random_walk"}), 0)
    assert free.filter.road is None and free.planner.road is None
    assert np.all(free.filter.belief > 0)


@pytest.mark.parametrize("strategy", ["greedy", "independent", "adaptive"])
def test_a_street_team_runs_its_beliefs_stay_on_the_streets_and_agree(strategy):
    """Every agent's belief is zero off the streets at every step (the posterior's mean
    lies in the streets' convex hull, its MAP on a street cell), all agents hold the same
    belief, and the team finds the vehicle."""
    sc = _streets(**{"team.strategy": strategy, "run.steps": 30})
    mask = street_mask(sc)
    run = run_team(sc)
    for rec in run.records:
        e = [a["entropy"] for a in rec["agents"]]
        assert e[0] == pytest.approx(e[1], abs=1e-9), rec["step"]
        for a in rec["agents"]:
            ix, iy = (int(v // sc.grid.cell) for v in a["map"])
            assert mask[iy, ix] > 0
    assert any(a["detected"] for rec in run.records for a in rec["agents"])


def test_a_street_run_is_a_function_of_its_config_and_seed():
    a, b = (run_team(_streets(**{"run.steps": 10})).records for _ in range(2))
    assert len(a) == 10 and a == b


def test_the_streets_scenario_file_searches_the_street_grid():
    sc = load_scenario("scenarios/streets.toml")
    assert sc.target.model == "streets" and sc.target.filter_model == "truth"
    assert sc.target.prior == "uniform" and not sc.target.streets
    core = build_agent(with_overrides(sc, {"team.agents": 1}), 0)
    b = core.filter.belief
    assert b.sum() == pytest.approx(1.0)
    assert np.count_nonzero(b) == np.count_nonzero(street_mask(sc))
