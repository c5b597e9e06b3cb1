"""The value beyond the horizon (planner.terminal = "reach"; agents/planner.py,
agents.kernels.horizon_reach)."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from agents import kernels
from agents.estimator import PredictedPrior
from analysis.run import build_agent, run_team
from world.footprint import inside_footprint
from world.scenario import Scenario, with_overrides

NORTH = math.pi / 2


def _bilinear(f, x0, y0, side, x, y):
    ny, nx = f.shape
    u, v = (x - x0) / side - 0.5, (y - y0) / side - 0.5
    if u < -0.5 or v < -0.5 or u > nx - 0.5 or v > ny - 0.5:
        return 0.0
    u, v = min(max(u, 0), nx - 1), min(max(v, 0), ny - 1)
    i0, j0 = min(int(v), ny - 1), min(int(u), nx - 1)
    i1, j1 = min(i0 + 1, ny - 1), min(j0 + 1, nx - 1)
    fv, fu = v - i0, u - j0
    return ((f[i0, j0] * (1 - fu) + f[i0, j1] * fu) * (1 - fv)
            + (f[i1, j0] * (1 - fu) + f[i1, j1] * fu) * fv)


def _reach_oracle(density, claim, x0, y0, side, area, poses, corners, p_miss, speed,
                  turn_rate, width, tau, step, aims):
    """The kernel's definition in plain Python: the best of eight departures, a leg to the
    edge and one back a footprint to either side."""
    lo_x, lo_y, hi_x, hi_y = area

    def leg(x, y, ch, sh, t, t_end, c):
        acc, entered = 0.0, False
        while t < t_end:
            x, y, t = x + step * ch, y + step * sh, t + step / speed
            if not (lo_x <= x <= hi_x and lo_y <= y <= hi_y):
                if entered:
                    break
                continue
            entered = True
            v = _bilinear(density, x0, y0, side, x, y) * _bilinear(claim, x0, y0, side, x, y)
            for q in range(corners.shape[1]):
                if inside_footprint(corners[c, q], x, y):
                    v *= p_miss
            acc += v * math.exp(-t / tau)
        return acc, x, y, t

    out = []
    for c in range(poses.shape[0]):
        px, py, psi = poses[c, -1]
        best = 0.0
        for d in range(8 + len(aims)):
            if d < 8:
                turn = (d + 1) // 2 * (math.pi / 4)
                head = psi + (turn if d % 2 else -turn)
            else:
                head = math.atan2(aims[d - 8][1] - py, aims[d - 8][0] - px)
                turn = abs((head - psi + math.pi) % (2 * math.pi) - math.pi)
            ch, sh = math.cos(head), math.sin(head)
            v1, x, y, t = leg(px, py, ch, sh, turn / turn_rate, 3 * tau, c)
            v2 = 0.0
            if t + math.pi / turn_rate < 3 * tau:
                for lr in (-1, 1):
                    v2 = max(v2, leg(x - step * ch - lr * width * sh, y - step * sh
                                     + lr * width * ch, -ch, -sh, t + math.pi / turn_rate,
                                     3 * tau, c)[0])
            best = max(best, v1 + v2)
        out.append(best * width * step)
    return np.array(out)


def test_reach_kernel_matches_its_definition():
    """horizon_reach equals the plain-Python definition on a lumpy density, with a claim."""
    rng = np.random.default_rng(0)
    density = rng.random((12, 15)) * 1e-6
    claim = rng.random((12, 15))
    track = build_agent(with_overrides(Scenario(), {}), 0).planner.track(
        np.array([300.0, 200.0, NORTH]), rng.uniform(-0.2, 0.2, (3, 4)))
    aims = np.array([[500.0, 100.0], [50.0, 400.0]])
    args = (density, claim, 0.0, 0.0, 40.0, 0.0, 0.0, 600.0, 480.0, track.poses,
            track.corners, 0.1, 20.0, 0.2, 82.8, 30.0, 20.0, aims)
    got = kernels.horizon_reach(*args)
    ref = _reach_oracle(density, claim, 0.0, 0.0, 40.0, (0.0, 0.0, 600.0, 480.0), track.poses,
                        track.corners, 0.1, 20.0, 0.2, 82.8, 30.0, 20.0, aims)
    np.testing.assert_allclose(got, ref, rtol=1e-9)


def _distance_after(terminal: str, seed: int) -> float:
    """One UAV starting 450 m south of a last known position, heading away from it: its
    distance from the position after 40 steps (m)."""
    sc = with_overrides(Scenario(), {"target.prior": "lkp", "target.prior_x": 750.0,
                                     "target.prior_y": 750.0, "target.prior_std": 50.0,
                                     "target.start": "prior", "planner.terminal": terminal,
                                     "team.agents": 1, "team.strategy": "independent",
                                     "team.coupling": "individual", "team.start_y": 300.0,
                                     "team.start_heading": -NORTH + 0.3, "run.steps": 40,
                                     "run.predictions": False, "seed": seed})
    with tempfile.TemporaryDirectory() as d:
        run_team(sc, d)
        last = json.loads(Path(d, "steps.jsonl").read_text().splitlines()[-1])
    x, y = last["poses"][0][:2]
    return math.hypot(x - 750.0, y - 750.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_reach_brings_a_uav_back_to_probability_beyond_its_horizon(seed):
    """Nothing is in reach of the paper's N-step cost, so the UAV wanders off (about 400 m
    away after 40 s); the reach value brings it back toward the mass."""
    assert _distance_after("reach", seed) < _distance_after("none", seed) - 100.0


def test_reach_fades_once_the_target_is_found():
    """kappa = 0 when the belief's entropy is at or below planner.terminal_entropy: the
    decision is the paper's."""
    sc = with_overrides(Scenario(), {"target.start": "fixed", "target.prior": "gaussian",
                                     "target.prior_std": 20.0, "planner.terminal": "reach",
                                     "planner.terminal_entropy": 9.5})
    core = build_agent(sc, 0)
    prior = PredictedPrior.build(core.grid, core.filter.belief, core.planner.kernel,
                                 core.planner.steps)
    assert prior.entropies()[-1] < sc.planner.terminal_entropy
    assert core.planner.terminal_weight(prior) == 0.0
    sc_none = with_overrides(sc, {"planner.terminal": "none"})
    a = build_agent(sc, 0).planner.plan(core.filter.belief, np.array([500.0, 380.0, NORTH]), 0,
                                        "individual", [], np.random.default_rng(2))
    b = build_agent(sc_none, 0).planner.plan(core.filter.belief,
                                             np.array([500.0, 380.0, NORTH]), 0, "individual",
                                             [], np.random.default_rng(2))
    np.testing.assert_array_equal(a.controls, b.controls)


def test_a_teammate_heading_somewhere_claims_it():
    """The claim field is below 1 on the strip ahead of a teammate and 1 behind it."""
    sc = with_overrides(Scenario(), {"planner.terminal": "reach"})
    core = build_agent(sc, 1)
    planner = core.planner
    prior = PredictedPrior.build(core.grid, core.filter.belief, planner.kernel, planner.steps)
    mate = planner.track(np.array([500.0, 200.0, NORTH]), np.zeros((1, planner.steps)))
    claim = planner.claims(prior, [(mate, mate.corners)])
    _, cxs, cys, _ = planner._coarse(prior)
    ahead = claim[np.argmin(np.abs(cys - 500.0)), np.argmin(np.abs(cxs - 500.0))]
    behind = claim[np.argmin(np.abs(cys - 50.0)), np.argmin(np.abs(cxs - 500.0))]
    aside = claim[np.argmin(np.abs(cys - 500.0)), np.argmin(np.abs(cxs - 900.0))]
    assert ahead < 0.5 and behind == pytest.approx(1.0) and aside > 0.99
