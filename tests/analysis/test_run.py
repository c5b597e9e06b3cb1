"""Tests of the in-process team run (analysis/launch/run.py): the run directory it writes, its
reproducibility from the seed, and every strategy x coupling combination running end to end."""

from __future__ import annotations

import json
import math

import pytest
from small_scenarios import small_scenario

from analysis.launch.run import run_team
from world.scenario import ConfigError, Scenario, load_scenario

TIMING = ("plan_s", "predict_s")


def _scenario(**overrides) -> Scenario:
    """The small scenario for three steps, 2 sampled histories, at most 2 rounds; the UAVs
    start at one point (the default spacing)."""
    return small_scenario({"run.steps": 3, "planner.samples": 2, "planner.max_rounds": 2,
                           **overrides},
                          defaults=("team.spacing", "planner.prediction_samples"))


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _without_timing(path) -> list[str]:
    """The lines of steps.jsonl re-serialised without the wall-time fields."""
    out = []
    for rec in _records(path):
        for agent in rec["agents"]:
            for key in TIMING:
                agent.pop(key, None)
        out.append(json.dumps(rec))
    return out


def test_run_team_writes_the_run_directory(tmp_path):
    """run_team writes config.toml (round-trips), steps.jsonl (one record per step),
    summary.json and run.png."""
    sc = _scenario(**{"run.steps": 4})
    summary = run_team(sc, tmp_path)
    assert 0 <= summary["startup_s"] < summary["wall_s"]
    assert 0 < summary["loop_s"] < summary["wall_s"]
    assert load_scenario(tmp_path / "config.toml") == sc
    records = _records(tmp_path / "steps.jsonl")
    assert len(records) == sc.run.steps
    m, t_steps = sc.team.agents, sc.planner.horizon + 1
    umax = sc.uav.max_turn_rate
    for k, rec in enumerate(records):
        assert rec["step"] == k
        assert len(rec["target"]) == 2
        assert len(rec["poses"]) == m and all(len(p) == 3 for p in rec["poses"])
        assert len(rec["agents"]) == m
        for j, agent in enumerate(rec["agents"]):
            assert agent["agent"] == j and agent["step"] == k
            assert math.isfinite(agent["entropy"])
            assert len(agent["mean"]) == 2
            assert len(agent["cov"]) == 2 and all(len(r) == 2 for r in agent["cov"])
            assert abs(agent["control"]) <= umax + 1e-12
            assert len(agent["plan"]) == t_steps
            assert agent["control"] == agent["plan"][0]
            assert set(agent["predicted"]) >= {"individual", "bound", "joint"}
    assert records[0]["poses"][0][1] == pytest.approx(sc.grid.y0 + sc.team.start_y)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["steps"] == sc.run.steps == summary["steps"]
    assert saved["strategy"] == sc.team.strategy and saved["seed"] == sc.seed
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_reproduces_steps(tmp_path):
    """Two runs of one scenario write identical steps.jsonl apart from the timing fields."""
    sc = _scenario(**{"team.strategy": "full", "team.coupling": "bound"})
    run_team(sc, tmp_path / "a")
    run_team(sc, tmp_path / "b")
    a, b = (_without_timing(tmp_path / d / "steps.jsonl") for d in ("a", "b"))
    assert len(a) == sc.run.steps
    assert a == b


def test_different_seed_changes_steps(tmp_path):
    """Another seed gives a different run."""
    run_team(_scenario(seed=0), tmp_path / "a")
    run_team(_scenario(seed=1), tmp_path / "b")
    a, b = (_without_timing(tmp_path / d / "steps.jsonl") for d in ("a", "b"))
    assert len(a) == len(b)
    assert a != b


@pytest.mark.parametrize("coupling", ["individual", "bound", "joint"])
@pytest.mark.parametrize("strategy", ["independent", "greedy", "full"])
def test_every_strategy_and_coupling_runs(tmp_path, strategy, coupling):
    """Each strategy with each coupling it accepts completes a short run with sane records;
    a coupling it does not accept (independent agents plan against nobody; cooperating ones
    account for each other) is refused on load, naming both."""
    overrides = {"team.strategy": strategy, "team.coupling": coupling}
    if (strategy == "independent") != (coupling == "individual"):
        with pytest.raises(ConfigError, match=f"team.coupling = '{coupling}'.*{strategy}"):
            _scenario(**overrides)
        return
    sc = _scenario(**overrides)
    summary = run_team(sc, tmp_path)
    records = _records(tmp_path / "steps.jsonl")
    assert summary["steps"] == len(records) == sc.run.steps
    assert summary["strategy"] == strategy and summary["coupling"] == coupling
    # the headline figures are the log's: the rms distance of the agents' means to the
    # target, under the area's diagonal (both lie in it); the mean entropy, under the
    # uniform belief's log(area) (every step fuses at least the agent's own observation)
    err = [math.dist(a["mean"], r["target"]) for r in records for a in r["agents"]]
    assert summary["rmse"] == pytest.approx(math.sqrt(sum(e * e for e in err) / len(err)))
    assert summary["rmse"] < math.hypot(sc.grid.width, sc.grid.height)
    entropy = [sum(a["entropy"] for a in r["agents"]) / len(r["agents"]) for r in records]
    assert summary["mean_entropy"] == pytest.approx(sum(entropy) / len(entropy))
    assert summary["mean_entropy"] < math.log(sc.grid.width * sc.grid.height)
    likelihoods = sc.run.steps * sc.team.agents * (sc.team.agents - 1)
    if strategy == "independent":
        assert summary["messages_delivered"] == likelihoods                 # no plans on the bus
    else:
        assert summary["messages_delivered"] > likelihoods
    for rec in records:
        for agent in rec["agents"]:
            assert agent["rounds"] >= 1
            assert agent["evaluations"] <= agent["rounds"] * sc.planner.budget
            assert sorted(agent["fused"]) == list(range(sc.team.agents))
