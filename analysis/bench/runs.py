"""The end-to-end benchmarks: whole runs and studies.

``searchtrack bench run``: the default scenario over Zenoh (processes) and in memory (one
process) per team size, wall time and sim-time / wall-time. ``searchtrack bench study``: a
study's throughput, runs per hour, per transport and worker count.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

__all__ = ["bench_run", "bench_study", "format_run_table", "format_study_table"]


def bench_run(teams: tuple[int, ...] = (2, 4, 8), steps: int = 40, seed: int = 0) -> dict:
    """The default scenario end to end, over Zenoh (processes) and in memory (one process),
    for each team size; wall time, overhead and sim-time / wall-time."""
    import tempfile

    from analysis.launch.orchestrator import run_distributed
    from analysis.launch.run import run_team
    from world.scenario import Scenario, with_overrides

    rows = []
    for m in teams:
        sc = with_overrides(Scenario(), {"team.agents": m, "run.steps": steps, "seed": seed})
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            mem = run_team(sc, Path(tmp) / "memory")
            t_mem = time.perf_counter() - t0
            t0 = time.perf_counter()
            code, zen = run_distributed(sc, Path(tmp) / "zenoh", printer=lambda s: None)
            t_zen = time.perf_counter() - t0
            same = ((Path(tmp) / "memory" / "steps.jsonl").read_bytes()
                    == (Path(tmp) / "zenoh" / "steps.jsonl").read_bytes())
        if code != 0:
            raise RuntimeError(f"the Zenoh run of {m} agents failed with exit code {code}")
        sim = steps * sc.world.dt
        rows.append({"agents": m, "steps": steps, "memory_s": t_mem, "zenoh_s": t_zen,
                     "overhead_pct": 100 * (t_zen / t_mem - 1), "realtime_x_zenoh": sim / t_zen,
                     "realtime_x_memory": sim / t_mem, "identical_logs": same,
                     "startup_s_zenoh": zen["startup_s"], "loop_s_zenoh": zen["loop_s"],
                     "loop_realtime_x_zenoh": sim / zen["loop_s"],
                     "startup_s_memory": mem["startup_s"], "loop_s_memory": mem["loop_s"]})
    return {"benchmark": "run", "rows": rows, "cores": os.cpu_count()}


def format_run_table(r: dict) -> str:
    """The end-to-end benchmark as text."""
    lines = [f"default scenario end to end (greedy, bound, N = 3; {r['cores']} cores); "
             f"x real time = simulated / wall time, start-up included",
             f"{'M':>3} {'steps':>6} {'memory [s]':>11} {'zenoh [s]':>10} {'start-up [s]':>13} "
             f"{'overhead':>9} {'x real time':>12} {'loop x':>7} {'same log':>9}"]
    for row in r["rows"]:
        lines.append(f"{row['agents']:>3} {row['steps']:>6} {row['memory_s']:>11.1f} "
                     f"{row['zenoh_s']:>10.1f} {row['startup_s_zenoh']:>13.1f} "
                     f"{row['overhead_pct']:>8.0f}% {row['realtime_x_zenoh']:>12.1f} "
                     f"{row['loop_realtime_x_zenoh']:>7.1f} {row['identical_logs']!s:>9}")
    return "\n".join(lines)


def bench_study(study_file: str | Path = "studies/strategies.toml", runs: int = 12,
                workers: tuple[int, ...] = (1, 2),
                transports: tuple[str, ...] = ("memory", "zenoh")) -> dict:
    """Study throughput: the first ``runs`` runs of a study (its order: every variant and
    factor level of the first seeds), for each transport and worker count, into fresh
    directories (nothing resumed); runs per hour, and the speed-up over one worker."""
    import dataclasses
    import tempfile

    from analysis.launch.study import load_study, run_study

    study = load_study(study_file)
    per_seed = max(1, len(study.runs()) // len(study.seeds))
    seeds = study.seeds[:max(1, -(-runs // per_seed))]
    small = dataclasses.replace(study, seeds=seeds)
    n = len(small.runs())
    rows = []
    for transport in transports:
        first = None
        for w in workers:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                out = run_study(small, tmp, workers=w, transport=transport)
                wall = time.perf_counter() - t0
            failed = sum(r["status"] != "ok" for r in out)
            first = first or wall
            rows.append({"transport": transport, "workers": w, "runs": n, "failed": failed,
                         "wall_s": wall, "runs_per_hour": 3600 * n / wall,
                         "speedup": first / wall})
    return {"benchmark": "study", "study": str(study_file), "name": study.name,
            "seeds": seeds, "rows": rows, "cores": os.cpu_count()}


def format_study_table(r: dict) -> str:
    """The study benchmark as text."""
    lines = [f"study {r['name']} ({r['study']}), seeds {r['seeds']}: {r['rows'][0]['runs']} "
             f"runs per row ({r['cores']} cores)",
             f"{'transport':>9} {'workers':>8} {'wall [s]':>9} {'runs/hour':>10} "
             f"{'speed-up':>9} {'failed':>7}"]
    for row in r["rows"]:
        lines.append(f"{row['transport']:>9} {row['workers']:>8} {row['wall_s']:>9.1f} "
                     f"{row['runs_per_hour']:>10.0f} {row['speedup']:>8.2f}x "
                     f"{row['failed']:>7}")
    return "\n".join(lines)
