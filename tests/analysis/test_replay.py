"""searchtrack replay: a run re-run from its config gives the logged run, drawn as a GIF."""

from __future__ import annotations

import json

import pytest

from analysis.replay import ReplayMismatch, replay
from analysis.run import run_team
from world.scenario import Scenario, with_overrides

SMALL = {"grid.width": 300.0, "grid.height": 300.0, "run.steps": 4, "planner.budget": 6,
         "planner.samples": 4, "planner.prediction_samples": 4, "target.start": "fixed",
         "target.start_x": 150.0, "target.start_y": 150.0, "target.prior": "gaussian",
         "team.start_y": 60.0, "team.spacing": 80.0}


def test_replay_writes_one_frame_per_step(tmp_path):
    """The GIF has a frame per step (every = 1) and is a real GIF."""
    from PIL import Image

    run_team(with_overrides(Scenario(), SMALL), tmp_path / "run")
    gif = tmp_path / "run.gif"
    assert replay(tmp_path / "run", gif) == 4
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 4


def test_replay_refuses_a_log_it_cannot_reproduce(tmp_path):
    """A tampered steps.jsonl is detected: the re-run differs, ReplayMismatch names it."""
    run_team(with_overrides(Scenario(), SMALL), tmp_path / "run")
    log = tmp_path / "run" / "steps.jsonl"
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    lines[2]["target"][0] += 1.0
    log.write_text("".join(json.dumps(x) + "\n" for x in lines))
    with pytest.raises(ReplayMismatch, match="step 2"):
        replay(tmp_path / "run", tmp_path / "run.gif")
