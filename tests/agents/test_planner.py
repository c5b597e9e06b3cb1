"""Tests of the receding-horizon planner (agents/planner.py, Eq. 3, 5, 9-11, 23; Fig. 3, 6-8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.estimator import expected_entropy
from agents.grid import Grid
from agents.horizon import Draws, PredictedPrior
from agents.planner import RecedingHorizonPlanner
from comms.messages import Plan
from world.footprint import footprint_corners
from world.kinematics import roll_angle, rollout
from world.scenario import Scenario, with_overrides

NORTH = math.pi / 2
SMALL = {"grid.width": 300.0, "grid.height": 300.0, "run.steps": 5, "planner.budget": 8,
         "planner.samples": 2, "team.agents": 2, "target.start": "fixed",
         "target.start_x": 150.0, "target.start_y": 150.0, "team.start_y": 60.0}


# --- helpers -----------------------------------------------------------------------------------

def _scenario(**overrides) -> Scenario:
    return with_overrides(Scenario(), {**SMALL, **overrides})


def _planner(sc: Scenario) -> RecedingHorizonPlanner:
    """A planner built as AgentCore builds it."""
    return RecedingHorizonPlanner.from_scenario(sc)


def _blob(grid: Grid, cx: float, cy: float, std: float) -> np.ndarray:
    g = np.exp(-0.5 * ((grid.xs[None, :] - cx) ** 2 + (grid.ys[:, None] - cy) ** 2) / std**2)
    return g / g.sum()


def _teammate_plan(planner: RecedingHorizonPlanner, belief, pose, controls, agent=1,
                   step=0, rnd=0, seed=99) -> Plan:
    """A teammate's Plan with its own J_m estimated on the same belief."""
    controls = np.asarray(controls, dtype=float)
    track = planner.track(pose, controls[None])
    prior = PredictedPrior.build(planner.grid, belief, planner.kernel, planner.steps)
    cost = float(expected_entropy(prior, [track], Draws.draw(
        np.random.default_rng(seed), planner.steps, planner.params.samples, 1)).sum())
    return Plan(step=step, agent=agent, round=rnd, controls=controls, poses=track.poses[0],
                corners=track.corners[0], individual_cost=cost, sensor=planner.spec)


# --- the track model ---------------------------------------------------------------------------

def test_track_follows_kinematics_and_rolled_footprints():
    """Observation t is at the pose after u_0 .. u_{t-1}, its footprint rolled by u_t."""
    sc = _scenario()
    planner = _planner(sc)
    pose = np.array([100.0, 60.0, NORTH])
    controls = np.array([[0.0, 0.1, -0.2, 0.2], [0.2, 0.2, 0.2, 0.2], [0.5, -0.5, 0.0, 0.0]])
    track = planner.track(pose, controls)
    clipped = np.clip(controls, -sc.uav.max_turn_rate, sc.uav.max_turn_rate)
    later = rollout(pose, clipped[:, :-1], sc.uav.speed, sc.world.dt, sc.uav.max_turn_rate)
    np.testing.assert_allclose(track.poses[:, 0], np.broadcast_to(pose, (3, 3)))
    np.testing.assert_allclose(track.poses[:, 1:], later)
    roll = roll_angle(clipped, sc.uav.speed, sc.world.gravity)
    np.testing.assert_allclose(track.corners, footprint_corners(track.poses, roll,
                                                                sc.uav.altitude, sc.uav.fov))


# --- the optimiser -----------------------------------------------------------------------------

@pytest.mark.parametrize("budget", [1, 8, 23], ids=["budget-1", "budget-8", "budget-23"])
@pytest.mark.parametrize("coupling", ["individual", "bound", "joint"])
def test_plan_respects_turn_bound_length_and_budget(coupling, budget):
    """Plans hold horizon + 1 turn rates within ±max_turn_rate, using at most the budget."""
    sc = _scenario(**{"planner.budget": budget, "planner.samples": 4})
    planner = _planner(sc)
    belief = _blob(planner.grid, 150.0, 140.0, 20.0)
    pose = np.array([120.0, 80.0, NORTH])
    mate = _teammate_plan(planner, belief, (180.0, 80.0, NORTH), [0.1, 0.0, -0.1, 0.0])
    dec = planner.plan(belief, pose, 0, coupling, [mate], np.random.default_rng(0),
                       previous=np.array([0.2, 0.1, 0.0, -0.1]))
    umax = sc.uav.max_turn_rate
    assert dec.controls.shape == (sc.planner.horizon + 1,)
    assert np.all(np.abs(dec.controls) <= umax + 1e-12)
    assert 1 <= dec.evaluations <= budget
    assert np.isfinite(dec.objective) and np.isfinite(dec.individual_cost)
    track = planner.track(pose, dec.controls[None])
    np.testing.assert_allclose(dec.poses, track.poses[0])
    np.testing.assert_allclose(dec.corners, track.corners[0])


