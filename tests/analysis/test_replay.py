"""searchtrack replay: a run re-run from its config gives the logged run, drawn as a GIF."""

from __future__ import annotations

import json

import pytest
from small_scenarios import small_scenario

from analysis.launch.run import run_team
from analysis.replay import ReplayMismatch, replay

# a Gaussian prior around the target: a belief the frames show
REPLAYED = {"planner.prediction_samples": 4, "target.prior": "gaussian"}


def test_replay_writes_one_frame_per_step(tmp_path):
    """The GIF has a frame per step (every = 1) and is a real GIF."""
    from PIL import Image

    run_team(small_scenario(REPLAYED), tmp_path / "run")
    gif = tmp_path / "run.gif"
    assert replay(tmp_path / "run", gif) == 4
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 4


def test_replay_refuses_a_log_it_cannot_reproduce(tmp_path):
    """A tampered steps.jsonl is detected: the re-run differs, ReplayMismatch names it."""
    run_team(small_scenario(REPLAYED), tmp_path / "run")
    log = tmp_path / "run" / "steps.jsonl"
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    lines[2]["target"][0] += 1.0
    log.write_text("".join(json.dumps(x) + "\n" for x in lines))
    with pytest.raises(ReplayMismatch, match="step 2"):
        replay(tmp_path / "run", tmp_path / "run.gif")


@pytest.mark.slow
def test_messages_in_flight_follow_the_link_model(tmp_path):
    """With 1.5 s of latency and 30 % loss: every admitted message arrives 1.5 s after it was
    sent, messages are in flight at mid-step (the ones of the step before), lost ones are
    reported in the step that sent them, and the replay draws them."""
    from analysis.replay import in_flight

    sc = small_scenario({**REPLAYED, "run.steps": 5, "comms.latency": 1.5, "comms.loss": 0.3,
                         "seed": 2})
    messages: list[dict] = []
    run_team(sc, tmp_path / "run", message_observer=messages.append)
    ok = [m for m in messages if m["outcome"] == "ok"]
    assert ok and all(m["delivered"] == pytest.approx(m["sent"] + 1.5) for m in ok)
    assert {m["msg"] for m in messages} == {"plan", "likelihood"}
    assert any(m["outcome"] == "lost" for m in messages)
    flying, lost = in_flight(messages, 2, sc.world.dt)
    assert flying and all(m["sent"] <= 2.5 < m["delivered"] for m in flying)
    assert all(2.0 <= m["sent"] < 3.0 and m["outcome"] != "ok" for m in lost)
    assert replay(tmp_path / "run", tmp_path / "run.gif") == 5
