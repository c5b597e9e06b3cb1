"""Tests of the distributed runtime (analysis/launch/orchestrator.py,
analysis/launch/processes.py): a world process and one process per agent over Zenoh on
loopback, against the in-process team over the in-memory transport (analysis/launch/run.py).
Same scenario, same bytes: identical steps.jsonl; every run directory complete; no process
left behind."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from small_scenarios import small_scenario

from analysis.launch.orchestrator import run_distributed
from analysis.launch.run import run_team
from world.scenario import Scenario, load_scenario

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

# every link limit at once: latency, jitter, a bandwidth queue, loss, and a range about the
# UAVs' distance (some messages in range, some not)
LOSSY = {"comms.latency": 1.5, "comms.loss": 0.2, "comms.jitter": 0.3,
         "comms.bandwidth": 3000.0, "comms.comm_range": 78.0, "seed": 3}
RUN_TIMEOUT = 40.0    # wall-clock cap of one small run [s]; a healthy one takes a few seconds
SUMMARY_KEYS = {"steps", "agents", "strategy", "coupling", "transport", "agent_pids", "wall_s",
                "sim_s", "startup_s", "loop_s", "mean_entropy", "final_entropy", "rmse",
                "bytes_sent", "messages_dropped"}


def _logs(out: Path) -> str:
    """Every child log of a run directory, for failure messages."""
    parts = []
    for f in sorted((out / "logs").glob("*.log")) if (out / "logs").exists() else []:
        parts.append(f"--- {f.name}\n{f.read_text()[-2000:]}")
    return "\n".join(parts)


def _distributed(sc: Scenario, out: Path, plot: bool = False
                 ) -> tuple[int, dict | None, list[str]]:
    """A run over Zenoh (run.png only with ``plot``: about 1.3 s of CPU)."""
    printed: list[str] = []
    code, summary = run_distributed(sc, out, timeout=RUN_TIMEOUT, printer=printed.append,
                                    plot=plot)
    return code, summary, printed


STRATEGIES = ["independent", "greedy", "full", "adaptive"]


def _strategy_scenario(strategy: str) -> Scenario:
    extra = {"planner.max_rounds": 3} if strategy == "full" else {}
    return small_scenario({**LOSSY, "team.strategy": strategy, **extra})


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs of the lossy scenario, made on first use and shared by the tests of this module:
    ``runs(name)`` for a strategy name (one Zenoh run and one memory run of it) or
    ``"greedy-again"`` (a second Zenoh run of the greedy one)."""
    base = tmp_path_factory.mktemp("runs")
    cache: dict[str, dict] = {}

    def get(name: str) -> dict:
        if name not in cache:
            strategy = name.removesuffix("-again")
            sc = _strategy_scenario(strategy)
            out = base / name
            code, summary, printed = _distributed(sc, out / "zenoh", plot=True)
            memory = None if name.endswith("-again") else run_team(sc, out / "memory")
            cache[name] = {"scenario": sc, "out": out, "code": code, "summary": summary,
                           "printed": printed, "memory": memory}
        return cache[name]

    return get


def _ok(run: dict) -> None:
    zen = run["out"] / "zenoh"
    assert run["code"] == 0, "\n".join(run["printed"]) + "\n" + _logs(zen)


@pytest.mark.parametrize("strategy", STRATEGIES, ids=STRATEGIES)
def test_zenoh_run_gives_the_memory_run_byte_for_byte(runs, strategy):
    """A Zenoh run of a scenario with link limits (latency 1.5 s, loss 0.2, jitter, bandwidth,
    range) writes exactly the steps.jsonl of the in-process run over memory."""
    run = runs(strategy)
    _ok(run)
    assert run["memory"]["messages_dropped"] > 0          # the links really dropped some
    assert run["summary"]["messages_dropped"] == run["memory"]["messages_dropped"]
    mem = (run["out"] / "memory" / "steps.jsonl").read_bytes()
    assert mem and (run["out"] / "zenoh" / "steps.jsonl").read_bytes() == mem


def test_two_zenoh_runs_are_byte_identical(runs):
    """Two Zenoh runs of the same scenario (fresh run ids, ports and processes) write
    byte-identical steps.jsonl."""
    first, again = runs("greedy"), runs("greedy-again")
    _ok(first)
    _ok(again)
    a = (first["out"] / "zenoh" / "steps.jsonl").read_bytes()
    b = (again["out"] / "zenoh" / "steps.jsonl").read_bytes()
    assert a and a == b


