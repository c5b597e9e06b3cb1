"""The compute benchmarks, in one process.

``searchtrack bench filter``: one predict + update + entropy step of the grid filter, on a
single belief and per belief on a batch, beside the floor of one elementwise multiply-and-sum
over the same array. ``searchtrack bench planner``: plan decisions against the horizon, the
fast cost estimator against its NumPy twin and the Monte-Carlo reference, and peak memory.
"""

from __future__ import annotations

import os
import time

import numpy as np

from agents.filter import entropy, normalize, predict, random_walk_kernel, update
from agents.grid import Grid
from analysis.bench.common import median_time
from world.footprint import footprint_corners
from world.sensors import BearingSensor

__all__ = ["bench_filter", "bench_planner", "format_filter_table", "format_planner_table"]


def bench_filter(sizes: tuple[int, ...] = (128, 200, 256), batch: int = 64,
                 repeats: int = 7, seed: int = 0) -> dict:
    """Time the filter step (predict + update + entropy); returns ``{"rows": [...], "cores":
    n}`` with times in µs.

    Per grid size: the compiled step of one belief (:meth:`GridFilter.step`) and its NumPy
    reference (:func:`predict`, :func:`update`, :func:`entropy`), with their agreement (the
    largest difference of the posteriors and of the entropies); the NumPy step per belief
    of a batch; what an agent does with one observation (a cell-averaged bearing detection
    on its footprint's box, fused, the entropy, the prediction to the next step); and the
    floor: one elementwise multiply-and-sum over the grid."""
    from agents.filter import GridFilter, cell_likelihood_box
    from world.target import RandomWalk

    rng = np.random.default_rng(seed)
    sensor = BearingSensor()
    rows = []
    for n in sizes:
        grid = Grid(nx=n, ny=n, cell=5.0)
        kernel = random_walk_kernel(10.0, grid.cell)
        centre = np.array([grid.xs.mean(), grid.ys.mean(), 0.3])
        corners = footprint_corners(centre, 0.1, 100.0, np.pi / 4)
        z = float(sensor.measurement(centre, grid.points[[grid.nx * n // 2 + n // 3]])[0])
        lik = sensor.likelihood(z, centre, corners, grid.points).reshape(grid.shape)
        lik = np.maximum(lik, 1e-3)     # keep mass everywhere: time the step, not a collapse
        single = normalize(rng.random(grid.shape))
        many = normalize(rng.random((batch, *grid.shape)))
        filt = GridFilter(grid, RandomWalk(10.0), single)
        box = cell_likelihood_box(sensor, z, centre, corners, grid)

        def step(p, lik=lik, kernel=kernel, area=grid.cell_area):
            post, _ = update(predict(p, kernel), [lik])
            return post, entropy(post, area)

        def fast(f=filt, p=single, lik=lik):
            f.belief = p
            return f.step(lik)

        def agent(f=filt, p=single, box=box):
            f.belief = p
            f.update_boxes([box])
            h = f.entropy()
            f.predict()
            return h

        ref_post, ref_h = step(single)
        h_fast = fast()
        t_fast = median_time(fast, repeats)
        t_single = median_time(lambda p=single, f=step: f(p), repeats)
        t_batch = median_time(lambda p=many, f=step: f(p), repeats) / batch
        t_agent = median_time(agent, repeats)
        t_floor = median_time(lambda p=single, lik=lik: (p * lik).sum(), repeats)
        rows.append({"grid": f"{n}x{n}", "cells": n * n, "step_us": t_fast * 1e6,
                     "numpy_step_us": t_single * 1e6,
                     "batch_step_us_per_belief": t_batch * 1e6,
                     "agent_step_us": t_agent * 1e6, "floor_us": t_floor * 1e6,
                     "step_over_floor": t_fast / t_floor,
                     "numpy_over_floor": t_single / t_floor,
                     "batch_over_single": t_batch / t_single,
                     "agreement": {"posterior_max_abs": float(np.abs(filt.belief
                                                                     - ref_post).max()),
                                   "entropy_abs": abs(float(h_fast) - float(ref_h))}})
    return {"benchmark": "filter", "batch": batch, "rows": rows, "cores": os.cpu_count()}


def format_filter_table(result: dict) -> str:
    """The filter benchmark as an aligned text table."""
    head = (f"{'grid':>9} {'step [us]':>10} {'step/floor':>11} {'numpy [us]':>11} "
            f"{'numpy/floor':>12} {'batch/belief [us]':>18} {'agent obs [us]':>15} "
            f"{'floor [us]':>11} {'|dH| [nats]':>12}")
    lines = [f"grid filter: predict + update + entropy, compiled and NumPy (batch of "
             f"{result['batch']}; {result['cores']} cores)", head]
    for r in result["rows"]:
        lines.append(f"{r['grid']:>9} {r['step_us']:>10.1f} {r['step_over_floor']:>11.2f} "
                     f"{r['numpy_step_us']:>11.1f} {r['numpy_over_floor']:>12.2f} "
                     f"{r['batch_step_us_per_belief']:>18.1f} {r['agent_step_us']:>15.1f} "
                     f"{r['floor_us']:>11.1f} {r['agreement']['entropy_abs']:>12.1e}")
    return "\n".join(lines)


def _bench_planner_setup(horizon: int):
    """A planner on the default scenario with the given horizon, and two belief states."""
    from dataclasses import replace

    from agents.planner import RecedingHorizonPlanner
    from comms.messages import Plan
    from world.scenario import Scenario

    sc = Scenario()
    planner = RecedingHorizonPlanner.from_scenario(sc, replace(sc.planner, horizon=horizon))
    grid = planner.grid
    gx, gy = np.meshgrid(grid.xs, grid.ys)
    track = np.exp(-0.5 * ((gx - 500.0) ** 2 + (gy - 520.0) ** 2) / 30.0**2)
    states = {"search": (np.full(grid.shape, 1.0 / grid.points.shape[0]),
                         np.array([450.0, 400.0, np.pi / 2])),
              "track": (track / track.sum(), np.array([470.0, 400.0, np.pi / 2]))}
    mate_pose = np.array([560.0, 420.0, np.pi / 2])
    mate = planner.track(mate_pose, np.zeros((1, planner.steps)))
    teammate = Plan(step=0, agent=1, round=0, controls=np.zeros(planner.steps),
                    poses=mate.poses[0], corners=mate.corners[0], individual_cost=0.0,
                    sensor=planner.spec)
    return planner, states, teammate


def _bench_mcts(horizons: tuple[int, ...], decisions: int, rng) -> list[dict]:
    """MCTS rows: decisions at horizon N with the tree carried from step to step (the UAV
    flies each decision's first turn rate over an unchanged belief), at the coordinate
    search's evaluation budget: plan time, evaluations per second, tree reuse hit rate."""
    from agents.planner import make_optimiser

    rows = []
    for n in horizons:
        planner, states, mate = _bench_planner_setup(n)
        planner.optimiser = make_optimiser(planner.params, planner.uav.max_turn_rate, "mcts")
        per_state, evals, secs, hits, tries = {}, 0, 0.0, 0, 0
        for name, (belief, pose) in states.items():
            times, tree, previous = [], None, None
            for _ in range(max(1, decisions // 2)):
                ctx = planner.begin(belief, pose, rng)
                if tree is not None:
                    tree.advance(float(previous[0]))
                    ctx.tree = tree
                d = planner.plan(belief, pose, 0, "bound", [mate], rng, context=ctx)
                times.append(d.seconds)
                evals += d.evaluations
                secs += d.seconds
                tree, previous = ctx.tree, d.controls
                pose = planner.track(pose, np.array([[d.controls[0], 0.0]])).poses[0, 1]
            per_state[name] = float(np.median(times) * 1e3)
            hits, tries = hits + tree.reuses, tries + tree.advances
        rows.append({"horizon": n, "search_ms": per_state["search"],
                     "track_ms": per_state["track"],
                     "plan_ms": float(np.median([per_state["search"], per_state["track"]])),
                     "evaluations": planner.params.budget,
                     "evals_per_s": evals / secs if secs > 0 else float("nan"),
                     "reuse_rate": hits / tries if tries else float("nan"),
                     "levels": planner.params.mcts_levels})
    return rows


def bench_planner(horizons: tuple[int, ...] = (1, 2, 3, 4, 6, 8), decisions: int = 8,
                  seed: int = 0, mcts_horizons: tuple[int, ...] = (3, 6, 10)) -> dict:
    """Time plan decisions (coupling ``bound``, one teammate) on the default 200 x 200 grid,
    half in search (uniform belief) and half in tracking; the tree search at the same
    evaluation budget (``mcts_horizons``); the fast estimator against the reference at equal
    sampled histories; peak memory. Times in ms."""
    import resource
    import tracemalloc

    from agents.estimator import expected_entropy_reference

    rows = []
    rng = np.random.default_rng(seed)
    for n in horizons:
        planner, states, mate = _bench_planner_setup(n)
        per_state = {}
        for name, (belief, pose) in states.items():
            times = []
            for _ in range(max(1, decisions // 2)):
                d = planner.plan(belief, pose, 0, "bound", [mate], rng)
                times.append(d.seconds)
            per_state[name] = float(np.median(times) * 1e3)
        both = [per_state["search"], per_state["track"]]
        rows.append({"horizon": n, "search_ms": per_state["search"],
                     "track_ms": per_state["track"], "plan_ms": float(np.median(both)),
                     "evaluations": planner.params.budget})

    # fast vs reference, N = 3, tracking state, equal sampled histories per candidate
    planner, states, mate = _bench_planner_setup(3)
    belief, pose = states["track"]
    from agents.bound import horizon_bound, horizon_bound_numpy
    from agents.estimator import expected_entropy
    from agents.estimator_numpy import expected_entropy_numpy
    from agents.horizon import PredictedPrior

    t_steps = planner.steps
    cands = np.linspace(-0.2, 0.2, planner.params.budget)[:, None] * np.ones(t_steps)
    tracks = planner.track(pose, cands)
    draws = planner.draws(rng, 0)["own"]
    k = draws.samples                      # histories per first-detection step
    prior = PredictedPrior.build(planner.grid, belief, planner.kernel, t_steps)

    def fast():
        expected_entropy(PredictedPrior.build(planner.grid, belief, planner.kernel, t_steps),
                         [tracks], draws)

    t_fast = median_time(fast, 3, 0.5) / len(cands)
    t_numpy = median_time(lambda: expected_entropy_numpy(prior, [tracks], draws), 3,
                           0.5) / len(cands)
    one = planner.track(pose, cands[:1])
    histories = k * t_steps
    t0 = time.perf_counter()
    expected_entropy_reference(planner.grid, belief, planner.kernel, [one], rng, histories)
    t_ref = time.perf_counter() - t0
    # agreement of the kernels with their NumPy references on these inputs, per candidate
    # (the NumPy estimator sizes a batch's windows for the largest, so one at a time)
    fast_j = expected_entropy(prior, [tracks], draws)
    ref_j = np.array([expected_entropy_numpy(prior, [planner.track(pose, c[None])], draws)[0]
                      for c in cands])
    view = planner.teammate_views([mate], 0)[0]
    bound_fast = horizon_bound(prior, tracks, view[1])
    bound_ref = horizon_bound_numpy(prior, tracks, view[1])
    agreement = {"estimator_max_rel": float(np.max(np.abs(fast_j - ref_j) / np.abs(ref_j))),
                 "bound_max_abs_nats": float(np.max(np.abs(bound_fast - bound_ref))),
                 "candidates": len(cands)}

    planner, states, mate = _bench_planner_setup(3)
    tracemalloc.start()
    for belief, pose in states.values():
        planner.plan(belief, pose, 0, "bound", [mate], rng)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    plan_ms = {str(r["horizon"]): r["plan_ms"] for r in rows}
    out = {"benchmark": "planner", "rows": rows, "plan_ms": plan_ms,
           "fast_eval_ms": t_fast * 1e3, "numpy_eval_ms": t_numpy * 1e3,
           "reference_eval_ms": t_ref * 1e3, "speedup_vs_reference": t_ref / t_fast,
           "speedup_vs_numpy": t_numpy / t_fast, "histories_per_eval": histories,
           "agreement": agreement, "peak_mb": rss, "traced_peak_mb": peak / 2**20,
           "cores": os.cpu_count()}
    if "8" in plan_ms and "3" in plan_ms:
        out["plan_ratio_8_over_3"] = plan_ms["8"] / plan_ms["3"]
    if mcts_horizons:
        out["mcts_rows"] = _bench_mcts(mcts_horizons, decisions, rng)
        by_n = {r["horizon"]: r["plan_ms"] for r in out["mcts_rows"]}
        if 6 in by_n and "3" in plan_ms:
            out["mcts6_over_coordinate3"] = by_n[6] / plan_ms["3"]
    return out


def format_planner_table(result: dict) -> str:
    """The planner benchmark as text."""
    lines = [f"plan decision time, coupling 'bound' with one teammate, default 200x200 grid "
             f"({result['cores']} cores; one process)",
             f"{'N':>3} {'search [ms]':>12} {'track [ms]':>11} {'median [ms]':>12} "
             f"{'evals':>6}"]
    for r in result["rows"]:
        lines.append(f"{r['horizon']:>3} {r['search_ms']:>12.1f} {r['track_ms']:>11.1f} "
                     f"{r['plan_ms']:>12.1f} {r['evaluations']:>6}")
    lines.append(f"cost evaluation (N = 3, {result['histories_per_eval']} sampled histories): "
                 f"fast {result['fast_eval_ms']:.2f} ms, its NumPy twin "
                 f"{result['numpy_eval_ms']:.2f} ms, the Monte-Carlo reference "
                 f"{result['reference_eval_ms']:.1f} ms -> {result['speedup_vs_reference']:.0f}x")
    if "plan_ratio_8_over_3" in result:
        lines.append(f"N = 8 against N = 3: {result['plan_ratio_8_over_3']:.2f}x")
    if result.get("mcts_rows"):
        lines.append(f"MCTS at the same budget ({result['mcts_rows'][0]['levels']} levels, the "
                     f"tree carried from step to step)")
        lines.append(f"{'N':>3} {'search [ms]':>12} {'track [ms]':>11} {'median [ms]':>12} "
                     f"{'evals':>6} {'evals/s':>8} {'reuse':>6}")
        for r in result["mcts_rows"]:
            lines.append(f"{r['horizon']:>3} {r['search_ms']:>12.1f} {r['track_ms']:>11.1f} "
                         f"{r['plan_ms']:>12.1f} {r['evaluations']:>6} {r['evals_per_s']:>8.0f} "
                         f"{r['reuse_rate']:>6.2f}")
        if "mcts6_over_coordinate3" in result:
            lines.append(f"MCTS at N = 6 against the coordinate search at N = 3: "
                         f"{result['mcts6_over_coordinate3']:.2f}x")
    a = result["agreement"]
    lines.append(f"kernels vs NumPy on {a['candidates']} candidates: estimator "
                 f"{a['estimator_max_rel']:.1e} relative, bound {a['bound_max_abs_nats']:.1e} "
                 f"nats")
    lines.append(f"peak memory: {result['peak_mb']:.0f} MB RSS of this process, "
                 f"{result['traced_peak_mb']:.0f} MB allocated by a decision")
    return "\n".join(lines)
