"""Greedy by rounds of the interaction graph's colours (agents.strategies.greedy).

The equivalence the design rests on: where agents of one round cannot interact, planning
them in the same round gives, byte for byte, the decisions of sequential greedy in the order
the colouring implies (colour, then index), each agent planning against its neighbours'
plans. Both run as real teams (the agent runtime over the in-memory transport).
"""

from __future__ import annotations

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.interaction import colour_greedy
from agents.strategies import registry
from agents.strategies.greedy import GreedySequential
from analysis.launch.api import run_team
from world import catalogue


class ColourOrder(GreedySequential):
    """Sequential greedy in the colouring's order: one agent a round, ranked by (colour,
    index); the same neighbours, so the same recipients."""

    name = "colour_order"

    def assign(self, adj, step, seed):
        colours = colour_greedy(adj)
        order = np.lexsort((np.arange(len(colours)), colours))
        rank = np.empty(len(colours), dtype=np.int64)
        rank[order] = np.arange(len(colours))
        return rank


@pytest.fixture
def colour_order(monkeypatch):
    monkeypatch.setattr(catalogue, "_STRATEGIES", dict(catalogue._STRATEGIES))
    monkeypatch.setattr(registry, "_CLASSES", dict(registry._CLASSES))
    registry.register("colour_order", ColourOrder, ("bound", "joint"))
    return ColourOrder


# six UAVs 150 m apart on a line: the horizon's squares (half-side 60 m + the footprint's
# reach of 113 m at step 0) join agents up to 346 m apart, so each one interacts with the
# two on either side and the colouring is 0 1 2 0 1 2
LINE = {"grid.width": 1200.0, "grid.height": 600.0, "team.agents": 6, "team.spacing": 150.0,
        "run.steps": 5, "target.start_x": 600.0, "target.start_y": 300.0,
        "run.predictions": False}


def test_coloured_rounds_equal_sequential_greedy_in_the_colour_order(colour_order):
    coloured = run_team(small_scenario(LINE))
    sequential = run_team(small_scenario({**LINE, "team.strategy": "colour_order"}))
    assert coloured.records[0]["plan_rounds"] == 3          # colours 0 1 2 0 1 2
    assert sequential.records[0]["plan_rounds"] == 6        # one agent a round
    for a, b in zip(coloured.records, sequential.records, strict=True):
        assert a["controls"] == b["controls"]
        for ra, rb in zip(a["agents"], b["agents"], strict=True):
            assert ra["plan"] == rb["plan"] and ra["objective"] == rb["objective"]
    # the same plans go to the same neighbours
    assert coloured.summary["messages_delivered"] == sequential.summary["messages_delivered"]


def test_a_close_team_plans_in_index_order_and_a_spread_one_in_one_round():
    """Three UAVs 80 m apart all interact (3 rounds, the paper's greedy); 600 m apart none
    do (1 round), and no plan is sent."""
    close = run_team(small_scenario({"team.agents": 3, "run.steps": 3}))
    assert [r["plan_rounds"] for r in close.records] == [3, 3, 3]
    spread = run_team(small_scenario({"team.agents": 3, "team.spacing": 600.0,
                                      "grid.width": 1500.0, "target.start_x": 750.0,
                                      "run.steps": 3}))
    assert [r["plan_rounds"] for r in spread.records] == [1, 1, 1]
    m, steps = 3, 3
    # only the likelihoods travel: M (M - 1) a step
    assert spread.summary["messages_delivered"] == steps * m * (m - 1)


def test_rsp_plans_its_partitions_in_turn_and_never_more_rounds():
    """RSP with n_d = 2: at most 2 rounds a step, one round a partition; every agent plans
    once a step."""
    run = run_team(small_scenario({"team.agents": 4, "team.strategy": "rsp",
                                   "planner.partitions": 2, "run.steps": 4}))
    assert run.summary["strategy"] == "rsp"
    from agents.strategies.rsp import partitions
    for rec in run.records:
        occupied = len(set(partitions(run.summary["seed"], rec["step"], 4, 2).tolist()))
        assert rec["plan_rounds"] == occupied          # an empty partition takes no round
        assert [a["rounds"] for a in rec["agents"]] == [1, 1, 1, 1]
