"""Dec-MCTS (agents.strategies.dec_mcts): its distribution update against the closed form,
one agent = MCTS, K = 1 and one round = full cooperation's one round, and what it sends."""

from __future__ import annotations

import json

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.strategies.dec_mcts import MIN_PROB, update_distribution
from analysis.launch.api import run_team

MCTS_TEAM = {"planner.optimiser": "mcts", "planner.budget": 16, "run.steps": 5,
             "run.predictions": False}


def test_the_update_converges_to_the_boltzmann_distribution():
    """The fixed point of Eq. D3 is q ∝ exp(-f / beta), from any start."""
    f = np.array([1.00, 1.02, 1.05, 1.20])
    beta = 0.03
    boltzmann = np.exp(-f / beta) / np.exp(-f / beta).sum()
    for q0 in (np.full(4, 0.25), np.array([0.1, 0.2, 0.3, 0.4])):
        q = update_distribution(q0, f, beta, alpha=0.1, updates=2000)
        np.testing.assert_allclose(q, boltzmann, rtol=1e-6, atol=1e-9)
        assert q.sum() == pytest.approx(1.0)


def test_one_step_of_the_update_by_hand():
    q0, f, beta, alpha = np.array([0.5, 0.5]), np.array([0.0, 0.1]), 0.1, 0.2
    # E_q f = 0.05, H = ln 2, ln q = -ln 2: q0 - alpha q0 (f - 0.05) / beta
    expect = q0 - alpha * q0 * (f - 0.05) / beta
    np.testing.assert_allclose(update_distribution(q0, f, beta, alpha, 1), expect / expect.sum())


def _plans(run):
    return [[(a["plan"], a["objective"]) for a in line["agents"]] for line in run.records]


def test_one_agent_dec_mcts_is_mcts():
    """Alone, with one round, Dec-MCTS grows one tree on the agent's own cost and flies its
    best sequence: the MCTS optimiser's decisions."""
    solo = {**MCTS_TEAM, "team.agents": 1, "planner.max_rounds": 1}
    dec = run_team(small_scenario({**solo, "team.strategy": "dec_mcts"}))
    mcts = run_team(small_scenario({**solo, "team.strategy": "independent"}))
    assert _plans(dec) == _plans(mcts)


def test_k1_one_round_equals_full_cooperation_of_one_round():
    """K = 1 and one round: every agent best-responds to the others' plans of the step before,
    as full cooperation does in its one round (module docstring of the strategy)."""
    team = {**MCTS_TEAM, "team.agents": 3, "planner.max_rounds": 1, "planner.dec_top_k": 1}
    dec = run_team(small_scenario({**team, "team.strategy": "dec_mcts"}))
    full = run_team(small_scenario({**team, "team.strategy": "full"}))
    assert _plans(dec) == _plans(full)
    assert all(a["intent_probs"] == [1.0] for line in dec.records for a in line["agents"])


def test_agents_send_intents_each_round(tmp_path):
    sc = small_scenario({**MCTS_TEAM, "team.agents": 3, "team.strategy": "dec_mcts",
                         "planner.max_rounds": 3, "planner.budget": 24})
    run = run_team(sc, tmp_path / "a")
    again = run_team(sc, tmp_path / "b")
    assert (tmp_path / "a" / "steps.jsonl").read_bytes() == \
        (tmp_path / "b" / "steps.jsonl").read_bytes()
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    # 3 agents x 2 teammates x 3 rounds a step
    assert summary["delivered_by_kind"]["intent"] == 3 * 2 * 3 * 5
    assert "plan" not in summary["delivered_by_kind"]
    for line in run.records:
        assert line["plan_rounds"] == 3
        for a in line["agents"]:
            assert a["rounds"] == 3 and a["evaluations"] <= 24
            probs = a["intent_probs"]
            assert 1 <= len(probs) <= 3 and sum(probs) == pytest.approx(1.0, abs=1e-5)
            assert probs == sorted(probs, reverse=True)
            assert all(v >= MIN_PROB for v in probs[1:])      # the rest are not sent
    assert len(again.records) == 5


def test_lossy_links_do_not_stop_dec_mcts():
    sc = small_scenario({**MCTS_TEAM, "team.agents": 3, "team.strategy": "dec_mcts",
                         "comms.loss": 0.5, "comms.latency": 0.2, "seed": 3})
    run = run_team(sc)
    assert len(run.records) == 5
    assert run.summary["messages_dropped"] > 0
