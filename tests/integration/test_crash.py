"""Crashes nobody planned: a test SIGKILLs an agent's process in the middle of a run over
Zenoh on loopback. The world hears of it by liveliness (the control deadline plays no part),
flies its UAV on its last plan, the orchestrator starts the agent again, and the restarted
agent plans again at the step after the one its hello reached the world at, from its donor's
belief. Nothing is left behind, no step is missing, and the summary lists the crash."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from analysis.launch.orchestrator import prepare_resume, run_distributed
from analysis.launch.run import run_team
from world.scenario import Scenario, with_overrides

pytestmark = [pytest.mark.processes, pytest.mark.slow]   # real processes over Zenoh

BASE = {"grid.width": 400.0, "grid.height": 400.0, "planner.budget": 4,
        "planner.samples": 2, "run.predictions": False, "team.agents": 3,
        "run.steps": 400}


def _lines(out: Path) -> list[dict]:
    path = out / "steps.jsonl"
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.endswith("}")]


def _run_and_kill(out: Path, scenario: Scenario, victim: int, at_step: int, wait_for,
                  restart: int = 3) -> tuple[int, dict | None, list[str], int]:
    """Run in a thread; SIGKILL agent ``victim``'s process once the log reaches
    ``at_step``; return (exit code, summary, printed lines, killed pid)."""
    printed: list[str] = []
    result: dict = {}

    def go() -> None:
        result["r"] = run_distributed(scenario, out, timeout=120.0, printer=printed.append,
                                      plot=False, restart=restart)

    th = threading.Thread(target=go)
    th.start()

    def reached() -> bool:
        lines = _lines(out)
        return not th.is_alive() or (bool(lines) and lines[-1]["step"] >= at_step
                                     and (out / "processes.json").exists())

    wait_for(reached, 90.0, f"the log to reach step {at_step}")
    assert th.is_alive(), "the run ended before the kill\n" + "\n".join(printed)
    pid = json.loads((out / "processes.json").read_text())[f"agent{victim}"]
    os.kill(pid, signal.SIGKILL)
    th.join(timeout=150.0)
    code, summary = result["r"]
    return code, summary, printed, pid


@pytest.mark.parametrize("strategy", ["greedy", "full"])
def test_an_agent_killed_mid_run_is_restarted_and_rejoins(tmp_path, strategy, processes,
                                                          wait_for):
    sc = with_overrides(Scenario(), {**BASE, "team.strategy": strategy})
    code, summary, printed, pid = _run_and_kill(tmp_path, sc, victim=1, at_step=25,
                                                wait_for=wait_for)
    assert code == 0, "\n".join(printed)
    lines = _lines(tmp_path)
    assert [ln["step"] for ln in lines] == list(range(400))          # no step is missing
    (crash,) = summary["crashes"]
    assert crash["agent"] == 1 and crash["why"] == "its process died"
    d, back = crash["from"], crash["back"]
    assert 25 <= d < back and back - crash["hello_step"] <= 2        # planning within 2 steps
    for ln in lines:
        ids = [a["agent"] for a in ln["agents"]]
        assert ids == ([0, 2] if d <= ln["step"] < back else [0, 1, 2]), ln["step"]
        assert ln.get("down", []) == ([1] if d <= ln["step"] < back else [])
        assert ln["missing_controls"] == []     # liveliness, not the control deadline
    rec = lines[back]["agents"]
    assert rec[1].get("rejoined") is True and rec[1]["rounds"] >= 1
    assert rec[1]["entropy"] == pytest.approx(rec[0]["entropy"], abs=1e-9)
    assert summary["outages"] == [{"agent": 1, "from": d, "to": back}]
    assert summary["restarts"] == [{"agent": 1, "step": back, "exit": -signal.SIGKILL}]
    procs = json.loads((tmp_path / "processes.json").read_text())
    (restart,) = procs["restarts"]
    assert restart["killed_pid"] == pid and procs["agent1"] == restart["pid"] != pid
    assert all(not processes.alive(p) for role, p in procs.items()
               if role not in ("restarts", "hosts"))
    assert not processes.alive(pid)
    assert any("agent 1" in p and "signal SIGKILL" in p and "restarted" in p for p in printed)


def test_with_no_restarts_left_a_crash_fails_the_run(tmp_path, processes, wait_for):
    """``--restart 0``: a dead agent ends the run with exit 3, naming it and its log, and
    leaves no process behind; the log is readable up to the last completed step."""
    sc = with_overrides(Scenario(), {**BASE, "team.agents": 2})
    code, summary, printed, pid = _run_and_kill(tmp_path, sc, victim=0, at_step=10,
                                                wait_for=wait_for, restart=0)
    assert code == 3 and summary is None and not processes.alive(pid)
    assert any("agent 0 exited with signal SIGKILL" in p for p in printed), printed
    lines = _lines(tmp_path)
    assert lines and [ln["step"] for ln in lines] == list(range(len(lines)))
    procs = json.loads((tmp_path / "processes.json").read_text())
    assert all(not processes.alive(p) for role, p in procs.items()
               if role not in ("restarts", "hosts"))


def test_the_world_killed_then_resumed_equals_an_uninterrupted_run(tmp_path, processes,
                                                                   wait_for):
    """SIGKILL the world mid-run: the agents hear of it by liveliness and stop, the run ends
    (exit 3) naming the resume command, no process is left; ``--resume`` re-runs the done
    steps (each checked against the log), goes on, and the log equals an uninterrupted
    run's byte for byte."""
    sc = with_overrides(Scenario(), {**BASE, "team.agents": 2, "run.steps": 300})
    printed: list[str] = []
    result: dict = {}
    out = tmp_path / "run"

    def go() -> None:
        result["r"] = run_distributed(sc, out, timeout=120.0, printer=printed.append,
                                      plot=False)

    th = threading.Thread(target=go)
    th.start()
    wait_for(lambda: (lines := _lines(out)) and lines[-1]["step"] >= 40, 90.0,
             "the log to reach step 40")
    procs = json.loads((out / "processes.json").read_text())
    t_kill = time.monotonic()
    os.kill(procs["world"], signal.SIGKILL)
    th.join(timeout=60.0)
    stopped_s = time.monotonic() - t_kill
    code, summary = result["r"]
    assert code == 3 and summary is None
    assert any(f"searchtrack run --resume {out}" in p for p in printed), printed
    assert all(not processes.alive(p) for role, p in procs.items()
               if role not in ("restarts", "hosts"))
    assert stopped_s < 20.0, f"the run took {stopped_s:.1f} s to stop"   # not a 120 s wait
    done = len(_lines(out))
    assert 40 < done < 300
    scenario, left = prepare_resume(out)
    assert left == done and scenario == sc
    code, summary = run_distributed(scenario, out, timeout=120.0, printer=printed.append,
                                    plot=False, resume=True)
    assert code == 0, "\n".join(printed)
    assert not (out / "steps.interrupted.jsonl").exists()
    run_team(sc, tmp_path / "memory", plot=False, wait_timeout=30.0)
    assert (out / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()


def test_bench_liveliness_measures_both_directions(tmp_path):
    """`searchtrack bench liveliness` kills token holders and writes the detection times (the
    figures are the benchmark's business, not a test's)."""
    import subprocess
    import sys

    out = tmp_path / "live.json"
    res = subprocess.run([sys.executable, "-m", "analysis.launch.cli", "bench", "liveliness",
                          "--kills", "2", "--json", str(out)], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0, res.stderr
    assert "median [ms]" in res.stdout
    dirs = json.loads(out.read_text())["directions"]
    assert len(dirs) == 2 and all(d["kills"] == 2 and d["max_ms"] > 0 for d in dirs.values())
