"""searchtrack export RUN --mcap: a finished run's topics in an MCAP file, read back with the
``mcap`` reader, every message decoded (foxglove-schemas-protobuf, json) and checked against
the run's steps.jsonl; the beliefs the log does not hold recomputed exactly."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from foxglove_read import check_against_log, read_mcap, steps_log
from small_scenarios import small_scenario

from analysis.export import export_run, log_frames, read_log, team_beliefs
from analysis.launch.run import run_team
from analysis.replay import ReplayMismatch
from analysis.view.topics import topic_names
from world.telemetry import TelemetryRates, coarse_belief

pytest.importorskip("foxglove")

# a Gaussian prior around the fixed target: detections within a few steps
TRACKED = {"target.prior": "gaussian", "run.steps": 8}


def _run(tmp_path, overrides=None, name="run"):
    """A finished run directory and the beliefs every agent held (agent, step) -> (ny, nx)."""
    sc = small_scenario({**TRACKED, **(overrides or {})})
    beliefs = {}
    run_team(sc, tmp_path / name, plot=False,
             belief_observer=lambda a, k, b: beliefs.__setitem__((a, k), b.copy()))
    return sc, tmp_path / name, beliefs


def test_every_message_of_the_export_matches_the_log(tmp_path):
    """Every topic, every step: poses, footprints, target, estimates (and their 95 %
    ellipses), plans, detections, the scalars and the beliefs, each read back and checked
    against steps.jsonl; each belief is exactly the one the agent held (to float32, the
    grid's cells)."""
    sc, run, beliefs = _run(tmp_path)
    out = export_run(run, mcap=tmp_path / "run.mcap")
    msgs = read_mcap(tmp_path / "run.mcap")
    lines = steps_log(run)
    assert set(msgs) <= set(topic_names(sc.team.agents))
    checked = check_against_log(msgs, lines, sc)
    assert sum(checked.values()) == sum(len(v) for v in msgs.values()) == out["mcap"]["messages"]
    k = len(lines)
    for topic in ("/tf", "/team/stats", "/scene/uavs", "/scene/footprints", "/scene/target",
                  "/a0/stats"):
        assert checked[topic] == k, topic
    # one belief a step, the agents in turn
    assert [round(t * 1e-9) for t, _ in msgs["/a0/belief"]] == list(range(0, k, 2))
    assert [round(t * 1e-9) for t, _ in msgs["/a1/belief"]] == list(range(1, k, 2))
    assert any(line["agents"][0]["detected"] for line in lines), "the scenario detects"
    for j in range(2):
        for t_ns, grid in msgs[f"/a{j}/belief"]:
            step = round(t_ns * 1e-9 / sc.world.dt)
            np.testing.assert_array_equal(np.frombuffer(grid.data, "<f4").reshape(
                -1, grid.column_count), beliefs[(j, step)].astype(np.float32))


def test_the_fast_path_is_the_full_replay(tmp_path):
    """Where every agent fused every likelihood in its step, one team filter on the world's
    re-run gives every agent's belief bit for bit: the fast and the full replay agree."""
    sc, run, beliefs = _run(tmp_path)
    scenario, lines, timings = read_log(run)
    for k, b in team_beliefs(scenario, lines):
        for j in range(sc.team.agents):
            np.testing.assert_array_equal(b, beliefs[(j, k)])
    every = TelemetryRates(every=1)
    fast = log_frames(scenario, lines, timings, every, replay="fast")
    full = log_frames(scenario, lines, timings, every, replay="full")
    for a, b in zip(fast, full, strict=True):
        for x, y in zip(a.agents, b.agents, strict=True):
            np.testing.assert_array_equal(x.belief.data, y.belief.data)


def test_the_fast_path_refuses_a_log_it_cannot_reproduce(tmp_path):
    """A control changed in the log: its step's footprint, and so the team belief, is no
    longer the agents' logged one; the export stops at that step rather than drawing a
    different run."""
    _, run, _ = _run(tmp_path)
    log = run / "steps.jsonl"
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    lines[3]["controls"][0] = -lines[3]["controls"][0] or 0.05
    log.write_text("".join(json.dumps(x) + "\n" for x in lines))
    with pytest.raises(ReplayMismatch, match="step 3: the team belief"):
        export_run(run, mcap=tmp_path / "x.mcap", replay="fast")
    # "auto" lets the full replay judge: it differs from the log at the same step
    with pytest.raises(ReplayMismatch, match="step 3: the re-run differs"):
        export_run(run, mcap=tmp_path / "y.mcap")
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "y.mcap").exists()