@pytest.mark.parametrize("strategy", STRATEGIES, ids=STRATEGIES)
def test_distributed_run_writes_a_complete_run_directory(runs, strategy):
    """A short Zenoh run of each strategy exits 0 and writes config.toml, steps.jsonl,
    timings.jsonl (one line per step), summary.json (with the headline keys) and run.png."""
    run = runs(strategy)
    _ok(run)
    sc, out, summary = run["scenario"], run["out"] / "zenoh", run["summary"]
    for name in ("config.toml", "steps.jsonl", "timings.jsonl", "summary.json", "run.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert load_scenario(out / "config.toml") == sc
    assert json.loads((out / "summary.json").read_text()) == summary
    assert SUMMARY_KEYS <= set(summary)
    assert summary["steps"] == sc.run.steps and summary["agents"] == sc.team.agents
    assert summary["strategy"] == strategy and summary["coupling"] == sc.team.coupling
    assert summary["transport"] == "zenoh"
    assert summary["sim_s"] == sc.run.steps * sc.world.dt
    # wall time = start-up (processes, sessions, hellos) + the steps + teardown
    assert 0 < summary["startup_s"] < summary["wall_s"]
    assert 0 < summary["loop_s"] < summary["wall_s"] - summary["startup_s"]
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    assert [r["step"] for r in steps] == list(range(sc.run.steps))
    timings = [json.loads(x) for x in (out / "timings.jsonl").read_text().splitlines()]
    assert [r["step"] for r in timings] == list(range(sc.run.steps))
    assert all(len(r["agents"]) == sc.team.agents for r in timings)


@pytest.mark.parametrize("strategy", STRATEGIES, ids=STRATEGIES)
def test_distributed_run_uses_separate_processes_and_leaves_none(runs, strategy, processes):
    """The summary's agent pids are distinct and not this process; after the run none of
    them, and no process naming the run directory, is left."""
    run = runs(strategy)
    _ok(run)
    pids = run["summary"]["agent_pids"]
    assert len(pids) == run["scenario"].team.agents and len(set(pids)) == len(pids)
    assert os.getpid() not in pids
    assert not any(processes.alive(p) for p in pids)
    assert processes.mentioning(str(run["out"])) == {}


@pytest.mark.parametrize("strategy", ["greedy", "lawnmower"])
def test_zenoh_run_ended_after_the_detection_equals_memory(tmp_path, strategy):
    """run.stop_after_detection over Zenoh: the world ends the run two steps after the first
    detection, every process exits 0 and none is left, and the log is the in-memory run's."""
    import psutil

    sc = small_scenario({"team.strategy": strategy, "run.steps": 60,
                         "run.stop_after_detection": 2, "target.start_y": 140.0})
    code, summary, printed = _distributed(sc, tmp_path / "zenoh")
    assert code == 0, "\n".join(printed) + "\n" + _logs(tmp_path / "zenoh")
    memory = run_team(sc, tmp_path / "memory")
    assert summary["first_detection_step"] is not None
    assert summary["steps"] == summary["first_detection_step"] + 3 == memory["steps"]
    assert ((tmp_path / "zenoh" / "steps.jsonl").read_bytes()
            == (tmp_path / "memory" / "steps.jsonl").read_bytes())
    assert not [p for p in summary["agent_pids"] if psutil.pid_exists(p)
                and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]


def test_a_mixed_team_over_zenoh_gives_the_memory_run(tmp_path):
    """A team of a bearing camera and a range sensor on a faster, higher UAV
    ([[team.members]]), greedy with the footprint bound, over lossy links: the agent
    processes write exactly the in-process run's steps.jsonl."""
    sc = small_scenario({**LOSSY, "team.members": [
        {"kind": "bearing"}, {"kind": "range", "sigma": 4.0, "altitude": 150.0, "speed": 25.0}]})
    code, _, printed = _distributed(sc, tmp_path / "zenoh")
    assert code == 0, "\n".join(printed) + "\n" + _logs(tmp_path / "zenoh")
    run_team(sc, tmp_path / "memory")
    mem = (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert mem and (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == mem


def test_a_vehicle_on_streets_over_zenoh_gives_the_memory_run(tmp_path):
    """A target driving a street map (target.model = 'streets', two crossing streets given
    as [[target.streets]]), the agents filtering and planning on the streets, over lossy
    links: the agent processes write exactly the in-process run's steps.jsonl."""
    sc = small_scenario({**LOSSY, "run.steps": 6, "target.model": "streets", "target.q": 25.0,
                         "target.streets": [
                             {"x0": 0.0, "y0": 150.0, "x1": 300.0, "y1": 150.0},
                             {"x0": 150.0, "y0": 0.0, "x1": 150.0, "y1": 300.0}]})
    code, _, printed = _distributed(sc, tmp_path / "zenoh")
    assert code == 0, "\n".join(printed) + "\n" + _logs(tmp_path / "zenoh")
    run_team(sc, tmp_path / "memory")
    mem = (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert mem and (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == mem
    for line in mem.decode().splitlines():
        x, y = json.loads(line)["target"]
        assert min(abs(x - 150.0), abs(y - 150.0)) < 1e-9      # on a centre line
