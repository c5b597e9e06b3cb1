"""What the agents' street approximation costs against the true vehicle model.

On a street map (``target.model = "streets"``) the world drives a vehicle along the street
centre lines (:class:`world.streets.StreetTarget`: a noisy speed, turns at the crossings,
random stops), while the agents' grid filter predicts a Gaussian random walk confined to the
street cells (:class:`agents.filter.RoadWalk`). This module replays the observations of real
team runs through three filters and scores each against the truth:

- ``"streets"``: the grid filter with :class:`~agents.filter.RoadWalk` (what the agents run);
- ``"random_walk"``: the grid filter with the free :class:`~world.target.RandomWalk`;
- ``"truth_model"``: a particle filter whose particles drive the streets by the vehicle's own
  rules (:class:`agents.particles.StreetParticles`), the (approximately) exact Bayes filter
  of the true model: the reference.

The filters live in ``agents/``; this module only replays and scores them, through their
common contract (:class:`agents.bayes.BayesFilter`). A run's world is a function of its seed
and the controls applied, so re-simulating it with the logged controls gives the very
observations the agents had (:func:`replay_observations` checks the re-simulated truth
against the log). Every filter fuses every UAV's measurement of a step (in agent order), is
scored against the truth observed at that step, then predicts to the next step, as the
agents do (:meth:`agents.core.AgentCore.finish_step`).

Usage::

    from analysis.street_filters import compare_filters, format_table
    from world.scenario import load_scenario
    result = compare_filters(load_scenario("scenarios/streets.toml"), seeds=range(6))
    print(format_table(result))
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from agents.bayes import BayesFilter, measurements
from agents.filter import GridFilter, RoadWalk
from agents.grid import Grid
from agents.particles import StreetParticles
from analysis.replay import ReplayMismatch
from world.core import WorldCore, team_footprints
from world.scenario import Scenario, with_overrides
from world.streets import street_mask, street_target
from world.target import RandomWalk, initial_belief

__all__ = ["FILTERS", "METRICS", "PARTICLES", "PHASES", "Observations",
           "StreetParticles",         # agents.particles', kept importable from here
           "compare_filters", "compare_seed", "format_table", "hpd_region",
           "replay_observations", "score_filters"]

FILTERS = ("streets", "random_walk", "truth_model")
"""The filters compared, in table order; ``truth_model`` is the reference."""

PHASES = ("search", "tracking")
"""Steps before the first detection (search) and from it on (tracking)."""

METRICS = ("rms_error_m", "coverage", "area_m2")
"""Per phase: rms error of the posterior mean [m], fraction of steps with the truth in the
95 % highest-probability region, mean area of that region [m^2]."""

PARTICLES = 32000
"""The true-model filter's default particle count. Its tracking figures (rms error,
coverage) agree within their seed-to-seed noise from 8000 particles on, but the 95 % region
is found by binning the particles on the grid's cells, which needs several particles per
cell: with too few, empty cells drop out and the region shrinks. On scenarios/streets.toml
(seeds 0-2, three particle-draw replicates each) the search-phase region was 48, 72, 76, 78,
79 thousand m^2 at 2000, 8000, 16000, 32000, 64000 particles (search coverage 0.49-0.75 at
2000, 0.94-1.0 from 32000 on) and the tracking region 1020, 1060, 1130, 1145, 1150 m^2 (seed
0): at 32000 both are within about 1-2 % of 64000, at about 3 s per 300-step run."""


# --- the observations of a run -----------------------------------------------------------------

@dataclass(frozen=True)
class Observations:
    """Everything the world gave the team over a run of K steps and M UAVs.

    truth : (K, 2) target position observed at each step [m].
    poses : (K, M, 3) UAV poses at each step [m, m, rad].
    corners : (K, M, 4, 2) camera footprints at each step [m].
    z : (K, M) observations (NaN = no detection) [rad or m].
    first_detection : the first step with any detection, or None.
    """

    truth: NDArray[np.float64]
    poses: NDArray[np.float64]
    corners: NDArray[np.float64]
    z: NDArray[np.float64]
    first_detection: int | None


def replay_observations(scenario: Scenario, records: list[dict]) -> Observations:
    """Re-simulate a run's world (``WorldCore(scenario).reset(scenario.seed)``) with the
    controls its log applied at each step, and return the observations.

    ``records``: the run's per-step log lines (``Run.records``); line k holds step k's truth
    (the target and poses *before* the step's world update) and the controls applied at
    step k. The corners are computed the way :meth:`world.core.WorldCore.step` does (the
    clipped controls at the step's poses).

    Raises
    ------
    analysis.replay.ReplayMismatch
        If a logged step number, truth (target or poses) or detection flag differs from the
        re-simulation: the log and the replay are misaligned.
    """
    sc = scenario
    world = WorldCore(sc)
    world.reset(sc.seed)
    m = world.n_agents
    truth, poses, corners, zs = [], [], [], []
    for k, rec in enumerate(records):
        if rec["step"] != k:
            raise ReplayMismatch(f"log line {k} is step {rec['step']}")
        target = np.array(rec["target"], dtype=float)
        logged_poses = np.array(rec["poses"], dtype=float)
        if not np.array_equal(world.target, target):
            raise ReplayMismatch(f"step {k}: re-simulated target {world.target} != logged "
                                 f"{target}")
        if not np.array_equal(world.poses, logged_poses):
            raise ReplayMismatch(f"step {k}: UAV poses differ")
        u = np.clip(np.array(rec["controls"], dtype=float), -sc.uav.max_turn_rate,
                    sc.uav.max_turn_rate)
        _, c = team_footprints(sc, world.poses, u)
        truth.append(world.target.copy())
        poses.append(world.poses.copy())
        corners.append(np.asarray(c, dtype=float))
        obs = world.step({j: float(rec["controls"][j]) for j in range(m)})
        z = np.array([obs[j].z for j in range(m)])
        zs.append(z)
        for a in rec["agents"]:          # what each agent fused says which z were detections
            for j in a.get("fused", []):
                if (j in a["detected"]) != (not math.isnan(z[j])):
                    raise ReplayMismatch(
                        f"step {k}: agent {a['agent']}'s log and the replay disagree on "
                        f"whether UAV {j} detected")
    z_all = np.array(zs).reshape(len(records), m)
    hit = np.flatnonzero(~np.all(np.isnan(z_all), axis=1))
    return Observations(np.array(truth).reshape(-1, 2), np.array(poses).reshape(-1, m, 3),
                        np.array(corners).reshape(-1, m, 4, 2), z_all,
                        int(hit[0]) if len(hit) else None)


# --- scoring -----------------------------------------------------------------------------------

def hpd_region(p: ArrayLike, truth_cell: int, level: float = 0.95) -> tuple[float, int]:
    """The smallest set of cells holding ``level`` of the probability ``p`` (C,) (any
    normalisation): whether it holds cell ``truth_cell`` and its number of cells.

    Cells tied at the set's threshold probability are taken in no particular order, so a
    truth in a tied cell counts as the fraction of the tied cells the set takes (its chance
    under a random tie-break). Returns (coverage in [0, 1], cells)."""
    p = np.asarray(p, dtype=float).ravel()
    s = np.sort(p[p > 0])[::-1]
    c = np.cumsum(s)
    k = min(int(np.searchsorted(c, level * c[-1], side="left")), len(s) - 1)
    thr = s[k]
    pt = p[truth_cell]
    if pt > thr:
        return 1.0, k + 1
    if pt < thr:
        return 0.0, k + 1
    above = int(np.count_nonzero(s > thr))
    return (k + 1 - above) / int(np.count_nonzero(s == thr)), k + 1


def score_filters(scenario: Scenario, obs: Observations, particles: int = PARTICLES,
                  rng: np.random.Generator | None = None, level: float = 0.95,
                  smear: bool = True) -> dict:
    """Run the three filters (:data:`FILTERS`, each an :class:`agents.bayes.BayesFilter`)
    over a run's observations and score them at every step.

    Each step k: fuse every UAV's measurement of step k (in agent order), score the
    posterior against ``obs.truth[k]``, then predict to k + 1 (the agents' order).

    Returns ``{filter: {"error_m": (K,) distance of the posterior mean from the truth [m],
    "coverage": (K,) truth in the ``level`` region (fractional on ties), "area_m2": (K,)
    that region's area [m^2], "entropy": (K,) posterior entropy [nats] (of the binned
    particles for the particle filter)}, "particles": {"resamples", "collapses",
    "ess_mean"}}``.
    """
    sc = scenario
    rng = np.random.default_rng([sc.seed, 7]) if rng is None else rng
    grid = Grid.from_params(sc.grid)
    prior = initial_belief(sc.target, grid.xs, grid.ys)   # the agents' own, uncut
    sensors = WorldCore(sc).sensors                    # the world's measurement models
    pf = StreetParticles(street_target(sc), particles, rng, smear=smear)
    pf.reset(prior, grid)
    filters: dict[str, BayesFilter] = {
        "streets": GridFilter(grid, RoadWalk(sc.target.q, street_mask(sc)), prior),
        "random_walk": GridFilter(grid, RandomWalk(sc.target.q), prior),
        "truth_model": pf}
    K = len(obs.z)
    out = {name: {key: np.empty(K) for key in ("error_m", "coverage", "area_m2", "entropy")}
           for name in FILTERS}
    truth_cells = grid.cell_of(obs.truth)
    truth_flat = truth_cells[:, 0] * grid.nx + truth_cells[:, 1]
    ess = np.empty(K)
    for k in range(K):
        ms = measurements(sensors, obs.z[k], obs.poses[k], obs.corners[k])
        for name, f in filters.items():
            f.fuse(ms)
            o = out[name]
            o["entropy"][k] = float(f.entropy())
            o["error_m"][k] = math.dist(f.mean(), obs.truth[k])
            cov, cells = hpd_region(f.belief, int(truth_flat[k]), level)
            o["coverage"][k], o["area_m2"][k] = cov, cells * grid.cell_area
            if f is pf:
                ess[k] = pf.ess()
            f.predict()
    out["particles"] = {"resamples": pf.resamples, "collapses": pf.collapses,
                        "ess_mean": float(ess.mean()) if K else math.nan}
    return out


def _phase_metrics(scores: dict, first: int | None, K: int) -> dict:
    """Per filter and phase: rms error [m], coverage fraction, mean area [m^2], steps."""
    cut = K if first is None else first
    phases = {"search": slice(0, cut), "tracking": slice(cut, K)}
    res = {}
    for name in FILTERS:
        s = scores[name]
        res[name] = {}
        for ph, sl in phases.items():
            err = s["error_m"][sl]
            n = len(err)
            res[name][ph] = {
                "steps": n,
                "rms_error_m": float(np.sqrt(np.mean(err**2))) if n else None,
                "coverage": float(np.mean(s["coverage"][sl])) if n else None,
                "area_m2": float(np.mean(s["area_m2"][sl])) if n else None}
    return res


def compare_seed(scenario: Scenario, seed: int, particles: int = PARTICLES,
                 steps: int | None = None, level: float = 0.95, smear: bool = True) -> dict:
    """One seed: run the team (:func:`analysis.launch.api.run_team`, in this process), replay its
    observations (:func:`replay_observations`) and score the three filters
    (:func:`score_filters`, particle draws from ``default_rng([seed, 7])``).

    Returns ``{"seed", "steps", "first_detection", "detections" (steps with one),
    "team_s", "filters_s" [s], "particles": {...}, "filters": {filter: {phase: {"steps",
    "rms_error_m", "coverage", "area_m2"}}}}`` (None where a phase has no steps)."""
    from analysis.launch.api import run_team

    sc = with_overrides(scenario, {"seed": int(seed),
                                   "run.steps": int(steps or scenario.run.steps)})
    t0 = time.perf_counter()
    run = run_team(sc)
    t1 = time.perf_counter()
    obs = replay_observations(sc, run.records)
    scores = score_filters(sc, obs, particles, np.random.default_rng([int(seed), 7]), level,
                           smear)
    t2 = time.perf_counter()
    K = len(obs.z)
    return {"seed": int(seed), "steps": K, "first_detection": obs.first_detection,
            "detections": int(np.count_nonzero(~np.all(np.isnan(obs.z), axis=1))),
            "team_s": t1 - t0, "filters_s": t2 - t1, "particles": scores["particles"],
            "filters": _phase_metrics(scores, obs.first_detection, K)}


# --- aggregation -------------------------------------------------------------------------------

def _interval(values: Iterable[float | None]) -> dict:
    """Mean and 95 % t interval of the finite values: {"n", "mean", "lo", "hi", "half"}."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return {"n": 0, "mean": None, "lo": None, "hi": None, "half": None}
    mean = float(v.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "lo": None, "hi": None, "half": None}
    half = float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return {"n": n, "mean": mean, "lo": mean - half, "hi": mean + half, "half": half}


def compare_filters(scenario: Scenario, seeds: Iterable[int], particles: int = PARTICLES,
                    steps: int | None = None, *, level: float = 0.95,
                    smear: bool = True) -> dict:
    """Compare the agents' street filter, the free random walk and the true-model particle
    filter on the same observations, over seeds (:func:`compare_seed` each).

    Parameters
    ----------
    scenario : Scenario
        A street scenario (``target.model = "streets"``), e.g. scenarios/streets.toml.
    seeds : iterable of int
        The runs' seeds (each overrides ``scenario.seed``).
    particles : int
        Particles of the true-model filter (:data:`PARTICLES`, see there for the choice).
    steps : int, optional
        Steps per run (default ``scenario.run.steps``).
    level : float
        Probability of the highest-probability region scored (0.95).
    smear : bool
        Bin the particles across the street width
        (:meth:`agents.particles.StreetParticles.cell_mass`).

    Returns
    -------
    A JSON-serialisable dict:

    - ``settings``: seeds, particles, steps, level, smear, scenario's q, speed, spacing;
    - ``per_seed``: :func:`compare_seed`'s dicts;
    - ``aggregate[filter][phase][metric]``: mean over the seeds with a value and its 95 %
      t interval (``{"n", "mean", "lo", "hi", "half"}``); metrics :data:`METRICS`;
    - ``differences["streets - truth_model" | "random_walk - truth_model"][phase][metric]``:
      the per-seed paired difference, its mean and 95 % t interval;
    - ``particles``: summed resamples and collapses, mean ESS;
    - ``wall_s``: total wall time [s] (``team_s``, ``filters_s``: its parts).
    """
    if scenario.target.model != "streets":
        raise ValueError("compare_filters needs a street scenario (target.model = 'streets')")
    t0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    per_seed = [compare_seed(scenario, s, particles, steps, level, smear) for s in seeds]
    aggregate = {name: {ph: {m: _interval(r["filters"][name][ph][m] for r in per_seed)
                             for m in METRICS} for ph in PHASES} for name in FILTERS}
    differences = {}
    for name in ("streets", "random_walk"):
        key = f"{name} - truth_model"
        differences[key] = {}
        for ph in PHASES:
            differences[key][ph] = {}
            for m in METRICS:
                d = []
                for r in per_seed:
                    a, b = r["filters"][name][ph][m], r["filters"]["truth_model"][ph][m]
                    d.append(None if a is None or b is None else a - b)
                differences[key][ph][m] = {**_interval(d), "per_seed": d}
    t = scenario.target
    return {
        "settings": {"seeds": seeds, "particles": int(particles),
                     "steps": int(steps or scenario.run.steps), "level": level,
                     "smear": smear, "agents": scenario.team.agents, "q_m2": t.q,
                     "speed_mps": t.speed, "street_spacing_m": t.street_spacing,
                     "filters": list(FILTERS), "reference": "truth_model"},
        "per_seed": per_seed,
        "aggregate": aggregate,
        "differences": differences,
        "particles": {"resamples": int(sum(r["particles"]["resamples"] for r in per_seed)),
                      "collapses": int(sum(r["particles"]["collapses"] for r in per_seed)),
                      "ess_mean": float(np.mean([r["particles"]["ess_mean"]
                                                 for r in per_seed])) if per_seed else None},
        "detected_seeds": int(sum(r["first_detection"] is not None for r in per_seed)),
        "wall_s": time.perf_counter() - t0,
        "team_s": float(sum(r["team_s"] for r in per_seed)),
        "filters_s": float(sum(r["filters_s"] for r in per_seed)),
    }


# --- the table ---------------------------------------------------------------------------------

def _fmt(iv: dict, digits: int) -> str:
    """``mean [lo, hi]`` of an interval dict, or ``-``."""
    if iv["mean"] is None:
        return "-"
    if iv["lo"] is None:
        return f"{iv['mean']:.{digits}f}"
    return f"{iv['mean']:.{digits}f} [{iv['lo']:.{digits}f}, {iv['hi']:.{digits}f}]"


def format_table(result: dict) -> str:
    """:func:`compare_filters`'s result as a plain-text table: per phase, each filter's
    mean over seeds with its 95 % interval for each metric, then the paired differences
    against the true-model filter."""
    st = result["settings"]
    names = {"rms_error_m": "rms error [m]", "coverage": f"{st['level']:.0%} coverage",
             "area_m2": f"{st['level']:.0%} area [m^2]"}
    digits = {"rms_error_m": 1, "coverage": 3, "area_m2": 0}
    lines = [f"street filters: {len(st['seeds'])} seeds x {st['steps']} steps, "
             f"{st['particles']} particles, q = {st['q_m2']:g} m^2, speed {st['speed_mps']:g} "
             f"m/s; {result['detected_seeds']} seeds with a detection; mean over seeds "
             f"[95 % t interval]"]
    rows_by = {ph: [] for ph in PHASES}
    for ph in PHASES:
        for name in FILTERS:
            agg = result["aggregate"][name][ph]
            rows_by[ph].append([name, str(agg["rms_error_m"]["n"])]
                               + [_fmt(agg[m], digits[m]) for m in METRICS])
        for key, diff in result["differences"].items():
            rows_by[ph].append([key, str(diff[ph]["rms_error_m"]["n"])]
                               + [_fmt(diff[ph][m], digits[m]) for m in METRICS])
    head = ["filter", "seeds"] + [names[m] for m in METRICS]
    allrows = [head] + [r for ph in PHASES for r in rows_by[ph]]
    widths = [max(len(r[i]) for r in allrows) for i in range(len(head))]

    def row(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    for ph in PHASES:
        title = ("search (before the first detection)" if ph == "search"
                 else "tracking (from the first detection on)")
        lines += ["", title, row(head), "  ".join("-" * w for w in widths)]
        lines += [row(r) for r in rows_by[ph][:len(FILTERS)]]
        lines += [row(r) for r in rows_by[ph][len(FILTERS):]]
    p = result["particles"]
    lines += ["", f"particle filter: {p['resamples']} resamplings, {p['collapses']} "
              f"collapses (redrawn), mean ESS {p['ess_mean']:.0f}; wall {result['wall_s']:.0f} s "
              f"(team runs {result['team_s']:.0f} s, filters {result['filters_s']:.0f} s)"]
    return "\n".join(lines)
