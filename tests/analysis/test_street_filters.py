"""analysis/street_filters.py: the replayed observations are the run's, the true-model
particle filter locks on, and the agents' street filter is reproduced exactly."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from analysis.launch.api import run_team
from analysis.replay import ReplayMismatch
from analysis.street_filters import (
    FILTERS,
    METRICS,
    PHASES,
    compare_filters,
    compare_seed,
    format_table,
    hpd_region,
    replay_observations,
    score_filters,
)
from world.scenario import load_scenario, with_overrides

SMALL = {"grid.width": 300.0, "grid.height": 300.0, "target.street_spacing": 100.0,
         "run.steps": 25, "planner.budget": 6, "planner.samples": 4, "team.start_y": 60.0,
         "team.spacing": 80.0, "target.start": "fixed", "target.start_x": 150.0,
         "target.start_y": 150.0, "target.prior": "lkp", "target.prior_x": 150.0,
         "target.prior_y": 150.0, "target.prior_std": 40.0, "run.predictions": False}


def small(**extra):
    return with_overrides(load_scenario("scenarios/streets.toml"), {**SMALL, **extra})


@pytest.fixture(scope="module")
def run_small():
    sc = small()
    return sc, run_team(sc)


def test_replay_reproduces_the_logged_truth_and_detections(run_small):
    """The world re-simulated with the logged controls has the logged target and poses at
    every step, and its detections are the ones the agents fused."""
    sc, run = run_small
    obs = replay_observations(sc, run.records)
    assert obs.z.shape == (25, sc.team.agents)
    np.testing.assert_array_equal(obs.truth, [r["target"] for r in run.records])
    np.testing.assert_array_equal(obs.poses, [r["poses"] for r in run.records])
    for k, r in enumerate(run.records):
        for a in r["agents"]:
            assert a["detected"] == [j for j in a["fused"] if not math.isnan(obs.z[k, j])]
    assert obs.first_detection is not None       # this scenario finds the target early
    assert obs.first_detection == min(r["step"] for r in run.records
                                      if any(a["detected"] for a in r["agents"]))


def test_replay_catches_a_misaligned_log(run_small):
    """Controls shifted by one step give other UAV poses: the replay refuses."""
    sc, run = run_small
    recs = copy.deepcopy(run.records)
    for k in range(len(recs) - 1):
        recs[k]["controls"] = run.records[k + 1]["controls"]
    with pytest.raises(ReplayMismatch, match="step"):
        replay_observations(sc, recs)


def test_streets_filter_is_the_agents_belief(run_small):
    """The "streets" grid filter fed the replayed observations has, at every step, the
    posterior entropy each agent logged: the same belief, so the steps are aligned."""
    sc, run = run_small
    scores = score_filters(sc, replay_observations(sc, run.records), particles=300)
    logged = np.array([[a["entropy"] for a in r["agents"]] for r in run.records])
    np.testing.assert_allclose(logged, np.repeat(scores["streets"]["entropy"][:, None],
                                                 sc.team.agents, axis=1), rtol=0, atol=1e-9)
    # the free walk is a different filter: it must not match
    assert np.max(np.abs(scores["random_walk"]["entropy"] - logged[:, 0])) > 0.1


def test_particle_filter_locks_on_with_no_misses():
    """With P_miss = 0 a detection pins the particles down: small error at the detecting
    steps, and the truth inside the 95 % region there."""
    sc = small(**{"sensor.p_miss": 0.0})
    run = run_team(sc)
    obs = replay_observations(sc, run.records)
    scores = score_filters(sc, obs, particles=2000)
    hit = np.flatnonzero(~np.all(np.isnan(obs.z), axis=1))
    assert len(hit) >= 2
    err = scores["truth_model"]["error_m"][hit]
    assert np.median(err) < 5.0 and err.max() < 15.0
    assert scores["truth_model"]["coverage"][hit].mean() >= 0.9
    assert scores["particles"]["collapses"] == 0


def test_hpd_region_counts_cells_and_ties():
    """The smallest set holding 95 %: the truth in or out; a tie shared by fraction."""
    p = np.array([0.5, 0.3, 0.15, 0.05, 0.0])
    assert hpd_region(p, 0) == (1.0, 3)
    assert hpd_region(p, 3) == (0.0, 3)
    assert hpd_region(p, 4) == (0.0, 3)
    flat = np.full(100, 0.01)                 # 95 of 100 equal cells: a tied truth is 95 % in
    cov, cells = hpd_region(flat, 7)
    assert cells == 95 and cov == pytest.approx(0.95)


def _finite_numbers(obj):
    if isinstance(obj, dict):
        return all(_finite_numbers(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite_numbers(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return obj is None or isinstance(obj, int | str | bool)


@pytest.mark.slow
def test_result_has_the_documented_keys_and_is_deterministic():
    """compare_filters' dict: settings, per-seed values, aggregates and paired differences
    for every filter, phase and metric, finite and JSON-serialisable; the same seed gives
    the same figures."""
    sc = small()
    res = compare_filters(sc, seeds=[0, 1], particles=500, steps=25)
    assert set(res) >= {"settings", "per_seed", "aggregate", "differences", "particles",
                        "wall_s", "team_s", "filters_s", "detected_seeds"}
    json.dumps(res, allow_nan=False)
    assert _finite_numbers(res)
    assert [r["seed"] for r in res["per_seed"]] == [0, 1]
    for name in FILTERS:
        for ph in PHASES:
            for m in METRICS:
                assert {"n", "mean", "lo", "hi", "half"} <= set(res["aggregate"][name][ph][m])
    agg = res["aggregate"]["truth_model"]["tracking"]
    assert agg["rms_error_m"]["n"] == 2 and agg["rms_error_m"]["mean"] >= 0.0
    assert 0.0 <= agg["coverage"]["mean"] <= 1.0
    for key in ("streets - truth_model", "random_walk - truth_model"):
        d = res["differences"][key]["tracking"]["rms_error_m"]
        a = [r["filters"][key.split(" ")[0]]["tracking"]["rms_error_m"]
             - r["filters"]["truth_model"]["tracking"]["rms_error_m"] for r in res["per_seed"]]
        assert d["per_seed"] == pytest.approx(a)
        assert d["lo"] <= d["mean"] <= d["hi"]
    text = format_table(res)
    assert all(name in text for name in FILTERS) and "tracking" in text

    again = compare_seed(sc, 1, particles=500, steps=25)
    first = res["per_seed"][1]
    for key in ("team_s", "filters_s"):
        again.pop(key)
        first = {k: v for k, v in first.items() if k != key}
    assert again == first
