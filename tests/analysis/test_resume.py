"""``searchtrack run --resume DIR`` / ``sim --resume DIR``: an interrupted run goes on from its
own config; the re-run steps must equal the interrupted log byte for byte; the finished log
equals an uninterrupted run's; a resume is itself resumable; bad uses are refused by name."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from small_scenarios import small_scenario

from analysis.launch.cli import main
from analysis.launch.orchestrator import prepare_resume
from analysis.launch.run import run_team
from world.runtime import RESUME_LOG, WorldAborted
from world.scenario import ConfigError

# 30 steps of a cheap run: the target drawn at random, the default team layout
SC = small_scenario({"run.steps": 30, "planner.budget": 4, "planner.samples": 2,
                     "run.predictions": False},
                    defaults=("target", "team", "planner.prediction_samples"))


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("whole")
    run_team(SC, out, plot=False)
    return out


def _interrupted(whole: Path, to: Path, lines: int, cut: bool = True) -> Path:
    """A copy of ``whole`` as a run killed after ``lines`` steps leaves it (with half of the
    next line written, if ``cut``)."""
    to.mkdir()
    shutil.copy(whole / "config.toml", to / "config.toml")
    log = (whole / "steps.jsonl").read_bytes().splitlines(keepends=True)
    (to / "steps.jsonl").write_bytes(b"".join(log[:lines]) + (log[lines][:40] if cut else b""))
    return to


def test_a_resumed_run_equals_the_uninterrupted_one(whole, tmp_path):
    out = _interrupted(whole, tmp_path / "r", 11)
    scenario, done = prepare_resume(out)
    assert done == 11 and (out / RESUME_LOG).exists() and not (out / "steps.jsonl").exists()
    run_team(scenario, out, plot=False, resume=True)
    assert (out / "steps.jsonl").read_bytes() == (whole / "steps.jsonl").read_bytes()
    assert not (out / RESUME_LOG).exists()
    assert prepare_resume(out)[1] is None                 # complete: nothing left to do


def test_an_interrupted_resume_keeps_the_longest_log(whole, tmp_path):
    """A resume killed during its re-run leaves a shorter steps.jsonl; the next resume still
    checks against (and keeps) the longer interrupted log."""
    out = _interrupted(whole, tmp_path / "r", 20)
    prepare_resume(out)
    log = (whole / "steps.jsonl").read_bytes().splitlines(keepends=True)
    (out / "steps.jsonl").write_bytes(b"".join(log[:4]))
    assert prepare_resume(out)[1] == 20
    assert len((out / RESUME_LOG).read_bytes().splitlines()) == 20


def test_a_log_that_differs_stops_the_resume_naming_the_step(whole, tmp_path):
    out = _interrupted(whole, tmp_path / "r", 12, cut=False)
    lines = (out / "steps.jsonl").read_bytes().splitlines(keepends=True)
    lines[7] = lines[7].replace(b'"step": 7', b'"step": 7 ', 1)
    (out / "steps.jsonl").write_bytes(b"".join(lines))
    scenario, _ = prepare_resume(out)
    with pytest.raises(WorldAborted, match="resume: step 7 differs from the interrupted log"):
        run_team(scenario, out, plot=False, resume=True)
    assert (out / RESUME_LOG).exists()                   # kept for the next try


def test_sim_resume_from_the_command_line(whole, tmp_path, capsys):
    out = _interrupted(whole, tmp_path / "r", 5)
    assert main(["sim", "--resume", str(out)]) == 0
    assert "re-running steps 0 .. 4" in capsys.readouterr().out
    assert (out / "steps.jsonl").read_bytes() == (whole / "steps.jsonl").read_bytes()
    assert main(["sim", "--resume", str(out)]) == 0
    assert "already complete" in capsys.readouterr().out


def test_bad_resumes_are_refused_by_name(whole, tmp_path, capsys):
    out = _interrupted(whole, tmp_path / "r", 5)
    assert main(["sim", "--resume", str(out), "--agents", "3"]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "drop --agents" in err
    assert main(["sim", "--resume", str(tmp_path)]) == 2
    assert "no config.toml there" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="not a run directory"):
        prepare_resume(tmp_path)
