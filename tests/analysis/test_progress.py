"""What a run prints: the search status in the progress lines, and a final line that says
when the target was found, or plainly that it was not (analysis/launch/progress.py)."""

from __future__ import annotations

from analysis.launch.cli import main
from analysis.launch.progress import Progress, final_line


def _rec(step: int, detected: list[int]) -> dict:
    return {"step": step, "agents": [{"agent": j, "entropy": 12.0, "detected": detected,
                                      "comms": {"sent_msgs": step}} for j in range(2)]}


def test_progress_reports_the_first_detection_at_once_then_tracking():
    """A line at every 5 % of the steps, one at the first detection naming the detecting
    UAV and the time, and the later lines say the team is tracking."""
    lines: list[str] = []
    p = Progress(100, 1.0, lines.append)
    for k in range(100):
        p(_rec(k, [1] if k in (36, 60) else []))
    assert len(lines) == 21
    assert lines[0].startswith("step     5/100  searching")
    found = [x for x in lines if "DETECTED" in x]
    assert len(found) == 1 and "by UAV 1 at t = 37 s" in found[0]
    assert "tracking (found at 37 s)" in lines[-1]


def test_the_time_left_counts_steps_not_the_start_up(monkeypatch):
    """60 s of start-up, then a step a second: after 15 of 300 steps the time left is the
    285 steps still to go at a second each, not the start-up spread over the steps."""
    import analysis.launch.progress as progress

    clock = {"t": 60.0}
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock["t"])
    lines: list[str] = []
    p = Progress(300, 1.0, lines.append, t0=0.0)
    for k in range(15):
        clock["t"] = 60.0 + k + 1
        p(_rec(k, []))
    assert lines == [lines[0]] and lines[0].endswith(" 75.0 s,  285.0 s left")
    # the first step alone gives no pace: no time left is guessed
    first: list[str] = []
    q = Progress(10, 1.0, first.append, t0=0.0)
    clock["t"] = 61.0
    q(_rec(0, []))
    assert first[0].endswith("  61.0 s")


def test_a_compiling_agent_is_told_once_with_why_and_how_long(tmp_path):
    """While the first step is awaited the orchestrator reads the agents' logs: an agent
    that says it compiles the kernels gives one line naming why and about how long."""
    from analysis.launch.orchestrator import COMPILING, compiling_note

    logs = [tmp_path / "agent0.log", tmp_path / "agent1.log"]
    assert compiling_note(logs) is None                     # no log yet
    logs[0].write_text("warming up\n")
    assert compiling_note(logs) is None
    logs[1].write_text(f"{COMPILING} (groups [1]): the first run on this machine\n")
    note = compiling_note(logs)
    assert note is not None and COMPILING in note
    assert "once per machine" in note and "about 25 s for two agents on 2 cores" in note


def test_final_line_says_whether_the_target_was_found():
    base = {"steps": 200, "sim_s": 200.0, "mean_entropy": 9.0, "wall_s": 6.0}
    found = final_line({**base, "detect_time_s": 42.0, "detected_by": [0],
                        "rmse_after_detection": 11.5}, "results/run", "zenoh")
    assert "target found at 42 s by UAV 0, then tracked with rms error 11.5 m" in found
    missed = final_line({**base, "detect_time_s": None}, "results/run", "zenoh")
    assert "the target was NOT found in 200 s" in missed


def test_a_run_prints_its_detection_and_writes_it(tmp_path, capsys):
    """`searchtrack sim` with the truth at the UAVs' start: the progress has the detection,
    the final line its time, summary.json the same, and run.png is written."""
    import json

    out = tmp_path / "run"
    assert main(["sim", "--steps", "12", "--out", str(out), "--set", "target.start=fixed",
                 "--set", "target.start_x=500", "--set", "target.start_y=200",
                 "--set", "team.spacing=10"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    t = summary["detect_time_s"]
    assert t is not None and summary["first_detection_step"] == t - 1
    assert "DETECTED by UAV" in text and f"target found at {t:.0f} s" in text
    assert (out / "run.png").read_bytes()[:4] == b"\x89PNG"
