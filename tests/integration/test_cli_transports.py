"""Tests of `searchtrack run` / `searchtrack sim` (analysis/launch/cli.py) over the in-memory
transport: one code path, so `sim`, `run --transport memory` and run_team write the same
log, and the command-line link options reach the run."""

from __future__ import annotations

import json

import pytest
from small_scenarios import small_scenario

from analysis.launch.cli import main
from analysis.launch.run import run_team
from world.scenario import dump_scenario, load_scenario

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "scenario.toml"
    # links that delay and lose messages, for the command line's link options to replace
    sc = small_scenario({"comms.latency": 1.5, "comms.loss": 0.2, "seed": 3})
    path.write_text(dump_scenario(sc))
    return path


@pytest.mark.parametrize("argv", [["sim"], ["run", "--transport", "memory"]],
                         ids=["sim", "run-memory"])
def test_cli_memory_runs_match_run_team(tmp_path, scenario_file, argv, capsys):
    """`sim` and `run --transport memory` exit 0 and write the steps.jsonl of run_team of the
    same scenario, with a summary saying transport = memory."""
    out = tmp_path / "cli"
    assert main([*argv, "--scenario", str(scenario_file), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    sc = load_scenario(scenario_file)
    run_team(sc, tmp_path / "ref")
    assert (out / "steps.jsonl").read_bytes() == (tmp_path / "ref" / "steps.jsonl").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transport"] == "memory" and summary["steps"] == sc.run.steps
    assert load_scenario(out / "config.toml") == sc


def test_cli_link_options_override_the_scenario(tmp_path, scenario_file):
    """--latency and --loss on the command line replace the scenario's comms values in the
    run's resolved config.toml and in its log."""
    out = tmp_path / "cli"
    assert main(["sim", "--scenario", str(scenario_file), "--latency", "0.2", "--loss", "0.0",
                 "--out", str(out)]) == 0
    sc = load_scenario(out / "config.toml")
    assert sc.comms.latency == 0.2 and sc.comms.loss == 0.0
    recs = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    assert all(a["fused"] == [0, 1] and a["comms"]["lost"] == 0
               for r in recs for a in r["agents"])
