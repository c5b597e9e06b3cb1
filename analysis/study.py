"""Studies: many runs over a grid of factors, in parallel, resumable, into tidy tables.

A study file (TOML)::

    [study]
    name = "strategies"
    base = "../scenarios/default.toml"   # optional, relative to the study file
    seeds = 20                           # a count (seeds 0 .. n-1) or a list
    transport = "memory"                 # or "zenoh"; --transport overrides

    [base]                               # dotted overrides of the base scenario
    "run.steps" = 60

    [factors]                            # every combination is run for every seed
    "team.strategy" = ["independent", "greedy", "full"]
    "team.agents" = [2, 3]

Every run is exactly what ``searchtrack run`` does with that scenario, in its own directory
``DIR/runs/<hash>`` named by a hash of its fully resolved config; a run whose directory holds
a ``summary.json`` is not run again (resumption), and a run that fails leaves ``error.txt``
and a row with ``status = failed`` without stopping the study. Results: ``DIR/runs.csv``
(one row per run: the run's hash, every factor value, the seed, status, error, metrics) and
``DIR/steps.csv`` (one row per run and step), both plain CSV that pandas or a spreadsheet
opens directly.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from world.footprint import footprint_corners, inside_footprint
from world.kinematics import roll_angle
from world.scenario import (
    ConfigError,
    Scenario,
    dump_scenario,
    load_scenario,
    read_toml,
    scenario_from_dict,
    with_overrides,
)

__all__ = ["METRICS", "Study", "load_study", "run_metrics", "run_study"]

METRICS = ("mean_entropy", "final_entropy", "rmse", "first_detection_step",
           "in_view_fraction", "bytes_sent", "messages_sent", "messages_dropped",
           "plan_ms_per_step", "wall_s")


@dataclass(frozen=True)
class Study:
    """A parsed study file."""

    name: str
    base: Scenario
    factors: dict[str, list]
    seeds: list[int]
    transport: str

    def runs(self) -> list[tuple[dict, int, Scenario]]:
        """Every (factor values, seed, resolved scenario) of the study, in a stable order."""
        keys = list(self.factors)
        out = []
        for values in itertools.product(*(self.factors[k] for k in keys)):
            combo = dict(zip(keys, values, strict=True))
            for seed in self.seeds:
                try:
                    sc = with_overrides(self.base, {**combo, "seed": seed})
                except ConfigError as exc:
                    raise ConfigError(f"factor values {combo}: {exc}") from None
                out.append((combo, seed, sc))
        return out


def config_hash(scenario: Scenario) -> str:
    """12 hex digits identifying a fully resolved scenario."""
    return hashlib.sha256(dump_scenario(scenario).encode()).hexdigest()[:12]


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; ConfigError names what is wrong."""
    path = Path(path)
    data = read_toml(path, "study")
    unknown = sorted(set(data) - {"study", "base", "factors"})
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}] in the study file; allowed: study, "
                          f"base, factors")
    head = data.get("study", {})
    bad = sorted(set(head) - {"name", "base", "seeds", "transport"})
    if bad:
        raise ConfigError(f"unknown field study.{bad[0]}; allowed: base, name, seeds, "
                          f"transport")
    base = Scenario()
    if "base" in head:
        base = load_scenario((path.parent / head["base"]).resolve())
    overrides = data.get("base", {})
    if not isinstance(overrides, dict):
        raise ConfigError("[base] must be a table of dotted overrides")
    base = with_overrides(base, _flatten(overrides)) if overrides else base
    seeds = head.get("seeds", 1)
    if isinstance(seeds, bool) or not ((isinstance(seeds, int) and seeds >= 1)
                                       or (isinstance(seeds, list) and seeds
                                       and all(isinstance(s, int) and s >= 0 for s in seeds))):
        raise ConfigError(f"study.seeds = {seeds!r}: must be a count >= 1 or a list of "
                          f"integers >= 0")
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    transport = head.get("transport", "memory")
    if transport not in ("memory", "zenoh"):
        raise ConfigError(f"study.transport = {transport!r}: must be 'memory' or 'zenoh'")
    factors = _flatten(data.get("factors", {}))
    for key, values in factors.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"factors.{key} = {values!r}: must be a non-empty list")
    study = Study(name=str(head.get("name", path.stem)), base=base, factors=factors,
                  seeds=seeds, transport=transport)
    study.runs()  # validates every combination now, before anything runs
    return study


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


# --- metrics of one run --------------------------------------------------------------------