def test_links_in_flight_come_from_the_full_replay(tmp_path):
    """With latency and loss the agents' beliefs differ and messages fly: the export re-runs
    the whole team, and /scene/links draws exactly the messages in flight at each mid-step
    (and a cross for each loss)."""
    from analysis.view.frames import in_flight

    over = {"comms.latency": 0.7, "comms.loss": 0.3}
    sc, run, beliefs = _run(tmp_path, over)
    messages = []
    run_team(sc, None, plot=False, message_observer=messages.append)
    export_run(run, mcap=tmp_path / "run.mcap")
    msgs = read_mcap(tmp_path / "run.mcap")
    check_against_log(msgs, steps_log(run), sc)
    shown = 0
    for t_ns, update in msgs["/scene/links"]:
        k = round(t_ns * 1e-9 / sc.world.dt)
        flying, lost = in_flight(messages, k, sc.world.dt)
        ids = [e.id for e in update.entities]
        assert sum(not i.startswith("lost") for i in ids) == len(flying)
        assert sum(i.startswith("lost") for i in ids) == len(lost)
        shown += len(ids)
    assert shown > 0
    for t_ns, grid in msgs["/a1/belief"]:
        k = round(t_ns * 1e-9 / sc.world.dt)
        np.testing.assert_array_equal(np.frombuffer(grid.data, "<f4").reshape(
            -1, grid.column_count), beliefs[(1, k)].astype(np.float32))


def test_a_coarse_export_sums_blocks_at_the_stated_rate(tmp_path):
    """Blocks of 7 cells (60 is no multiple of 7: the last row and column of blocks hold the
    rest) and each agent's belief every 3 steps, staggered: the closed form of the rate, and
    each grid the block sums of the agent's belief."""
    sc, run, beliefs = _run(tmp_path)
    export_run(run, mcap=tmp_path / "c.mcap", rates=TelemetryRates(grid_max=9, every=3))
    msgs = read_mcap(tmp_path / "c.mcap")
    check_against_log(msgs, steps_log(run), sc)
    for j in range(2):
        steps = [round(t * 1e-9) for t, _ in msgs[f"/a{j}/belief"]]
        assert steps == [k for k in range(8) if (k - j) % 3 == 0]
        for (_, grid), k in zip(msgs[f"/a{j}/belief"], steps, strict=True):
            assert grid.column_count == 9 and grid.cell_size.x == 7 * sc.grid.cell
            np.testing.assert_array_equal(np.frombuffer(grid.data, "<f4").reshape(9, 9),
                                          coarse_belief(beliefs[(j, k)], 7).astype(np.float32))


@pytest.mark.slow
def test_the_export_command_reports_bad_input(tmp_path):
    """An existing output, a folder that is no run, a bad --telemetry: exit 2, named."""
    _, run, _ = _run(tmp_path)
    (tmp_path / "old.mcap").write_bytes(b"x")
    cli = [sys.executable, "-m", "analysis.launch.cli", "export"]
    cases = {("--mcap", str(tmp_path / "old.mcap")): "exists",
             ("--mcap", str(tmp_path / "a.mcap"), "--telemetry", "0:1"): "grid_max = 0",
             (): "nothing to export"}
    for args, text in cases.items():
        res = subprocess.run([*cli, str(run), *args], capture_output=True, text=True)
        assert res.returncode == 2 and text in res.stderr, (args, res.stderr)
    res = subprocess.run([*cli, str(tmp_path), "--mcap", str(tmp_path / "b.mcap")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "no config.toml" in res.stderr
    res = subprocess.run([*cli, str(run), "--mcap", str(tmp_path / "ok.mcap")],
                         capture_output=True, text=True)
    assert res.returncode == 0 and "wrote" in res.stdout
