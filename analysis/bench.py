"""Benchmarks (never tests): they print a table and can write JSON.

``searchtrack bench filter``: one predict + update + entropy step of the grid filter, on a
single belief and per belief on a batch, beside the floor of one elementwise multiply-and-sum
over the same array.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.filter import entropy, normalize, predict, random_walk_kernel, update
from agents.grid import Grid
from world.footprint import footprint_corners
from world.sensors import BearingSensor

__all__ = ["bench_filter", "format_filter_table", "write_json"]


def _median_time(fn: Callable[[], object], repeats: int, min_time: float = 0.2) -> float:
    """Median wall time of ``fn`` [s] over ``repeats`` timed rounds, each long enough to time."""
    fn()  # warm up
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    inner = max(1, int(min_time / repeats / once))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return float(np.median(samples))


def bench_filter(sizes: tuple[int, ...] = (128, 200, 256), batch: int = 64,
                 repeats: int = 7, seed: int = 0) -> dict:
    """Time the filter step; returns ``{"rows": [...], "cores": n}`` with times in µs."""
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

        def step(p, lik=lik, kernel=kernel, area=grid.cell_area):
            post, _ = update(predict(p, kernel), [lik])
            return entropy(post, area)

        t_single = _median_time(lambda p=single, f=step: f(p), repeats)
        t_batch = _median_time(lambda p=many, f=step: f(p), repeats) / batch
        t_floor = _median_time(lambda p=single, lik=lik: (p * lik).sum(), repeats)
        rows.append({"grid": f"{n}x{n}", "cells": n * n, "step_us": t_single * 1e6,
                     "batch_step_us_per_belief": t_batch * 1e6, "floor_us": t_floor * 1e6,
                     "step_over_floor": t_single / t_floor,
                     "batch_over_single": t_batch / t_single})
    return {"benchmark": "filter", "batch": batch, "rows": rows, "cores": os.cpu_count()}


def format_filter_table(result: dict) -> str:
    """The filter benchmark as an aligned text table."""
    head = (f"{'grid':>9} {'step [us]':>10} {'batch/belief [us]':>18} {'floor [us]':>11} "
            f"{'step/floor':>11} {'batch/single':>13}")
    lines = [f"grid filter: predict + update + entropy (batch of {result['batch']}; "
             f"{result['cores']} cores)", head]
    for r in result["rows"]:
        lines.append(f"{r['grid']:>9} {r['step_us']:>10.1f} {r['batch_step_us_per_belief']:>18.1f} "
                     f"{r['floor_us']:>11.1f} {r['step_over_floor']:>11.2f} "
                     f"{r['batch_over_single']:>13.2f}")
    return "\n".join(lines)


def write_json(result: dict, path: str | Path) -> None:
    """Write a benchmark result as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
