"""Tests of tearing a distributed run down (analysis/launch/orchestrator.py,
analysis/launch/processes.py): Ctrl-C of `searchtrack run`, a crashed agent, and a killed
orchestrator each end every process of the run and leave steps.jsonl readable up to the last
completed step."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from small_scenarios import small_scenario

from world.scenario import dump_scenario

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

REPO = Path(__file__).resolve().parents[2]
LONG = small_scenario({"run.steps": 100_000})   # the small run, too long to end by itself
START_LIMIT = 45.0     # wall-clock wait for the first steps of the run [s]


def _report(out: Path, console: Path) -> str:
    parts = [f"--- console\n{console.read_text()[-3000:]}" if console.exists() else ""]
    for f in sorted((out / "logs").glob("*.log")) if (out / "logs").exists() else []:
        parts.append(f"--- {f.name}\n{f.read_text()[-2000:]}")
    return "\n".join(parts)


def _default_sigint() -> None:
    """In the child before exec: SIGINT back to its default. A shell starts background jobs
    with SIGINT ignored, and Python then leaves it ignored, so a test suite launched with `&`
    could not interrupt the run it starts."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def started_run(tmp_path, request, processes, wait_for):
    """`searchtrack run` over Zenoh of a scenario too long to end by itself (once the target
    is found, its steps take a few milliseconds), started as a subprocess (with the extra
    options of the test's indirect parameter, if any) and waited on until steps.jsonl holds
    two steps; yields (process, out dir, children, console path) and kills whatever is left
    at the end."""
    extra = list(getattr(request, "param", []))
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(dump_scenario(LONG))
    out = tmp_path / "run"
    console = tmp_path / "console.txt"
    with console.open("w") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "analysis.launch.cli", "run", "--transport", "zenoh",
             "--scenario", str(scenario), "--out", str(out), *extra],
            cwd=REPO, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=_default_sigint)
    try:
        steps = out / "steps.jsonl"
        wait_for(lambda: proc.poll() is not None
                 or (steps.exists() and steps.read_text().count("\n") >= 2),
                 START_LIMIT, "the run to reach step 2")
        assert proc.poll() is None, "the run ended early\n" + _report(out, console)
        assert steps.exists() and steps.read_text().count("\n") >= 2, (
            "the run did not reach step 2\n" + _report(out, console))
        children = {p: c for p, c in processes.mentioning(str(out)).items() if p != proc.pid}
        yield proc, out, children, console
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in processes.mentioning(str(out)):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _check_log(out: Path) -> None:
    """Every line of steps.jsonl parses and the steps run 0, 1, 2, ... without a gap."""
    text = (out / "steps.jsonl").read_text()
    assert text.endswith("\n")
    recs = [json.loads(line) for line in text.splitlines()]
    assert len(recs) >= 2
    assert [r["step"] for r in recs] == list(range(len(recs)))
    timings = [json.loads(line) for line in (out / "timings.jsonl").read_text().splitlines()]
    assert [r["step"] for r in timings] == list(range(len(timings)))
    for f in (out / "logs").glob("*.log"):
        f.read_text()


def test_sigint_stops_every_process_with_code_130(started_run, processes):
    """SIGINT to `searchtrack run` ends it with exit code 130, every world and agent process
    is gone, and steps.jsonl is readable with consecutive steps from 0."""
    proc, out, children, console = started_run
    roles = sorted(c.split(" analysis.launch.cli ")[1].split()[0] for c in children.values())
    assert roles == ["agent", "agent", "world"], children
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=20.0)
    except subprocess.TimeoutExpired:
        pytest.fail("searchtrack run did not stop after SIGINT\n" + _report(out, console))
    assert code == 130, _report(out, console)
    assert not any(processes.alive(p) for p in children)
    assert processes.mentioning(str(out)) == {}
    _check_log(out)
    assert "interrupt" in console.read_text()


@pytest.mark.parametrize("started_run", [["--restart", "0"]], indirect=True)
def test_killed_agent_fails_the_run_with_code_3(started_run, processes):
    """With ``--restart 0``, kill -9 of one agent process makes the orchestrator exit with
    code 3, end every other process, and leave a readable log."""
    proc, out, children, console = started_run
    agents = [p for p, c in children.items() if " agent " in c]
    assert len(agents) == 2, children
    os.kill(agents[0], signal.SIGKILL)
    try:
        code = proc.wait(timeout=30.0)
    except subprocess.TimeoutExpired:
        pytest.fail("searchtrack run did not stop after an agent died\n"
                    + _report(out, console))
    assert code == 3, _report(out, console)
    assert not any(processes.alive(p) for p in children)
    assert processes.mentioning(str(out)) == {}
    _check_log(out)
    assert "exited with" in console.read_text()


def test_killed_agent_is_restarted_and_ctrl_c_still_ends_everything(started_run, processes,
                                                                    wait_for):
    """By default a killed agent is started again (console and processes.json say so) and
    the run goes on; SIGINT then ends every process, the restarted one too."""
    proc, out, children, console = started_run
    agents = sorted(p for p, c in children.items() if " agent " in c)
    os.kill(agents[0], signal.SIGKILL)
    restarts = wait_for(lambda: json.loads((out / "processes.json").read_text())["restarts"],
                        30.0, "the restart\n" + _report(out, console))
    restarted = restarts[0]["pid"]
    lines = (out / "steps.jsonl").read_text().count("\n")
    wait_for(lambda: proc.poll() is not None
             or (out / "steps.jsonl").read_text().count("\n") > lines + 5,
             30.0, "5 more steps")
    assert proc.poll() is None, _report(out, console)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20.0) == 130, _report(out, console)
    assert not any(processes.alive(p) for p in [*children, restarted])
    assert processes.mentioning(str(out)) == {}
    _check_log(out)
    assert "restarted" in console.read_text()


def test_killed_orchestrator_takes_its_children_along(started_run, processes):
    """kill -9 of `searchtrack run` itself ends the world and agent processes (they die with
    their parent) and leaves a readable log."""
    proc, out, children, _console = started_run
    assert len(children) == 3, children
    proc.kill()
    proc.wait()
    left = processes.wait_gone(list(children))
    assert left == [], {p: children[p] for p in left}
    _check_log(out)


def test_timeout_stops_the_run_with_code_4(tmp_path, processes):
    """run_distributed with a wall-clock timeout shorter than the run returns exit code 4,
    writes no summary, ends every process, and leaves a readable log."""
    from analysis.launch.orchestrator import EXIT_TIMEOUT, run_distributed

    sc = LONG
    out = tmp_path / "run"
    printed: list[str] = []
    code, summary = run_distributed(sc, out, timeout=4.0, printer=printed.append)
    assert code == EXIT_TIMEOUT == 4, printed
    assert summary is None and not (out / "summary.json").exists()
    assert any("timeout" in line for line in printed)
    assert processes.mentioning(str(out)) == {}
    if (out / "steps.jsonl").exists() and (out / "steps.jsonl").read_text():
        recs = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
        assert [r["step"] for r in recs] == list(range(len(recs)))
