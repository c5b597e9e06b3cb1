"""The value beyond the horizon (planner.terminal = "reach"; agents/planner.py,
agents.kernels.horizon_reach)."""

from __future__ import annotations

import itertools
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from agents import kernels
from agents.horizon import PredictedPrior
from analysis.launch.run import build_agent, run_team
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
    """The kernel's definition in plain Python: the best of eight departures and the aimed
    ones, each an arc, a leg to the edge and, after a half circle at the edge or where it
    stays inside, one back 2R aside."""
    lo_x, lo_y, hi_x, hi_y = area
    r = speed / turn_rate
    t_end = 3 * tau

    def inside(x, y):
        return lo_x <= x <= hi_x and lo_y <= y <= hi_y

    def swept(c, x, y):
        if not inside(x, y):
            return 0.0
        v = _bilinear(density, x0, y0, side, x, y) * _bilinear(claim, x0, y0, side, x, y)
        for q in range(corners.shape[1]):
            if inside_footprint(corners[c, q], x, y):
                v *= p_miss
        return v

    def leg(c, x, y, head, t):
        """Samples [(value, x, y, t)] of a straight leg until it leaves the area."""
        out, entered = [], False
        while t < t_end:
            x, y, t = x + step * math.cos(head), y + step * math.sin(head), t + step / speed
            if not inside(x, y):
                if entered:
                    break
                continue
            entered = True
            out.append((swept(c, x, y) * math.exp(-t / tau), x, y, t))
        return out, (x, y, t)

    def arc(c, x, y, head, sgn, sweep, t):
        """Value of flying ``sweep`` rad on the turn circle from (x, y, head)."""
        cx, cy = x - sgn * r * math.sin(head), y + sgn * r * math.cos(head)
        a0 = math.atan2(y - cy, x - cx)
        return sum(swept(c, cx + r * math.cos(a0 + sgn * i * step / r),
                         cy + r * math.sin(a0 + sgn * i * step / r))
                   * math.exp(-(t + i * step / speed) / tau)
                   for i in range(1, int(sweep * r / step) + 1))

    def aim_turn(px, py, psi, ax, ay, sgn):
        """Search the turn (left sgn = 1, right -1) after which the line ahead passes
        through the aim: the first root of the cross product, by bisection on a fine scan."""
        def miss(turn):
            head = psi + sgn * turn
            cx, cy = px - sgn * r * math.sin(psi), py + sgn * r * math.cos(psi)
            qx, qy = cx + sgn * r * math.sin(head), cy - sgn * r * math.cos(head)
            return math.cos(head) * (ay - qy) - math.sin(head) * (ax - qx), \
                math.cos(head) * (ax - qx) + math.sin(head) * (ay - qy)
        grid = np.linspace(0.0, 2 * math.pi, 4001)
        for a, b in itertools.pairwise(grid):
            fa, ahead = miss(a)
            fb, _ = miss(b)
            if fa == 0.0 and ahead > 0:
                return sgn * a
            if fa * fb < 0:
                for _ in range(60):
                    m = 0.5 * (a + b)
                    if miss(a)[0] * miss(m)[0] <= 0:
                        b = m
                    else:
                        a = m
                if miss(a)[1] > 0:
                    return sgn * 0.5 * (a + b)
        return None

    out = []
    for c in range(poses.shape[0]):
        px, py, psi = poses[c, -1]
        best = 0.0
        for d in range(8 + 2 * len(aims)):
            if d < 8:
                turn = (d + 1) // 2 * (math.pi / 4)
                delta = turn if d % 2 else -turn
            else:
                aim = aims[(d - 8) // 2]
                delta = aim_turn(px, py, psi, aim[0], aim[1], 1.0 if d % 2 == 0 else -1.0)
                if delta is None:
                    continue
            sgn = 1.0 if delta >= 0 else -1.0
            head = psi + delta
            cx, cy = px - sgn * r * math.sin(psi), py + sgn * r * math.cos(psi)
            ax, ay = cx + sgn * r * math.sin(head), cy - sgn * r * math.cos(head)
            v0 = arc(c, px, py, psi, sgn, abs(delta), 0.0)
            samples, (ex, ey, et) = leg(c, ax, ay, head, abs(delta) / turn_rate)
            v1 = sum(v for v, *_ in samples)
            turns = [(v1, ex - step * math.cos(head), ey - step * math.sin(head), et)]
            ok = [k for k, (_, x, y, _) in enumerate(samples)
                  if inside(x + r * math.cos(head), y + r * math.sin(head))]
            if ok:
                k = ok[-1]
                turns.append((sum(v for v, *_ in samples[:k + 1]), *samples[k][1:]))
            v2 = v1
            for uv, ux, uy, ut in turns:
                if ut + math.pi / turn_rate >= t_end:
                    continue
                for lr in (-1.0, 1.0):
                    va = arc(c, ux, uy, head, lr, math.pi, ut)
                    aside = max(2 * r, width)
                    back, _ = leg(c, ux - lr * aside * math.sin(head),
                                  uy + lr * aside * math.cos(head), head + math.pi,
                                  ut + math.pi / turn_rate)
                    v2 = max(v2, uv + va + sum(v for v, *_ in back))
            best = max(best, v0 + v2)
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


@pytest.mark.slow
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
