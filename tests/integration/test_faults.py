"""Faults of the scenario (``[faults]``, world/faults.py): an agent killed at a step and back
some steps later. In one process (the in-memory transport: the agent's thread ends and a new
runtime rejoins) and as real processes over Zenoh on loopback (the orchestrator kills the
agent's process with SIGKILL and starts another): the run completes, every step is in the log,
the outage shows in it, the restarted agent plans again at its rejoin step from its donor's
belief, and both transports write the same steps.jsonl byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from small_scenarios import small_overrides, small_scenario

from analysis.launch.orchestrator import run_distributed
from analysis.launch.run import run_team
from world.faults import Outages, loiter_control
from world.scenario import ConfigError, Scenario, with_overrides

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

# three agents for 16 steps on a 400 m x 400 m area, the target and the team's layout the
# default ones (the target drawn at random, the UAVs starting at one point), a cheaper
# planner and no predicted costs
TEAM = small_overrides({"grid.width": 400.0, "grid.height": 400.0, "run.steps": 16,
                        "planner.budget": 4, "planner.samples": 2, "run.predictions": False,
                        "team.agents": 3},
                       defaults=("target", "team", "planner.prediction_samples"))
# agent 1 down for steps 5 .. 8
FAULT = {"faults.agent": 1, "faults.kill_at": 5, "faults.down": 4}
RUN_TIMEOUT = 60.0


def _lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("strategy", ["greedy", "full", "adaptive", "independent",
                                      "lawnmower"])
def test_an_agent_down_and_back_in_one_process(tmp_path, strategy):
    """Agent 1 down for steps 5..8: those lines list it under ``down`` and hold the others'
    records only; its UAV flies the rest of its last plan, then a loiter turn; at step 9 it
    plans again (its record says ``rejoined``) with its donor's belief (the same entropy as
    the team's, not the prior's); the summary lists the outage and the restart; a repeat
    writes the same bytes."""
    sc = with_overrides(Scenario(), {**TEAM, **FAULT, "team.strategy": strategy})
    summary = run_team(sc, tmp_path / "a", plot=False, wait_timeout=30.0)
    lines = _lines(tmp_path / "a")
    assert [ln["step"] for ln in lines] == list(range(16))
    for ln in lines:
        ids = [a["agent"] for a in ln["agents"]]
        assert ids == ([0, 2] if 5 <= ln["step"] < 9 else [0, 1, 2])
        assert ln.get("down", []) == ([1] if 5 <= ln["step"] < 9 else [])
    plan = lines[4]["agents"][1]["plan"]
    for k in range(5, 9):
        assert lines[k]["controls"][1] == pytest.approx(
            loiter_control(plan, 4, k, sc.uav.max_turn_rate))
    back = lines[9]["agents"]
    assert back[1].get("rejoined") is True and back[1]["rounds"] >= 1
    assert back[1]["entropy"] == pytest.approx(back[0]["entropy"], abs=1e-9)
    assert summary["outages"] == [{"agent": 1, "from": 5, "to": 9}]
    assert summary["restarts"] == [{"agent": 1, "step": 9}]
    run_team(sc, tmp_path / "b", plot=False, wait_timeout=30.0)
    assert (tmp_path / "a" / "steps.jsonl").read_bytes() == \
        (tmp_path / "b" / "steps.jsonl").read_bytes()


def test_an_agent_that_never_comes_back(tmp_path):
    """Down until after the run's end: the rest of the team finishes the run."""
    sc = with_overrides(Scenario(), {**TEAM, **FAULT, "faults.down": 100})
    summary = run_team(sc, tmp_path, plot=False, wait_timeout=30.0)
    assert summary["steps"] == 16 and summary["restarts"] == []
    assert summary["outages"] == [{"agent": 1, "from": 5, "to": 16}]


