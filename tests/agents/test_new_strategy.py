"""A new strategy is one file and one registration: the example of docs/STRATEGIES.md, taken
from the page as it is, registered and run in a team; the core and the runtime are not
touched. Also: the registry is the one list the scenario and the command line read (the
registry's own unit tests: test_registry.py)."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest
from small_scenarios import small_overrides

from agents.strategies import registry
from analysis.launch.api import run_team
from analysis.launch.cli import build_parser
from world import catalogue
from world.scenario import ConfigError, Scenario, with_overrides

DOC = Path(__file__).resolve().parents[2] / "docs" / "STRATEGIES.md"
# the small scenario with 2 sampled histories, no predicted costs, the UAVs starting at one
# point (the default spacing)
LEADER = small_overrides({"planner.samples": 2, "run.predictions": False},
                         defaults=("team.spacing", "planner.prediction_samples"))


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.fixture
def leader(monkeypatch, tmp_path):
    """The page's strategy file written as a module of its own, and the page's register
    line run (a private copy of the registry, restored afterwards)."""
    source, line = _blocks()[:2]
    path = tmp_path / "leader_strategy.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("leader_strategy", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "leader_strategy", module)
    spec.loader.exec_module(module)
    monkeypatch.setattr(catalogue, "_STRATEGIES", dict(catalogue._STRATEGIES))
    monkeypatch.setattr(registry, "_CLASSES", dict(registry._CLASSES))
    exec(line.replace("agents.strategies.leader:", "leader_strategy:"),
         {"register": registry.register})
    return module.LeaderFollower


def test_the_page_shows_a_file_and_its_registration():
    """The page's first block is a strategy class, its second one register(...) line."""
    source, line = _blocks()[:2]
    assert "class LeaderFollower(CooperationStrategy)" in source
    assert line.strip().startswith('register("leader", "agents.strategies.leader:LeaderFollower"')


def test_a_registered_strategy_runs_a_team(leader):
    """Four agents under the page's strategy: the leader plans in round 0 against nothing,
    every follower in round 1 against the leader's plan of the step; only the leader's
    plans travel (one to each follower per step, besides the likelihoods)."""
    sc = with_overrides(Scenario(), {**LEADER, "team.agents": 4, "team.strategy": "leader"})
    assert sc.team.coupling == "bound"                      # the strategy's default
    run = run_team(sc)
    m, steps = 4, sc.run.steps
    assert run.summary["steps"] == steps and run.summary["strategy"] == "leader"
    for rec in run.records:
        rounds = {a["agent"]: a["rounds"] for a in rec["agents"]}
        assert rounds == {0: 1, 1: 1, 2: 1, 3: 1}
    assert run.summary["messages_delivered"] == steps * (m * (m - 1) + (m - 1))


def test_a_registered_strategy_is_validated_and_offered(leader):
    """The scenario refuses a coupling the strategy does not accept; the command line
    offers the strategy; make_strategy builds it."""
    with pytest.raises(ConfigError, match=r"team.coupling = 'individual'.*'leader'"):
        with_overrides(Scenario(), {"team.strategy": "leader", "team.coupling": "individual"})
    s = registry.make_strategy("leader", "joint")
    assert isinstance(s, leader) and s.coupling == "joint"
    args = build_parser().parse_args(["sim", "--strategy", "leader"])
    assert args.strategy == "leader"


def test_registry_is_the_one_list():
    """Scenario choices, CLI choices and make_strategy agree with the registry."""
    names = registry.strategy_names()
    assert names == ("independent", "greedy", "full", "adaptive", "pursuit", "lawnmower", "rsp",
                     "dec_mcts")
    for name in names:
        s = registry.make_strategy(name)
        assert s.name == name and s.coupling == registry.entry(name).default_coupling
        sc = with_overrides(Scenario(), {"team.strategy": name})   # its default coupling
        assert (sc.team.strategy, sc.team.coupling) == (name, s.coupling)
    with pytest.raises(ConfigError, match=r"team.strategy = 'anarchy'.*'lawnmower'"):
        with_overrides(Scenario(), {"team.strategy": "anarchy"})
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "--strategy", "anarchy"])


def test_a_registered_strategy_in_a_study_in_this_process(leader, tmp_path):
    """``run_study(..., workers=1)`` runs in this process, so a strategy registered at run
    time (a notebook's) is a level of a study like any other."""
    from analysis.launch.api import run_study

    body = "\n".join(f'"{k}" = {json.dumps(v)}' for k, v in LEADER.items())   # TOML values
    (tmp_path / "leader.toml").write_text(
        '[study]\nname = "leader"\nseeds = 1\ntransport = "memory"\n\n[base]\n' + body
        + '\n"team.agents" = 3\n\n[factors]\n"team.strategy" = ["greedy", "leader"]\n')
    study = run_study(tmp_path / "leader.toml", out=tmp_path / "out", workers=1)
    runs = study.runs
    rows = runs.to_dict("records") if hasattr(runs, "to_dict") else runs
    assert sorted(r["team.strategy"] for r in rows) == ["greedy", "leader"]
    assert all(r["status"] == "ok" for r in rows)
