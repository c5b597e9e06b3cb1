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

    [variants]                           # optional: named override sets, column "variant"
    surfing = {"team.strategy" = "independent", "planner.horizon" = 1}

    [[designs]]                          # optional: several sweeps in one study, column
    name = "latency"                     # "design"; each is crossed with [factors]
    factors = {"comms.latency" = [0.0, 1.0, 2.5]}
    variants = ["surfing"]               # optional: only these variants in this design

With variants, every variant is crossed with the factors (a variant's overrides win over the
factors'), in every design unless the design names its own subset; with designs, the study
is the union of the designs, and a run that two designs share (the same resolved config) is
run once. ``study.bound_check = "<variant or strategy>"``
checks the coupling bound (:mod:`analysis.boundcheck`) on that variant's two-agent runs,
every ``study.bound_check_every`` steps. ``study.search = true`` and ``study.scaling = true``
give the report its search section (:mod:`analysis.report_search`) and its section against
the team size (:mod:`analysis.report_scaling`).

Every run is exactly what ``searchtrack run`` does with that scenario, in its own directory
``DIR/runs/<hash>`` named by a hash of its fully resolved config; a run whose directory holds
a ``summary.json`` made by this version of searchtrack is not run again (resumption), and a
run that fails leaves ``error.txt``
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis.launch.provenance import package_version, versions
from analysis.search import detection_hazards, footprints, search_metrics
from world.footprint import inside_footprint
from world.scenario import (
    ConfigError,
    Scenario,
    load_scenario,
    read_toml,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)

__all__ = ["METRICS", "TRACK_ERROR_M", "Study", "load_study", "run_metrics", "run_study"]

TRACK_ERROR_M = 30.0   # a tracked target: the agents' means within this rms error [m]

METRICS = ("mean_entropy", "final_entropy", "rmse", "first_detection_step",
           "in_view_fraction", "bytes_sent", "messages_sent", "messages_dropped",
           "plan_ms_per_step", "plan_cpu_ms_per_step", "wall_s", "detect_time_s", "search_s",
           "search_steps",
           "outside_fraction", "blind_fraction", "redundancy", "sweep_rate", "track_error_ok")


@dataclass(frozen=True)
class Study:
    """A parsed study file."""

    name: str
    base: Scenario
    factors: dict[str, list]
    seeds: list[int]
    transport: str
    variants: dict[str, dict] = field(default_factory=dict)
    designs: dict[str, dict[str, list]] = field(default_factory=dict)
    bound_check: str = ""
    bound_check_every: int = 2
    search: bool = False        # the report has a search section (detection curves, ...)
    scaling: bool = False       # ... and a scaling section (against the team size)
    design_variants: dict[str, list[str]] = field(default_factory=dict)  # design -> subset
    run_plots: bool = False     # each run draws its run.png (about 0.7 s a run)
    baselines: list[str] = field(default_factory=list)   # paired against these too

    @property
    def columns(self) -> list[str]:
        """The factor columns of the tables, in order."""
        cols = (["design"] if self.designs else []) + (["variant"] if self.variants else [])
        for d in [self.factors, *self.designs.values()]:
            cols += [k for k in d if k not in cols]
        return cols

    def runs(self) -> list[tuple[dict, int, Scenario]]:
        """Every (factor values, seed, resolved scenario) of the study, in a stable order."""
        designs = self.designs or {"": {}}
        variants = self.variants or {"": {}}
        out = []
        for dname, dfactors in designs.items():
            factors = {**self.factors, **dfactors}
            keys = list(factors)
            for vname, voverrides in variants.items():
                if dname in self.design_variants and vname not in self.design_variants[dname]:
                    continue
                for values in itertools.product(*(factors[k] for k in keys)):
                    combo = dict(zip(keys, values, strict=True))
                    label = ({"design": dname} if self.designs else {}) | (
                        {"variant": vname} if self.variants else {})
                    for seed in self.seeds:
                        try:
                            sc = with_overrides(self.base, {**combo, **voverrides,
                                                            "seed": seed})
                        except ConfigError as exc:
                            where = f"variant {vname!r}, " if vname else ""
                            raise ConfigError(f"{where}factor values {combo}: {exc}") from None
                        out.append(({**label, **combo}, seed, sc))
        return out

    def checks_bound(self, combo: dict, scenario: Scenario) -> bool:
        """Is this run one whose coupling bound is checked step by step?"""
        if not self.bound_check or scenario.team.agents != 2:
            return False
        if self.bound_check in self.variants:          # a variant's runs
            return combo.get("variant") == self.bound_check
        return scenario.team.strategy == self.bound_check   # a strategy's, in every variant


# what was added after studies had been run, with the values that behave as before it
# existed: there it is left out of the hash, so those studies' runs still resume
# ((section, field) -> is it neutral; field None: the whole section)
# (fields first, then whole sections)
_ADDED = {("planner", "outside_cost"): lambda v: v == 0.0,
          ("comms", "partition_wait"): lambda v: v == 60.0, ("comms", "relay"): lambda v: not v,
          ("comms", "auth"): lambda v: v == "hmac",
          ("faults", "cut_a"): lambda v: v == -1, ("faults", "cut_b"): lambda v: v == -1,
          ("faults", "cut_at"): lambda v: v == 1, ("faults", "cut_steps"): lambda v: v == 10,
          ("faults", None): lambda v: v["agent"] < 0 and "cut_a" not in v,
          ("team", "members"): lambda v: not v,
          ("team", "formation"): lambda v: v == "line",
          ("planner", "partitions"): lambda v: v == 4,
          ("planner", "optimiser"): lambda v: v == "coordinate",
          ("planner", "mcts_levels"): lambda v: v == 5, ("planner", "mcts_hold"): lambda v: v == 1,
          ("planner", "mcts_exploration"): lambda v: v == 0.5,
          ("planner", "mcts_discount"): lambda v: v == 0.5,
          ("planner", "mcts_batch"): lambda v: v == 8, ("planner", "mcts_wall"): lambda v: v == 0.0,
          ("planner", "dec_top_k"): lambda v: v == 3, ("planner", "dec_beta"): lambda v: v == 0.05,
          ("planner", "dec_alpha"): lambda v: v == 0.2,
          ("planner", "dec_updates"): lambda v: v == 10,
          ("target", "filter_model"): lambda v: v == "truth",
          ("target", "street_spacing"): lambda v: v == 200.0,
          ("target", "street_width"): lambda v: v == 10.0,
          ("target", "speed"): lambda v: v == 5.0, ("target", "speed_std"): lambda v: v == 1.0,
          ("target", "turn_straight"): lambda v: v == 0.5,
          ("target", "turn_left"): lambda v: v == 0.2,
          ("target", "turn_right"): lambda v: v == 0.2,
          ("target", "turn_back"): lambda v: v == 0.1,
          ("target", "stop_prob"): lambda v: v == 0.01,
          ("target", "stop_time"): lambda v: v == 20.0,
          ("target", "streets"): lambda v: not v}


def config_hash(scenario: Scenario) -> str:
    """12 hex digits identifying a fully resolved scenario: of its values alone (canonical
    JSON), so that a study resumes across edits of the fields' documentation."""
    values = scenario_to_dict(scenario)
    for (section, name), neutral in _ADDED.items():
        if name is None and neutral(values[section]):
            del values[section]
        elif name is not None and neutral(values[section][name]):
            del values[section][name]
    text = json.dumps(values, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


_HEAD = {"name", "base", "seeds", "transport", "bound_check", "bound_check_every", "search",
         "scaling", "run_plots", "baselines"}


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; ConfigError names what is wrong."""
    path = Path(path)
    data = read_toml(path, "study")
    unknown = sorted(set(data) - {"study", "base", "factors", "variants", "designs"})
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}] in the study file; allowed: study, "
                          f"base, factors, variants, designs")
    head = data.get("study", {})
    bad = sorted(set(head) - _HEAD)
    if bad:
        raise ConfigError(f"unknown field study.{bad[0]}; allowed: {', '.join(sorted(_HEAD))}")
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
    factors = _levels(data.get("factors", {}), "factors")
    variants = {}
    vtable = data.get("variants", {})
    if not isinstance(vtable, dict):
        raise ConfigError("[variants] must be a table of named override tables")
    for vname, vover in vtable.items():
        if not isinstance(vover, dict) or not vover:
            raise ConfigError(f"variants.{vname} = {vover!r}: must be a non-empty table of "
                              f"dotted overrides")
        variants[vname] = _flatten(vover)
    designs, design_variants = {}, {}
    dlist = data.get("designs", [])
    if not isinstance(dlist, list) or not all(isinstance(d, dict) for d in dlist):
        raise ConfigError("designs must be an array of tables ([[designs]])")
    for i, d in enumerate(dlist):
        extra = sorted(set(d) - {"name", "factors", "variants"})
        if extra or not isinstance(d.get("name"), str) or not d.get("name"):
            raise ConfigError(f"designs[{i}]: needs a name (a string) and factors, optionally "
                              f"variants, and nothing else"
                              + (f"; got {extra[0]}" if extra else ""))
        if d["name"] in designs:
            raise ConfigError(f"designs[{i}].name = {d['name']!r}: used twice")
        designs[d["name"]] = _levels(d.get("factors", {}), f"designs.{d['name']}.factors")
        if "variants" in d:
            subset = d["variants"]
            if (not isinstance(subset, list) or not subset
                    or not all(isinstance(v, str) and v in variants for v in subset)):
                raise ConfigError(f"designs.{d['name']}.variants = {subset!r}: must be a "
                                  f"non-empty list of the study's variants: {sorted(variants)}")
            design_variants[d["name"]] = list(subset)
    check = head.get("bound_check", "")
    if not isinstance(check, str):
        raise ConfigError(f"study.bound_check = {check!r}: must be a variant or strategy name")
    if check and check not in (variants or {}) and check not in _strategy_levels(
            base, factors, designs):
        raise ConfigError(f"study.bound_check = {check!r}: must be one of the study's "
                          f"{'variants' if variants else 'strategies'}: "
                          f"{sorted(variants) or sorted(_strategy_levels(base, factors, designs))}")
    every = head.get("bound_check_every", 2)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ConfigError(f"study.bound_check_every = {every!r}: must be an integer >= 1")
    search = head.get("search", False)
    if not isinstance(search, bool):
        raise ConfigError(f"study.search = {search!r}: must be true or false")
    scaling = head.get("scaling", False)
    if not isinstance(scaling, bool):
        raise ConfigError(f"study.scaling = {scaling!r}: must be true or false")
    run_plots = head.get("run_plots", False)
    if not isinstance(run_plots, bool):
        raise ConfigError(f"study.run_plots = {run_plots!r}: must be true or false")
    baselines = head.get("baselines", [])
    names = sorted(variants) if variants else sorted(_strategy_levels(base, factors, designs))
    if (not isinstance(baselines, list) or not all(isinstance(b, str) for b in baselines)
            or not set(baselines) <= set(names)):
        raise ConfigError(f"study.baselines = {baselines!r}: must be a list of the study's "
                          f"{'variants' if variants else 'strategies'}: {names}")
    study = Study(name=str(head.get("name", path.stem)), base=base, factors=factors,
                  seeds=seeds, transport=transport, variants=variants, designs=designs,
                  bound_check=check, bound_check_every=every, search=search,
                  scaling=scaling, design_variants=design_variants, run_plots=run_plots,
                  baselines=list(baselines))
    study.runs()  # validates every combination now, before anything runs
    return study


def _levels(table, where: str) -> dict[str, list]:
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}] must be a table of dotted keys and lists of levels")
    out = _flatten(table)
    for key, values in out.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.{key} = {values!r}: must be a non-empty list")
    return out


def _strategy_levels(base: Scenario, factors: dict, designs: dict) -> set[str]:
    levels = {base.team.strategy, *factors.get("team.strategy", [])}
    for d in designs.values():
        levels |= set(d.get("team.strategy", []))
    return levels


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
    corners = footprints(scenario, lines)        # (M, 4, 2) a step, shared by the measures
    in_view = []
    rows = []
    for line, fp in zip(lines, corners, strict=True):
        tx, ty = line["target"]
        seen = bool(np.any(inside_footprint(fp, tx, ty)))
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
    # the same in CPU time of the deciding threads: what the decisions cost, apart from the
    # wait for the cores of agents that plan at once in one process
    cpu = [sum(a.get("plan_cpu_s", 0.0) for a in t["agents"]) for t in timings]
    metrics["plan_cpu_ms_per_step"] = 1e3 * float(np.mean(cpu)) if cpu else math.nan
    metrics.update(search_metrics(scenario, lines, corners))
    # the team's conditional probability of a first detection at each search step, given
    # the footprints it flew (analysis.search.detection_hazards): the low-variance estimate
    # of the detection curve
    for row, h in zip(rows, detection_hazards(scenario, lines, corners), strict=False):
        row["hazard"] = float(h)
    # tracking after the first detection: the fraction of those steps whose rms error of
    # the agents' means is below 30 m
    first = metrics["first_detection_step"]
    after = [r["rms_error"] for r in rows if first is not None and r["step"] >= first]
    metrics["track_error_ok"] = (float(np.mean(np.array(after) < TRACK_ERROR_M))
                                 if after else math.nan)
    return metrics, rows


def _reusable(run_dir: Path) -> bool:
    """Has ``run_dir`` a finished run made by this version of searchtrack? (A run key is the
    hash of the resolved config; a run made by another version is run again, so new code
    never silently reuses old results. Runs from before versions were recorded were made by
    0.1.0.)"""
    path = run_dir / "summary.json"
    if not path.exists():
        return False
    try:
        made = json.loads(path.read_text()).get("versions", {}).get("searchtrack", "0.1.0")
    except ValueError:
        return False
    return made == package_version()


def _run_one(job: dict) -> dict:
    """Worker: one run of the study (a fresh process), and its bound check if asked; never
    raises. Returns the run's outcome: status, error, resumed and metrics."""
    run_dir = Path(job["dir"])
    row = {"run": job["hash"], "status": "ok", "error": ""}
    try:
        scenario = scenario_from_dict(job["scenario"])
        if not _reusable(run_dir):
            (run_dir / "bound_check.json").unlink(missing_ok=True)
            if job["transport"] == "zenoh":
                from analysis.launch.orchestrator import run_distributed

                code, _ = run_distributed(scenario, run_dir, printer=lambda s: None,
                                          plot=job["plot"])
                if code != 0:
                    raise RuntimeError(f"searchtrack run exited with code {code}")
            else:
                from analysis.launch.run import run_team

                run_team(scenario, run_dir, plot=job["plot"])
            row["resumed"] = 0
        else:
            row["resumed"] = 1
        if job.get("bound_check_every") and not (run_dir / "bound_check.json").exists():
            from analysis.boundcheck import bound_check

            bound_check(run_dir, every=job["bound_check_every"])
        metrics, steps = run_metrics(scenario, run_dir)
        row.update(metrics)
        row["_steps"] = steps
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
    """Run (or resume) every run of ``study`` into ``out``; returns the rows (one per run of
    each design, in the study's order).

    ``executor``: None runs ``workers`` local processes (spawned; ``workers = 1``: one after
    the other in this process); ``"dask://HOST:PORT"`` submits the same runs to an existing
    Dask cluster (every worker must see ``out``).
    """
    import dataclasses

    if executor is not None and not executor.startswith("dask://"):
        raise ConfigError(f"--executor = {executor!r}: must be dask://HOST:PORT (or absent "
                          f"for local processes)")
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    # the versions (and the commit) of the code the runs start with, as study.json records
    # them: taken now, not when the study ends (the tree may have moved on meanwhile)
    started_with = versions()
    transport = transport or study.transport
    workers = workers or os.cpu_count() or 1
    entries = []                      # (hash, factor values, seed): a row each
    jobs: dict[str, dict] = {}        # hash -> job: a run each
    for combo, seed, sc in study.runs():
        h = config_hash(sc)
        entries.append((h, combo, seed))
        job = jobs.get(h)
        if job is None:
            run_dir = out / "runs" / h
            run_dir.mkdir(parents=True, exist_ok=True)
            job = jobs[h] = {"hash": h, "dir": str(run_dir), "scenario": dataclasses.asdict(sc),
                             "transport": transport, "bound_check_every": 0,
                             "plot": study.run_plots}
        if study.checks_bound(combo, sc):
            job["bound_check_every"] = study.bound_check_every
    done: dict[str, dict] = {}
    steps_of: dict[str, list[dict]] = {}      # per run: its per-step rows, from the worker
    t0 = time.monotonic()

    def collect(row: dict) -> None:
        steps_of[row["run"]] = row.pop("_steps", [])
        done[row["run"]] = row
        if progress is not None:
            el = time.monotonic() - t0
            left = el / len(done) * (len(jobs) - len(done))
            progress(len(done), len(jobs), sum(r["status"] != "ok" for r in done.values()),
                     left)

    todo = list(jobs.values())
    if executor is None and workers == 1:
        for job in todo:               # in this process: what it registered is there too
            collect(_run_one(job))
    elif executor is None:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for fut in as_completed([pool.submit(_run_one, job) for job in todo]):
                collect(fut.result())
    else:
        from distributed import Client
        from distributed import as_completed as dask_completed

        with Client(f"tcp://{executor[len('dask://'):]}", timeout=30) as client:
            for fut in dask_completed(client.map(_run_one, todo, pure=False)):
                collect(fut.result())
    rows = []
    for h, combo, seed in entries:
        outcome = done[h]
        rows.append({"run": h, **combo, "seed": seed,
                     **{k: v for k, v in outcome.items() if k != "run"}})
    _write_tables(study, out, jobs, entries, rows, steps_of, started_with)
    return rows


def _write_tables(study: Study, out: Path, jobs: dict[str, dict], entries: list,
                  rows: list[dict], steps_of: dict[str, list[dict]],
                  started_with: dict) -> None:
    factor_cols = study.columns
    cols = ["run", *factor_cols, "seed", "status", "error", "resumed", *METRICS]
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({c: row.get(c, "") for c in cols})
    step_cols = ["run", *factor_cols, "seed", "step", "mean_entropy", "rms_error", "in_view",
                 "detections", "hazard"]
    with (out / "steps.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, step_cols, restval="")
        w.writeheader()
        for (h, combo, seed), row in zip(entries, rows, strict=True):
            if row["status"] != "ok":
                continue
            for s in steps_of[h]:
                w.writerow({"run": h, **combo, "seed": seed, **s})
    (out / "study.json").write_text(json.dumps(
        {"name": study.name, "factors": study.factors, "columns": factor_cols,
         "variants": study.variants, "designs": study.designs, "seeds": study.seeds,
         "transport": next(iter(jobs.values()))["transport"] if jobs else study.transport,
         "bound_check": study.bound_check, "search": study.search,
         "scaling": study.scaling, "baselines": study.baselines, "runs": len(jobs),
         "rows": len(rows),
         "failed": sum(r["status"] != "ok" for r in rows), "versions": started_with}, indent=2))