def test_killed_process_restarted_over_zenoh_equals_memory(tmp_path, processes):
    """The orchestrator SIGKILLs agent 1's process after step 4 and starts another that
    rejoins at step 9: the run completes (exit 0), processes.json names the restart, the
    killed process is gone, and steps.jsonl equals the in-memory run's byte for byte."""
    sc = with_overrides(Scenario(), {**TEAM, **FAULT, "team.strategy": "greedy"})
    printed: list[str] = []
    code, summary = run_distributed(sc, tmp_path / "zenoh", timeout=RUN_TIMEOUT,
                                    printer=printed.append, plot=False)
    assert code == 0, "\n".join(printed)
    procs = json.loads((tmp_path / "zenoh" / "processes.json").read_text())
    (restart,) = procs["restarts"]
    assert restart["agent"] == 1 and restart["step"] == 9
    assert procs["agent1"] == restart["pid"] != restart["killed_pid"]
    assert not processes.alive(restart["killed_pid"])
    assert all(not processes.alive(pid) for role, pid in procs.items()
               if role not in ("restarts", "hosts"))
    assert summary["restarts"] == [{"agent": 1, "step": 9}]
    assert any("killed agent 1" in p for p in printed)
    run_team(sc, tmp_path / "memory", plot=False, wait_timeout=30.0)
    assert (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()


def test_fault_schedule_and_its_validation():
    """The schedule every process reads; a fault naming an agent outside the team is refused
    naming the field, its value and what is allowed."""
    o = Outages.of(with_overrides(Scenario(), {**TEAM, **FAULT}))
    assert [o.down(1, k) for k in (4, 5, 8, 9)] == [False, True, True, False]
    assert o.live(6) == [0, 2] and o.rejoins(1) == 9 and o.rejoins(0) is None
    assert o.donor(1) == 0 and o.donates_to(0) == [(1, 9)] and o.donates_to(2) == []
    assert Outages.of(Scenario()).live(3) == [0, 1]
    with pytest.raises(ConfigError, match=r"faults.agent = 3: must be -1 \(no fault\) or an "
                                          r"agent of the team, 0 .. 2"):
        with_overrides(Scenario(), {**TEAM, **FAULT, "faults.agent": 3})
    with pytest.raises(ConfigError, match=r"faults\.kill_at = 0"):
        with_overrides(Scenario(), {"faults.kill_at": 0})
    assert loiter_control([0.1, -0.2], 4, 5, 0.2) == pytest.approx(-0.2)
    assert loiter_control([0.1, -0.2], 4, 9, 0.2) == pytest.approx(-0.2)   # the last turn's way
    assert loiter_control([0.0, 0.0], 4, 9, 0.2) == pytest.approx(0.2)


def test_a_run_that_ends_while_an_agent_is_down(tmp_path):
    """run.stop_after_detection ends the run before the killed agent is back: its restarted
    runtime, still waiting for its rejoin, ends with the run instead of failing it."""
    sc = small_scenario({"run.steps": 40, "planner.budget": 4, "planner.samples": 2,
                         "run.predictions": False, "team.agents": 2,
                         "target.start_x": 120.0, "target.start_y": 140.0,
                         "team.spacing": 60.0, "run.stop_after_detection": 2,
                         "faults.agent": 1, "faults.kill_at": 1, "faults.down": 20},
                        defaults=("planner.prediction_samples",))
    summary = run_team(sc, tmp_path, plot=False, wait_timeout=30.0)
    assert summary["first_detection_step"] is not None
    assert summary["steps"] == summary["first_detection_step"] + 3 < 40
    assert summary["outages"][0]["agent"] == 1


def test_a_cut_link_loses_what_is_sent_while_it_is_cut(tmp_path):
    """``faults.cut_a/cut_b``: every message between agents 0 and 1 sent in steps 5 .. 8 is
    lost (outcome ``cut``, counted in the records' ``comms.cut``), nothing else is; the run
    is as reproducible as any other, in one process and over Zenoh byte for byte."""
    sc = with_overrides(Scenario(), {**TEAM, "team.strategy": "greedy", "faults.cut_a": 1,
                                     "faults.cut_b": 0, "faults.cut_at": 5,
                                     "faults.cut_steps": 4})
    seen: list[dict] = []
    run_team(sc, tmp_path / "a", plot=False, wait_timeout=30.0, message_observer=seen.append)
    for m in seen:
        cut = {m["src"], m["dst"]} == {0, 1} and 5.0 <= m["sent"] < 9.0
        assert (m["outcome"] == "cut") == cut, m
    assert sum(m["outcome"] == "cut" for m in seen) > 0
    lines = _lines(tmp_path / "a")
    last = {a["agent"]: a["comms"] for a in lines[-1]["agents"]}
    assert last[0]["cut"] > 0 and last[1]["cut"] > 0 and "cut" not in last[2]
    code, _ = run_distributed(sc, tmp_path / "zenoh", timeout=RUN_TIMEOUT, printer=print,
                              plot=False)
    assert code == 0
    assert (tmp_path / "a" / "steps.jsonl").read_bytes() == \
        (tmp_path / "zenoh" / "steps.jsonl").read_bytes()
    with pytest.raises(ConfigError, match=r"faults.cut_a, faults.cut_b = \(1, 1\)"):
        with_overrides(sc, {"faults.cut_b": 1})
    with pytest.raises(ConfigError, match=r"faults.cut_a, faults.cut_b = \(0, -1\)"):
        with_overrides(Scenario(), {"faults.cut_a": 0})