def run_metrics(scenario: Scenario, run_dir: Path) -> tuple[dict, list[dict]]:
    """The study metrics of a finished run and its per-step rows."""
    summary = json.loads((run_dir / "summary.json").read_text())
    lines = [json.loads(x) for x in (run_dir / "steps.jsonl").read_text().splitlines() if x]
    timings = [json.loads(x) for x in (run_dir / "timings.jsonl").read_text().splitlines()
               if x]
    u = scenario.uav
    in_view = []
    rows = []
    for line in lines:
        poses = np.array(line["poses"])
        roll = roll_angle(np.array(line["controls"]), u.speed, scenario.world.gravity)
        corners = footprint_corners(poses, roll, u.altitude, u.fov)
        tx, ty = line["target"]
        seen = bool(np.any(inside_footprint(corners, tx, ty)))
        in_view.append(seen)
        ent = [a["entropy"] for a in line["agents"]]
        err = [math.dist(a["mean"], line["target"]) for a in line["agents"]]
        rows.append({"step": line["step"], "mean_entropy": float(np.mean(ent)),
                     "rms_error": float(np.sqrt(np.mean(np.square(err)))),
                     "in_view": int(seen),
                     "detections": sum(len(a["detected"]) > 0 for a in line["agents"])})
    plan_s = [sum(a["plan_s"] for a in t["agents"]) for t in timings]
    metrics = {k: summary.get(k) for k in ("mean_entropy", "final_entropy", "rmse",
                                            "first_detection_step", "bytes_sent",
                                            "messages_sent", "messages_dropped", "wall_s")}
    metrics["in_view_fraction"] = float(np.mean(in_view)) if in_view else math.nan
    metrics["plan_ms_per_step"] = 1e3 * float(np.mean(plan_s)) if plan_s else math.nan
    return metrics, rows


def _run_one(job: dict) -> dict:
    """Worker: one run of the study (a fresh process); never raises."""
    run_dir = Path(job["dir"])
    row = {"run": job["hash"], **job["factors"], "seed": job["seed"], "status": "ok",
           "error": ""}
    try:
        scenario = scenario_from_dict(job["scenario"])
        if not (run_dir / "summary.json").exists():
            if job["transport"] == "zenoh":
                from analysis.orchestrator import run_distributed

                code, _ = run_distributed(scenario, run_dir, printer=lambda s: None)
                if code != 0:
                    raise RuntimeError(f"searchtrack run exited with code {code}")
            else:
                from analysis.run import run_team

                run_team(scenario, run_dir)
            row["resumed"] = 0
        else:
            row["resumed"] = 1
        metrics, _ = run_metrics(scenario, run_dir)
        row.update(metrics)
        (run_dir / "error.txt").unlink(missing_ok=True)
    except Exception as exc:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "error.txt").write_text(traceback.format_exc())
        (run_dir / "summary.json").unlink(missing_ok=True)
        row.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}"})
    return row


def run_study(study: Study, out: str | Path, workers: int | None = None,
              transport: str | None = None,
              progress: Callable[[int, int, int, float], None] | None = None,
              executor: str | None = None) -> list[dict]:
    """Run (or resume) every run of ``study`` into ``out``; returns the run rows.

    ``executor``: None runs ``workers`` local processes (spawned); ``"dask://HOST:PORT"``
    submits the same runs to an existing Dask cluster (every worker must see ``out``).
    """
    import dataclasses

    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    transport = transport or study.transport
    workers = workers or os.cpu_count() or 1
    jobs = []
    for combo, seed, sc in study.runs():
        h = config_hash(sc)
        run_dir = out / "runs" / h
        run_dir.mkdir(parents=True, exist_ok=True)
        jobs.append({"hash": h, "dir": str(run_dir), "factors": combo, "seed": seed,
                     "scenario": dataclasses.asdict(sc), "transport": transport})
    rows: list[dict] = []
    t0 = time.monotonic()

    def collect(row: dict) -> None:
        rows.append(row)
        if progress is not None:
            el = time.monotonic() - t0
            left = el / len(rows) * (len(jobs) - len(rows))
            progress(len(rows), len(jobs), sum(r["status"] != "ok" for r in rows), left)

    if executor is None:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for fut in as_completed([pool.submit(_run_one, job) for job in jobs]):
                collect(fut.result())
    elif executor.startswith("dask://"):
        from distributed import Client
        from distributed import as_completed as dask_completed

        with Client(f"tcp://{executor[len('dask://'):]}", timeout=30) as client:
            for fut in dask_completed(client.map(_run_one, jobs, pure=False)):
                collect(fut.result())
    else:
        raise ConfigError(f"--executor = {executor!r}: must be dask://HOST:PORT (or absent "
                          f"for local processes)")
    order = {job["hash"]: i for i, job in enumerate(jobs)}
    rows.sort(key=lambda r: order[r["run"]])
    _write_tables(study, out, jobs, rows)
    return rows


def _write_tables(study: Study, out: Path, jobs: list[dict], rows: list[dict]) -> None:
    factor_cols = list(study.factors)
    cols = ["run", *factor_cols, "seed", "status", "error", "resumed", *METRICS]
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({c: row.get(c, "") for c in cols})
    step_cols = ["run", *factor_cols, "seed", "step", "mean_entropy", "rms_error", "in_view",
                 "detections"]
    with (out / "steps.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, step_cols)
        w.writeheader()
        for job, row in zip(jobs, rows, strict=True):
            if row["status"] != "ok":
                continue
            sc = scenario_from_dict(job["scenario"])
            _, steps = run_metrics(sc, Path(job["dir"]))
            for s in steps:
                w.writerow({"run": job["hash"], **job["factors"], "seed": job["seed"], **s})
    (out / "study.json").write_text(json.dumps(
        {"name": study.name, "factors": study.factors, "seeds": study.seeds,
         "transport": jobs[0]["transport"] if jobs else study.transport,
         "runs": len(rows), "failed": sum(r["status"] != "ok" for r in rows)}, indent=2))