def test_plan_is_deterministic_for_a_seed():
    """The same rng seed gives the same decision (controls, objective, evaluations)."""
    sc = _scenario(**{"planner.budget": 20, "planner.samples": 4})
    planner = _planner(sc)
    belief = _blob(planner.grid, 150.0, 140.0, 20.0)
    pose = np.array([120.0, 80.0, NORTH])
    mate = _teammate_plan(planner, belief, (180.0, 80.0, NORTH), [0.0] * 4)
    runs = [planner.plan(belief, pose, 0, "bound", [mate], np.random.default_rng(7))
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].controls, runs[1].controls)
    assert runs[0].objective == runs[1].objective
    assert runs[0].evaluations == runs[1].evaluations


def test_candidates_in_bounds_with_seed_and_shifted_previous():
    """The global set is within bounds and holds the proportional seed and the shifted plan."""
    sc = _scenario()
    planner = _planner(sc)
    belief = _blob(planner.grid, 60.0, 200.0, 10.0)        # ahead and to the left
    pose = np.array([150.0, 60.0, NORTH])
    previous = np.array([0.2, 0.1, -0.1, 0.05])
    cands = planner.candidates(pose, belief, previous)
    assert cands.shape[1] == planner.steps
    assert np.all(np.abs(cands) <= sc.uav.max_turn_rate)
    seed = planner.proportional_seed(pose, belief)
    assert seed[0] > 0                                        # turn left toward the mass
    assert np.any(np.all(np.isclose(cands, seed), axis=1))
    assert np.any(np.all(np.isclose(cands, [0.1, -0.1, 0.05, 0.05]), axis=1))
    mirrored = _blob(planner.grid, 240.0, 200.0, 10.0)
    assert planner.proportional_seed(pose, mirrored)[0] < 0


def test_objective_rejects_unknown_coupling():
    """An unknown coupling mode raises ValueError."""
    sc = _scenario()
    planner = _planner(sc)
    belief = _blob(planner.grid, 150.0, 140.0, 20.0)
    ctx = planner.begin(belief, np.array([150.0, 80.0, NORTH]), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"coupling must be one of .* got 'telepathy'"):
        planner.objective(ctx, "telepathy")
    with pytest.raises(ValueError, match=r"coupling must be one of .* got 'telepathy'"):
        planner.plan(belief, ctx.pose, 0, "telepathy", [], np.random.default_rng(0))


def test_bound_objective_is_individual_plus_nonnegative_coupling():
    """'bound' = J_q + sum_t w_t Î_t with a non-negative coupling; alone it is J_q."""
    sc = _scenario(**{"planner.samples": 8})
    planner = _planner(sc)
    belief = _blob(planner.grid, 150.0, 140.0, 20.0)
    pose = np.array([135.0, 90.0, NORTH])
    mate = _teammate_plan(planner, belief, (165.0, 90.0, NORTH), [0.0] * 4)
    ctx = planner.begin(belief, pose, np.random.default_rng(1))
    controls = np.array([[0.0] * 4, [0.2] * 4, [-0.2] * 4])
    bound = planner.objective(ctx, "bound", [mate], 0).parts(ctx, controls)
    alone = planner.objective(ctx, "individual", [mate], 0).parts(ctx, controls)
    assert list(alone) == ["individual", "value"]          # the teammate ignored
    np.testing.assert_array_equal(bound["individual"], alone["value"])
    assert np.all(bound["coupling"] > 0)
    np.testing.assert_array_equal(bound["value"], bound["individual"] + bound["coupling"])


# --- Fig. 3: two symmetric locally optimal paths around a stationary target ----------------

