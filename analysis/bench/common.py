"""What the benchmarks share: timing a call (:func:`median_time`) and writing a result as
JSON (:func:`write_json`)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["median_time", "write_json"]


def median_time(fn: Callable[[], object], repeats: int, min_time: float = 0.2) -> float:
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


def write_json(result: dict, path: str | Path) -> None:
    """Write a benchmark result as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
