"""``searchtrack bench cluster``: what placing the agents on Dask workers costs a team's
start-up (issue 27).

The same run over Zenoh, its agents started by the orchestrator on this host and then by
``--executor dask://...`` on a Dask cluster's workers, in turn, ``pairs`` times: the start-up
of each (``summary.json``'s ``startup_s``: from the orchestrator's start to the world's first
step, the agents' interpreters, kernels and Zenoh sessions included; through Dask also the
connection to the scheduler, the check of the workers' versions, and a task per agent), the
whole command's wall time, the ratio pair by pair and its median, and whether every run's
``steps.jsonl`` is byte for byte the first plain run's. Without ``executor`` the benchmark
starts a cluster of its own on loopback: a ``dask scheduler`` and ``workers`` ``dask worker``
processes, each with a thread per agent, and stops it afterwards.
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["bench_cluster", "format_cluster_table", "loopback_cluster"]


@contextmanager
def loopback_cluster(workers: int = 2, nthreads: int = 8):
    """A Dask scheduler and ``workers`` workers as real processes on 127.0.0.1 (no
    dashboard): yields the ``dask://127.0.0.1:PORT`` address; stopped on exit."""
    from analysis.launch.orchestrator import free_port

    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    port = free_port()
    procs = [subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    address = f"tcp://127.0.0.1:{port}"
    try:
        for i in range(workers):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads",
                 str(nthreads), "--no-dashboard", "--name", f"bench{i}", "--host",
                 "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(workers, timeout=60)
        yield f"dask://127.0.0.1:{port}"
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _one(sc, out: Path, executor: str | None) -> dict:
    from analysis.launch.orchestrator import run_distributed

    t0 = time.perf_counter()
    code, summary = run_distributed(sc, out, printer=lambda s: None, plot=False,
                                    executor=executor)
    wall = time.perf_counter() - t0
    if code != 0:
        raise RuntimeError(f"the run in {out} failed with exit code {code}")
    return {"wall_s": wall, "startup_s": summary["startup_s"], "loop_s": summary["loop_s"]}


def bench_cluster(agents: int = 16, steps: int = 3, pairs: int = 3, seed: int = 0,
                  executor: str | None = None, workers: int = 2) -> dict:
    """The table's figures (module docstring) for a team of ``agents`` UAVs in the default
    scenario (``steps`` steps, the seed ``seed``), on ``executor`` or a loopback cluster of
    ``workers`` workers."""
    from world.scenario import Scenario, with_overrides

    if executor is not None and not re.fullmatch(r"dask://[^:]+:\d+", executor):
        raise ValueError(f"executor = {executor!r}: must be dask://HOST:PORT")
    sc = with_overrides(Scenario(), {"team.agents": agents, "run.steps": steps,
                                     "seed": seed})

    def measure(address: str) -> dict:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            _one(sc, tmp / "warm", None)             # the kernels warm here
            _one(sc, tmp / "warm_dask", address)     # and on the workers
            plain, dask = [], []
            for i in range(pairs):
                plain.append(_one(sc, tmp / f"p{i}", None))
                dask.append(_one(sc, tmp / f"d{i}", address))
            first = (tmp / "p0" / "steps.jsonl").read_bytes()
            same = all((tmp / f"{k}{i}" / "steps.jsonl").read_bytes() == first
                       for i in range(pairs) for k in "pd")
        ratios = [d["startup_s"] / p["startup_s"] for p, d in zip(plain, dask, strict=True)]
        return {"agents": agents, "steps": steps, "pairs": pairs,
                "executor": executor or f"loopback, {workers} workers",
                "plain_startup_s": [p["startup_s"] for p in plain],
                "dask_startup_s": [d["startup_s"] for d in dask],
                "plain_wall_s": [p["wall_s"] for p in plain],
                "dask_wall_s": [d["wall_s"] for d in dask],
                "plain_loop_s": [p["loop_s"] for p in plain],
                "dask_loop_s": [d["loop_s"] for d in dask],
                "startup_ratio": ratios,
                "plain_startup_median_s": statistics.median(p["startup_s"] for p in plain),
                "dask_startup_median_s": statistics.median(d["startup_s"] for d in dask),
                "startup_ratio_median": statistics.median(ratios),
                "startup_ratio_min": min(ratios), "startup_ratio_max": max(ratios),
                "wall_ratio_median": statistics.median(
                    d["wall_s"] / p["wall_s"] for p, d in zip(plain, dask, strict=True)),
                "identical_logs": same}

    if executor is not None:
        row = measure(executor)
    else:
        with loopback_cluster(workers, nthreads=agents) as address:
            row = measure(address)
    return {"benchmark": "cluster", "rows": [row], "cores": os.cpu_count()}


def format_cluster_table(result: dict) -> str:
    lines = [f"team start-up on one host and through Dask ({result['cores']} cores here); "
             "start-up: the orchestrator's start to the world's first step",
             f"{'agents':>6} {'steps':>5} {'pairs':>5} {'one host [s]':>12} {'Dask [s]':>9} "
             f"{'ratio, median (range)':>22} {'wall ratio':>10} {'logs identical':>14}  "
             "cluster"]
    for r in result["rows"]:
        lines.append(f"{r['agents']:>6} {r['steps']:>5} {r['pairs']:>5} "
                     f"{r['plain_startup_median_s']:>12.2f} {r['dask_startup_median_s']:>9.2f} "
                     f"{r['startup_ratio_median']:>8.3f} ({r['startup_ratio_min']:.3f}-"
                     f"{r['startup_ratio_max']:.3f}) {r['wall_ratio_median']:>10.3f} "
                     f"{r['identical_logs']!s:>14}  {r['executor']}")
    return "\n".join(lines)