@pytest.mark.parametrize(("distance", "horizon"), [(150.0, 4), (120.0, 3)],
                         ids=["150m-N4", "120m-N3"])
def test_fig3_left_and_right_seeds_give_mirror_plans(distance, horizon):
    """From slight-left and slight-right seeds the planner finds mirror-image plans, both
    cheaper than flying straight at the target (the cost is not convex, Fig. 3)."""
    sc = with_overrides(Scenario(), {"grid.width": 400.0, "grid.height": 300.0,
                                     "target.q": 0.0, "team.agents": 1,
                                     "planner.horizon": horizon, "planner.budget": 40,
                                     "planner.samples": 64})
    planner = _planner(sc)
    yc = 150.0                                      # the grid's centre line (cell boundary)
    pose = np.array([60.0, yc, 0.0])                # heading +x along the centre line
    belief = _blob(planner.grid, 60.0 + distance, yc, 10.0)
    np.testing.assert_allclose(belief, belief[::-1])  # the set-up is exactly symmetric
    steps = horizon + 1
    seed = 3
    left, right = (planner.plan(belief, pose, 0, "individual", [], np.random.default_rng(seed),
                                start=np.full((1, steps), s * 0.05)) for s in (1.0, -1.0))
    assert left.controls[0] > 0 > right.controls[0]
    assert np.all(left.controls >= 0) and np.all(right.controls <= 0)
    np.testing.assert_allclose(left.controls, -right.controls, atol=0.05 + 1e-9)
    # the three plans on the decision's own common random numbers, by the objective the
    # decisions minimised
    ctx = planner.begin(belief, pose, np.random.default_rng(seed))
    plans = np.array([left.controls, right.controls, np.zeros(steps)])
    cost = planner.objective(ctx, "individual")(ctx, plans)
    np.testing.assert_allclose(cost[:2], [left.objective, right.objective], rtol=1e-9)
    assert cost[0] < cost[2] - 0.1
    assert cost[1] < cost[2] - 0.1
    np.testing.assert_allclose(cost[0], cost[1], atol=0.05)


# --- predicted team costs (Fig. 6-8) -----------------------------------------------------------

@pytest.mark.parametrize(("separation", "extension"),
                         [(30.0, "cumulative"), (60.0, "cumulative"), (30.0, "per_step")],
                         ids=["overlap-30m-cumulative", "overlap-60m-cumulative",
                              "overlap-30m-per-step"])
def test_predictions_bound_dominates_joint(separation, extension):
    """With overlapping footprints C + J_1 + J_2 + coupling bound >= the joint estimate (MC
    tolerance), and the individual prediction (no coupling) <= the bound prediction."""
    sc = _scenario(**{"planner.horizon": 3, "planner.samples": 64,
                      "planner.coupling_extension": extension})
    planner = _planner(sc)
    belief = _blob(planner.grid, 150.0, 140.0, 15.0)
    pose_a = np.array([150.0 - separation / 2, 100.0, NORTH])
    pose_b = (150.0 + separation / 2, 100.0, NORTH)
    controls = np.zeros(planner.steps)
    mate = _teammate_plan(planner, belief, pose_b, controls)
    preds = [planner.predictions(belief, pose_a, 0, controls, [mate], np.random.default_rng(s))
             for s in range(5)]
    values = {k: np.array([p[k] for p in preds]) for k in ("individual", "bound", "joint")}
    print(f"\n[{separation:g} m, {extension}] " + ", ".join(
        f"{k} = {v.mean():.3f} ± {v.std():.3f}" for k, v in values.items())
        + f", coupling = {preds[0]['coupling']:.3f}")
    prior = PredictedPrior.build(planner.grid, belief, planner.kernel, planner.steps)
    for p in preds:
        np.testing.assert_allclose(p["C"], -float(prior.entropies().sum()))
        np.testing.assert_allclose(p["individual"], p["C"] + p["J_own"] + mate.individual_cost)
        assert p["coupling"] > 0
        np.testing.assert_allclose(p["bound"], p["individual"] + p["coupling"])
    gap = values["bound"] - values["joint"]
    tol = 4.0 * gap.std(ddof=1) / math.sqrt(len(gap)) + 0.05
    assert gap.mean() >= -tol
    assert np.all(values["individual"] <= values["bound"])
