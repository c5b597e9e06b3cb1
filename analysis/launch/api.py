"""The Python API, for notebooks and scripts::

    from analysis import Scenario, with_overrides, run_team, load_run
    run = run_team(with_overrides(Scenario(), {"team.agents": 3, "run.steps": 100}))
    run.summary["detect_time_s"], run.steps[:3]          # pandas DataFrames if installed
    again = load_run("results/latest")                   # a finished run directory
    study = load_study("results/studies/strategies")     # a finished study: runs, steps

A :class:`Run` holds a run's resolved config, its per-step log lines (``records``, as
``steps.jsonl`` has them), its summary, and two tables built from the lines: ``steps`` (one
row per step) and ``agents`` (one row per step and agent). A :class:`StudyResult` holds a
study's ``runs`` and ``steps`` tables (``runs.csv``, ``steps.csv``) and its ``study.json``.
Tables are pandas DataFrames when pandas is installed and lists of dicts otherwise.
"""

from __future__ import annotations

import csv
import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from world.scenario import Scenario, load_scenario

__all__ = ["Run", "StudyResult", "load_run", "load_study", "run_study", "run_team"]


def _table(rows: list[dict]):
    """A DataFrame of ``rows`` if pandas is installed, else the rows themselves."""
    try:
        import pandas as pd
    except ImportError:
        return rows
    return pd.DataFrame(rows)


@dataclass
class Run:
    """One run: ``config`` (the resolved :class:`Scenario`), ``records`` (the log's lines),
    ``summary`` (its headline figures) and ``directory`` (None for a run kept in memory)."""

    config: Scenario
    records: list[dict]
    summary: dict
    directory: Path | None = None
    _tables: dict = field(default_factory=dict, repr=False)

    @property
    def steps(self):
        """One row per step: step, time_s, target_x, target_y [m], agents_up, entropy (mean
        over the agents up [nats]), error_m (mean distance from each agent's estimate to the
        target), detected (any agent this step)."""
        if "steps" not in self._tables:
            dt = self.config.world.dt
            rows = []
            for ln in self.records:
                ags = ln["agents"]
                tx, ty = ln["target"]
                rows.append({
                    "step": ln["step"], "time_s": ln["step"] * dt, "target_x": tx,
                    "target_y": ty, "agents_up": len(ags),
                    "entropy": (sum(a["entropy"] for a in ags) / len(ags)) if ags else None,
                    "error_m": (sum(math.dist(a["mean"], (tx, ty)) for a in ags) / len(ags))
                    if ags else None,
                    "detected": any(bool(a["detected"]) for a in ags)})
            self._tables["steps"] = _table(rows)
        return self._tables["steps"]

    @property
    def agents(self):
        """One row per step and agent up: step, agent, entropy [nats], mean_x, mean_y [m],
        error_m, detected (the target was seen by some agent whose likelihood it fused this
        step), control [rad/s], rounds (plan rounds it took part in)."""
        if "agents" not in self._tables:
            rows = []
            for ln in self.records:
                tx, ty = ln["target"]
                for a in ln["agents"]:
                    rows.append({"step": ln["step"], "agent": a["agent"],
                                 "entropy": a["entropy"], "mean_x": a["mean"][0],
                                 "mean_y": a["mean"][1],
                                 "error_m": math.dist(a["mean"], (tx, ty)),
                                 "detected": bool(a["detected"]),
                                 "control": ln["controls"][a["agent"]],
                                 "rounds": a.get("rounds")})
            self._tables["agents"] = _table(rows)
        return self._tables["agents"]


def load_run(directory: str | Path) -> Run:
    """A finished (or interrupted: its complete lines) run directory."""
    from world.runtime import read_complete_lines

    d = Path(directory)
    if not (d / "config.toml").exists():
        raise FileNotFoundError(f"{d}: no config.toml, so not a run directory")
    summary = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() \
        else {}
    return Run(load_scenario(d / "config.toml"),
               [json.loads(x) for x in read_complete_lines(d / "steps.jsonl")], summary, d)


def run_team(scenario: Scenario | None = None, out: str | Path | None = None, **kw) -> Run:
    """Run ``scenario`` (default: the default one) in this process and return it as a
    :class:`Run`; ``out``: also keep its run directory there (else nothing is left on disk).
    Keyword arguments go to :func:`analysis.launch.run.run_team` (``progress``, ``plot``, ...)."""
    from analysis.launch.run import run_team as run_in_memory

    scenario = scenario or Scenario()
    kw.setdefault("plot", False)
    if out is not None:
        run_in_memory(scenario, out, **kw)
        return load_run(out)
    with tempfile.TemporaryDirectory(prefix="searchtrack-") as tmp:
        run_in_memory(scenario, tmp, **kw)
        run = load_run(tmp)
    run.directory = None
    return run


@dataclass
class StudyResult:
    """A finished study: ``runs`` (one row per run), ``steps`` (one row per run and step),
    ``meta`` (its study.json) and ``directory``."""

    directory: Path
    meta: dict
    _runs: list[dict]
    _steps_path: Path
    _tables: dict = field(default_factory=dict, repr=False)

    @property
    def runs(self):
        if "runs" not in self._tables:
            self._tables["runs"] = _table(self._runs)
        return self._tables["runs"]

    @property
    def steps(self):
        if "steps" not in self._tables:
            self._tables["steps"] = _table(_read_csv(self._steps_path))
        return self._tables["steps"]


def _number(text: str):
    if text == "":
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def _read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as fh:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def load_study(path: str | Path):
    """A finished study directory (with runs.csv) as a :class:`StudyResult`; a study file
    (``studies/*.toml``) as its parsed definition (:class:`analysis.launch.study.Study`)."""
    p = Path(path)
    if p.is_dir():
        if not (p / "runs.csv").exists():
            raise FileNotFoundError(f"{p}: no runs.csv, so not a finished study directory")
        meta = json.loads((p / "study.json").read_text()) if (p / "study.json").exists() \
            else {}
        return StudyResult(p, meta, _read_csv(p / "runs.csv"), p / "steps.csv")
    from analysis.launch.study import load_study as load_definition

    return load_definition(p)


def run_study(study, out: str | Path, **kw) -> StudyResult:
    """Run (or resume) a study, given as a file or as :func:`load_study`'s definition, into
    ``out``; returns the finished :class:`StudyResult`. Keyword arguments go to
    :func:`analysis.launch.study.run_study` (``workers``, ``transport``, ``executor``, ...)."""
    from analysis.launch.study import Study
    from analysis.launch.study import load_study as load_definition
    from analysis.launch.study import run_study as run_definition

    if not isinstance(study, Study):
        study = load_definition(study)
    run_definition(study, out, **kw)
    return load_study(out)
