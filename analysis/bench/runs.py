"""The end-to-end benchmarks: whole runs and studies.

``searchtrack bench run``: the default scenario over Zenoh (processes) and in memory (one
process) per team size, wall time and sim-time / wall-time, and the peak memory per process;
with ``--sizes 16 32 64``, large teams over Zenoh at a constant density (:func:`large_team`):
real time with and without start-up, plan rounds per step, memory per process.
``searchtrack bench study``: a study's throughput, runs per hour, per transport and worker
count.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

__all__ = ["bench_run", "bench_study", "format_run_table", "format_study_table",
           "large_team"]

KM2_PER_UAV = 0.5        # the large teams' density: area per UAV [km^2]


def large_team(m: int) -> dict:
    """The overrides of a large team of ``m`` UAVs: a square area of about 0.5 km^2 per UAV,
    10 m cells, a 1500 m comm range, and the grid formation (one UAV per block of the area:
    the default line along the south edge would leave most of a large area kilometres from
    any UAV). M = 64 is the issue's 64-UAV scenario exactly (5600 m square), plus the
    formation."""
    side = 5600.0 if m == 64 else 10.0 * round((m * KM2_PER_UAV * 1e6) ** 0.5 / 10.0)
    return {"team.agents": m, "grid.width": side, "grid.height": side, "grid.cell": 10.0,
            "comms.comm_range": 1500.0, "team.formation": "grid"}


def _rounds(steps_file: Path) -> tuple[float | None, float | None]:
    """Mean ``plan_rounds`` (None if the log has none) and mean ``rounds`` of a log's steps."""
    plan, rounds = [], []
    for line in steps_file.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("plan_rounds") is not None:
            plan.append(rec["plan_rounds"])
        if rec.get("rounds") is not None:
            rounds.append(rec["rounds"])
    return (sum(plan) / len(plan) if plan else None,
            sum(rounds) / len(rounds) if rounds else None)


def _memory(summary: dict) -> dict:
    """The peak memory figures of a Zenoh run's summary [MB]."""
    peak, anon = summary.get("peak_memory_mb", {}), summary.get("peak_anon_mb", {})
    return {"agent_peak_mb": peak.get("agent_max"), "agent_anon_mb": anon.get("agent_max"),
            "world_peak_mb": peak.get("world"), "orchestrator_peak_mb": peak.get("orchestrator")}


def bench_run(teams: tuple[int, ...] = (2, 4, 8), steps: int = 40, seed: int = 0,
              sizes: tuple[int, ...] = (), predictions: bool = True) -> dict:
    """The default scenario end to end, over Zenoh (processes) and in memory (one process),
    for each team size in ``teams``; wall time, overhead and sim-time / wall-time, memory
    per process. Then, for each of ``sizes``, a large team (:func:`large_team`) over Zenoh
    only: real time with and without start-up, rounds per step, memory per process
    (``predictions`` False: without the logged team-cost predictions, ``run.predictions``)."""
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
                     "startup_s_memory": mem["startup_s"], "loop_s_memory": mem["loop_s"],
                     **_memory(zen)})
    large = []
    for m in sizes:
        sc = with_overrides(Scenario(), {**large_team(m), "run.steps": steps, "seed": seed,
                                         "run.predictions": predictions})
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            code, zen = run_distributed(sc, Path(tmp) / "zenoh", printer=lambda s: None)
            t_zen = time.perf_counter() - t0
            if code != 0:
                raise RuntimeError(f"the Zenoh run of {m} agents failed with exit code {code}")
            plan_rounds, rounds = _rounds(Path(tmp) / "zenoh" / "steps.jsonl")
        sim = steps * sc.world.dt
        large.append({"agents": m, "steps": steps, "side_m": sc.grid.width,
                      "predictions": predictions, "zenoh_s": t_zen,
                      "startup_s_zenoh": zen["startup_s"], "loop_s_zenoh": zen["loop_s"],
                      "realtime_x_zenoh": sim / t_zen,
                      "loop_realtime_x_zenoh": sim / zen["loop_s"],
                      "plan_rounds_per_step": plan_rounds, "rounds_per_step": rounds,
                      **_memory(zen)})
    return {"benchmark": "run", "rows": rows, "large": large, "cores": os.cpu_count()}


def _mb(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def format_run_table(r: dict) -> str:
    """The end-to-end benchmark as text."""
    lines = [f"default scenario end to end (greedy, bound, N = 3; {r['cores']} cores); "
             f"x real time = simulated / wall time, start-up included; peak memory per "
             f"process over Zenoh [MB]: an agent's VmHWM (its anonymous part) / the world's",
             f"{'M':>3} {'steps':>6} {'memory [s]':>11} {'zenoh [s]':>10} {'start-up [s]':>13} "
             f"{'overhead':>9} {'x real time':>12} {'loop x':>7} {'same log':>9} "
             f"{'agent MB':>12} {'world MB':>9}"]
    for row in r["rows"]:
        lines.append(f"{row['agents']:>3} {row['steps']:>6} {row['memory_s']:>11.1f} "
                     f"{row['zenoh_s']:>10.1f} {row['startup_s_zenoh']:>13.1f} "
                     f"{row['overhead_pct']:>8.0f}% {row['realtime_x_zenoh']:>12.1f} "
                     f"{row['loop_realtime_x_zenoh']:>7.1f} {row['identical_logs']!s:>9} "
                     f"{_mb(row.get('agent_peak_mb')):>5} ({_mb(row.get('agent_anon_mb')):>4}) "
                     f"{_mb(row.get('world_peak_mb')):>9}")
    if r.get("large"):
        pred = "with" if r["large"][0]["predictions"] else "without (run.predictions = false)"
        lines += ["", f"large teams over Zenoh: {KM2_PER_UAV} km^2 per UAV, 10 m cells, comm "
                  f"range 1500 m, grid formation; team-cost predictions {pred}; plan rounds "
                  f"per step (- : the log has no plan_rounds) and rounds per step",
                  f"{'M':>3} {'side [m]':>9} {'steps':>6} {'zenoh [s]':>10} "
                  f"{'start-up [s]':>13} {'x real time':>12} {'loop x':>7} {'plan rounds':>12} "
                  f"{'rounds':>7} {'agent MB':>12} {'world MB':>9}"]
        for row in r["large"]:
            pr = row["plan_rounds_per_step"]
            lines.append(f"{row['agents']:>3} {row['side_m']:>9.0f} {row['steps']:>6} "
                         f"{row['zenoh_s']:>10.1f} {row['startup_s_zenoh']:>13.1f} "
                         f"{row['realtime_x_zenoh']:>12.2f} {row['loop_realtime_x_zenoh']:>7.2f} "
                         f"{'-' if pr is None else f'{pr:.1f}':>12} "
                         f"{row['rounds_per_step'] or 0:>7.1f} "
                         f"{_mb(row['agent_peak_mb']):>5} ({_mb(row['agent_anon_mb']):>4}) "
                         f"{_mb(row['world_peak_mb']):>9}")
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
