"""The parallel-sweep baseline (agents/strategies/lawnmower.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.strategies.lawnmower import sweep_legs, sweep_path
from analysis.launch.run import run_team
from world.footprint import footprint_corners, points_in_footprint
from world.kinematics import roll_angle
from world.scenario import Scenario, with_overrides


@pytest.mark.parametrize(("lo", "hi", "start"), [(0.0, 500.0, 333.0), (500.0, 1000.0, 667.0),
                                                 (0.0, 1000.0, 0.0), (0.0, 150.0, 75.0)],
                         ids=["west-half", "east-half", "whole", "narrow"])
def test_legs_cover_the_strip_and_keep_turnable_gaps(lo, hi, start):
    """Legs at most a footprint width apart cover the strip; every leg is flown once, from
    the one nearest the start, consecutive legs at least 2R apart whenever the strip allows
    an order like that."""
    width, gap = 82.84, 200.0
    xs, order = sweep_legs(lo, hi, width, gap, start)
    s = np.diff(xs)
    assert np.all(s <= width + 1e-9) and xs[0] - lo <= width / 2 + 1e-9
    assert hi - xs[-1] <= width / 2 + 1e-9
    assert sorted(order) == list(range(len(xs)))
    assert order[0] == int(np.argmin(np.abs(xs - start)))
    if len(xs) >= 7:
        assert np.all(np.abs(np.diff(xs[order])) >= gap - 1e-9)


def test_path_alternates_and_turns_outside_the_span():
    """The path runs each leg end to end, alternating north and south, and turns R beyond."""
    xs, order = sweep_legs(0.0, 500.0, 82.84, 200.0, 333.0)
    path = sweep_path(xs, order, 41.4, 958.6, 100.0)
    assert path[:, 1].max() == pytest.approx(1058.6, abs=1e-6)
    assert path[:, 1].min() <= 41.4 + 1e-9
    assert set(np.round(np.unique(path[:, 0]), 6)) >= set(np.round(xs, 6))


@pytest.mark.slow
def test_two_uavs_sweep_their_own_halves(tmp_path):
    """Flown by the world, each UAV's footprints stay in its own half (the turns aside) and
    together cover most of the area in the time a sweep needs; no plans are sent."""
    sc = with_overrides(Scenario(), {"team.strategy": "lawnmower", "run.steps": 560,
                                     "run.predictions": False})
    run_team(sc, tmp_path)
    lines = [json.loads(x) for x in (tmp_path / "steps.jsonl").read_text().splitlines()]
    g, u = sc.grid, sc.uav
    cells = np.stack(np.meshgrid(np.arange(5, 1000, 10.0), np.arange(5, 1000, 10.0)),
                     -1).reshape(-1, 2)
    seen = np.zeros((2, len(cells)), bool)
    for line in lines:
        poses = np.array(line["poses"])
        corners = footprint_corners(poses, roll_angle(np.array(line["controls"]), u.speed,
                                                      sc.world.gravity), u.altitude, u.fov)
        for j in range(2):
            seen[j] |= points_in_footprint(corners[j], cells)
    west = cells[:, 0] < 500
    assert seen[0][west].mean() > 0.95 and seen[1][~west].mean() > 0.95
    assert seen[0][~west & (cells[:, 0] > 600)].mean() < 0.02
    assert seen[1][west & (cells[:, 0] < 400)].mean() < 0.02
    # a control and a likelihood a step, no plans
    assert all(a["comms"]["sent_msgs"] == 2 * len(lines) for a in lines[-1]["agents"])
    assert all(math.isfinite(a["entropy"]) for a in lines[-1]["agents"])
    assert g.width == 1000.0
