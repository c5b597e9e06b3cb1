"""The search section of ``searchtrack report`` (studies with ``search = true``) and its
statistics: :func:`search_section` writes, per combination of the other factors, the table of
P(detected by t), the restricted mean and median time to the first detection, time outside
the area, blind time, redundancy, tracking and bytes; the same Rao-Blackwellised from the
runs' per-step detection hazards (:func:`_hazards`, :func:`_rb_stats`, with paired bootstrap
intervals, :func:`_interval`); the strategies against the parallel sweep (:func:`_ratios`)
and against independent agents (:func:`_paired_times`); and a figure of the detection curves
(analysis/report_figures.py).
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from analysis.report_figures import search_figure
from analysis.report_stats import mean_ci, num

__all__ = ["SEARCH_TIMES", "search_section"]

SEARCH_TIMES = (60.0, 120.0, 200.0, 300.0, 400.0)


def search_section(d: Path, ok: list[dict], factors: list[str], pair_on: str,
                   baselines: list[str] = ()) -> list[str]:
    """Detection curves (P(detected by t), Wilson intervals) per strategy against the ideal-
    coverage and random-search anchors, one figure per combination of the other factors;
    a table of P(detected by t), the restricted mean and the median time to detection, time
    outside the area and redundancy before the detection, tracking after it and bytes; the
    same detection figures Rao-Blackwellised (from the per-step hazards given each run's
    path, :func:`analysis.search.hazard_curve`, with paired bootstrap intervals over seeds);
    the strategies against the parallel sweep (``lawnmower``: ratios of P(detected by the
    run's length) and of the restricted mean) and cooperation against ``independent``
    (paired differences of the restricted detection time)."""
    from analysis.launch.study import TRACK_ERROR_M
    from analysis.search import anchors, detection_curve, restricted_mean

    others = [f for f in factors if f not in (pair_on,)]
    groups: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in ok:
        groups[tuple(r[f] for f in others)][r.get(pair_on, "all")].append(r)
    hazards = _hazards(d)
    lines = ["", "## Search: time to the first detection", "",
             "P(detected by t) with 95 % Wilson intervals; the restricted mean is E[min(T, run "
             "length)] with its 95 % interval, the median is read off the curve (> run length "
             "if it stays below 1/2); outside is the fraction of the UAVs' flight time before "
             "the detection spent outside the area, pooled over the runs (and, in brackets, "
             "its mean over runs), blind the fraction of the same time whose footprint saw "
             "none of the area "
             "(pooled), redundancy is over the same steps, tracked the fraction of "
             f"the steps after the detection with the rms error below {TRACK_ERROR_M:g} m "
             "(analysis/search.py); the anchors are for the same M, footprint width, speed and "
             "area.", "",
             "**RB** (Rao-Blackwellised): before its first detection a team has only seen "
             "nothing, so its path does not depend on where the target is; each run's "
             "per-step probability of a first detection given its path (the prior propagated "
             "with the motion model through the footprints flown) replaces its 0/1 outcome "
             "in the Kaplan-Meier estimate. The same expectation, with the target's "
             "randomness integrated out exactly: what is left in the intervals (paired "
             "bootstrap over seeds) is the planners' own randomness. A deterministic baseline "
             "has none, hence no interval.", ""]
    for gi, key in enumerate(groups):        # the study's order
        by = groups[key]
        names = list(by)
        label = ", ".join(f"{f} = {v}" for f, v in zip(others, key, strict=True) if v != "")
        horizon = max(num(r["search_s"]) for rs in by.values() for r in rs)
        rate = num(next(iter(by.values()))[0]["sweep_rate"])
        times = [t for t in SEARCH_TIMES if t <= horizon]
        rb = _rb_stats(d, by, hazards, horizon, times)
        lines += [f"### {label or 'all runs'}", "",
                  "| " + " | ".join([pair_on, "n", *[f"P(by {t:g} s)" for t in times],
                                     "restricted mean [s]", "median [s]", "outside",
                                     "blind", "redundancy", "tracked", "bytes"]) + " |",
                  "|" + "---|" * (len(times) + 9)]
        curves = {}
        for name in names:
            rs = by[name]
            det = _det_times(rs)
            grid_t = np.arange(0.0, horizon + 1e-9, 1.0)
            p, lo, hi = detection_curve(det, horizon, grid_t)
            curves[name] = (grid_t, p, lo, hi, rb[name]["curve"] if rb else None)
            at = [detection_curve(det, horizon, [t]) for t in times]
            cells = [f"{a[0][0]:.2f} [{a[1][0]:.2f}, {a[2][0]:.2f}]" for a in at]
            rm, rh, _ = mean_ci(restricted_mean(det, horizon))
            half = np.flatnonzero(p >= 0.5)
            median = f"{grid_t[half[0]]:.0f}" if half.size else f"> {horizon:g}"
            out_m, _, _ = mean_ci(num(r["outside_fraction"]) for r in rs)
            red_m, red_h, _ = mean_ci(num(r["redundancy"]) for r in rs)
            trk_m, trk_h, _ = mean_ci(num(r.get("track_error_ok", "")) for r in rs)
            b_m, _, _ = mean_ci(num(r["bytes_sent"]) for r in rs)
            lines.append("| " + " | ".join([
                name, str(len(rs)), *cells, f"{rm:.0f} ± {rh:.0f}", median,
                f"{_pooled(rs, 'outside_fraction'):.3f} ({out_m:.3f})",
                f"{_pooled(rs, 'blind_fraction'):.3f}", f"{red_m:.3f} ± {red_h:.3f}",
                f"{trk_m:.2f} ± {trk_h:.2f}", f"{b_m:.3g}"]) + " |")
        if rb:
            lines += ["", f"Rao-Blackwellised, on the {rb['n']} seeds every strategy has "
                      f"(95 % paired bootstrap intervals):", "",
                      "| " + " | ".join([pair_on, *[f"P(by {t:g} s)" for t in times],
                                         "restricted mean [s]"]) + " |",
                      "|" + "---|" * (len(times) + 2)]
            for name in names:
                x = rb[name]
                cells = [_interval(x["p"][i], x["p_boot"][:, i], ".3f")
                         for i in range(len(times))]
                lines.append("| " + " | ".join([name, *cells,
                                                _interval(x["mean"], x["mean_boot"], ".1f")])
                             + " |")
        if "lawnmower" in by:
            src = "Rao-Blackwellised, " if rb else ""
            lines += ["", f"Against the parallel sweep (`lawnmower`, same seeds; {src}95 % "
                      f"bootstrap intervals): P(detected by {horizon:g} s) as a multiple of "
                      f"its, and the restricted mean time as a fraction of its:", "",
                      "| " + pair_on + f" | P(by {horizon:g} s) ratio | mean time ratio |",
                      "|---|---|---|"]
            for name in names:
                if name == "lawnmower":
                    continue
                if rb:
                    a, b = rb["lawnmower"], rb[name]
                    with np.errstate(divide="ignore", invalid="ignore"):
                        pr = _interval(b["p_h"] / a["p_h"], b["p_h_boot"] / a["p_h_boot"],
                                       ".2f")
                        tr = _interval(b["mean"] / a["mean"], b["mean_boot"] / a["mean_boot"],
                                       ".2f")
                    lines.append(f"| {name} | {pr} | {tr} |")
                else:
                    (pr, plo, phi), (tr, tlo, thi) = _ratios(by["lawnmower"], by[name],
                                                             horizon)
                    lines.append(f"| {name} | {pr:.2f} [{plo:.2f}, {phi:.2f}] | "
                                 f"{tr:.2f} [{tlo:.2f}, {thi:.2f}] |")
        first = "independent" if "independent" in by else names[0]
        for base in [first, *(b for b in baselines if b != first and b in by)]:
            lines += ["", f"Paired restricted detection time against `{base}` (same seeds; "
                      f"negative = sooner) [s]: " + ", ".join(
                          f"{name} {m:+.1f} ± {h:.1f}" for name in names
                          if name != base for m, h in [_paired_times(by[base], by[name],
                                                                     horizon)])]
            if rb:
                lines += ["", "Rao-Blackwellised: " + ", ".join(
                    f"{name} " + _interval(rb[name]["mean"] - rb[base]["mean"],
                                           rb[name]["mean_boot"] - rb[base]["mean_boot"],
                                           "+.1f")
                    for name in names if name != base)]
        fig = search_figure(d, gi, label, curves, anchors(rate, np.arange(0.0, horizon + 1)))
        lines += ["", f"![{label}]({fig})", ""]
    if pair_on != "team.strategy" and "team.strategy" in others:
        lines += _cooperation_within(d, ok, others, pair_on, hazards)
    return lines


def _cooperation_within(d: Path, ok: list[dict], others: list[str], pair_on: str,
                        hazards: dict[str, list[float]]) -> list[str]:
    """When the sections pair the variants (``pair_on``) and the strategy is a factor: each
    strategy's Rao-Blackwellised restricted detection time against ``independent`` within
    each variant and combination of the other factors, paired on the seeds (95 % paired
    bootstrap intervals, :func:`_rb_stats`)."""
    rest = [f for f in others if f != "team.strategy"]
    cells: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in ok:
        cells[(*(r[f] for f in rest), r[pair_on])][r["team.strategy"]].append(r)
    rows = []
    for key, by in cells.items():
        if "independent" not in by or len(by) < 2:
            continue
        horizon = max(num(r["search_s"]) for rs in by.values() for r in rs)
        rb = _rb_stats(d, by, hazards, horizon, [])
        if rb is None:
            continue
        label = ", ".join(f"{f} = {v}" for f, v in zip(rest, key[:-1], strict=True) if v != "")
        for name in by:
            if name != "independent":
                delta = _interval(rb[name]["mean"] - rb["independent"]["mean"],
                                  rb[name]["mean_boot"] - rb["independent"]["mean_boot"],
                                  "+.1f")
                rows.append(f"| {label or '-'} | {key[-1]} | {name} | {rb['n']} | {delta} |")
    if not rows:
        return []
    return ["", "### Cooperation within each " + pair_on, "",
            "Rao-Blackwellised restricted detection time of each strategy minus that of "
            "`independent` agents of the same " + pair_on + " (same seeds; negative = "
            "sooner; 95 % paired bootstrap intervals) [s]:", "",
            f"| other factors | {pair_on} | team.strategy | n | Δ restricted mean [s] |",
            "|---|---|---|---|---|", *rows, ""]


def _interval(point: float, boot: np.ndarray, fmt: str) -> str:
    """``point [lo, hi]`` with the 2.5 and 97.5 percentiles of its bootstrap replicates;
    the point alone when they do not vary (a deterministic strategy)."""
    boot = np.asarray(boot, dtype=float)
    boot = boot[np.isfinite(boot)]
    if not math.isfinite(point) or boot.size == 0:
        return "–"
    lo, hi = np.percentile(boot, [2.5, 97.5])
    if hi - lo < 1e-9 * max(1.0, abs(point)):
        return format(point, fmt)
    return f"{format(point, fmt)} [{format(lo, fmt)}, {format(hi, fmt)}]"


def _hazards(d: Path) -> dict[str, list[float]]:
    """Run -> its per-step detection hazards from ``steps.csv`` (in step order; absent for
    studies written before the column existed)."""
    out: dict[str, list[float]] = defaultdict(list)
    path = d / "steps.csv"
    if not path.exists():
        return out
    with path.open() as fh:
        for r in csv.DictReader(fh):
            h = r.get("hazard", "")
            if h not in ("", None):
                out[r["run"]].append(float(h))
    return out


def _step_seconds(d: Path, run: str) -> float:
    """The time step dt [s] of a study's run (its ``config.toml``)."""
    from world.scenario import load_scenario

    return float(load_scenario(d / "runs" / run / "config.toml").world.dt)


def _rb_stats(d: Path, by: dict[str, list[dict]], hazards: dict[str, list[float]], horizon: float,
              times: list[float], draws: int = 2000) -> dict | None:
    """Per strategy, the Rao-Blackwellised restricted mean and P(detected by t) for ``times``
    with bootstrap replicates on the seeds every strategy has (the same resampled seeds for
    all, so differences and ratios are paired; a fixed generator, so the report is
    reproducible); also the curve P(detected by t), t = 1 .. horizon. None when a run has no
    hazards."""
    from analysis.search import hazard_curve

    seeds = set.intersection(*({r["seed"] for r in rs} for rs in by.values()))
    seeds = sorted(seeds, key=lambda s: num(s) if num(s) is not None else 0.0)
    if not seeds or any(not hazards.get(r["run"]) for rs in by.values() for r in rs
                        if r["seed"] in seeds):
        return None
    dt = _step_seconds(d, next(iter(by.values()))[0]["run"])
    steps = round(horizon / dt)
    n = len(seeds)
    rng = np.random.default_rng(0)
    weights = np.stack([np.bincount(rng.integers(0, n, n), minlength=n)
                        for _ in range(draws)]).astype(float)
    idx = [min(max(round(t / dt) - 1, 0), steps - 1) for t in times]
    out: dict = {"n": n}
    for name, rs in by.items():
        of = {r["seed"]: np.array(hazards[r["run"]]) for r in rs}
        hz = [of[s] for s in seeds]
        surv = hazard_curve(hz, steps)
        boot = hazard_curve(hz, steps, weights)
        out[name] = {
            "mean": dt * (1.0 + surv[:-1].sum()),
            "mean_boot": dt * (1.0 + boot[:, :-1].sum(axis=1)),
            "p": 1.0 - surv[idx], "p_boot": 1.0 - boot[:, idx],
            "p_h": 1.0 - surv[-1], "p_h_boot": 1.0 - boot[:, -1],
            "curve": (dt * (1 + np.arange(steps)), 1.0 - surv)}
    return out


def _pooled(rs: list[dict], column: str) -> float:
    """A fraction of the UAV-steps before the detection (``outside_fraction``,
    ``blind_fraction``) pooled over the runs: each run's weighted by its search steps."""
    numer = den = 0.0
    for r in rs:
        f, n = num(r.get(column, "")), num(r.get("search_steps", ""))
        if f is None or n is None or not math.isfinite(f):
            continue
        numer += f * n
        den += n
    return numer / den if den else math.nan


def _paired_times(a: list[dict], b: list[dict], horizon: float) -> tuple[float, float]:
    """Mean and 95 % half-width of min(T_b, H) - min(T_a, H) over the seeds both have."""
    from analysis.search import restricted_mean

    ta = dict(zip([r["seed"] for r in a], restricted_mean(_det_times(a), horizon), strict=True))
    tb = restricted_mean(_det_times(b), horizon)
    diffs = [t - ta[r["seed"]] for r, t in zip(b, tb, strict=True) if r["seed"] in ta]
    m, h, _ = mean_ci(diffs)
    return m, h


def _det_times(rows: list[dict]) -> list[float | None]:
    return [None if r["detect_time_s"] in ("", "None") else num(r["detect_time_s"])
            for r in rows]


def _ratios(base: list[dict], other: list[dict], horizon: float, draws: int = 2000):
    """(ratio, low, high) of P(detected by ``horizon``) and of the restricted mean time,
    ``other`` over ``base``, on the seeds both have, with a 95 % paired bootstrap interval
    (resampling seeds; a fixed generator, so the report is reproducible)."""
    from analysis.search import restricted_mean

    tb = {r["seed"]: r for r in base}
    pairs = [(tb[r["seed"]], r) for r in other if r["seed"] in tb]
    a = np.array(restricted_mean(_det_times([p[0] for p in pairs]), horizon))
    b = np.array(restricted_mean(_det_times([p[1] for p in pairs]), horizon))
    fa, fb = _detected_by(pairs, 0, horizon), _detected_by(pairs, 1, horizon)

    def both(idx):
        pa, pb = fa[idx].mean(), fb[idx].mean()
        return (pb / pa if pa > 0 else math.nan), b[idx].mean() / a[idx].mean()

    point = both(np.arange(len(pairs)))
    rng = np.random.default_rng(0)
    boot = np.array([both(rng.integers(0, len(pairs), len(pairs))) for _ in range(draws)])
    out = []
    for k in range(2):
        col = boot[:, k][np.isfinite(boot[:, k])]
        lo, hi = (np.percentile(col, [2.5, 97.5]) if col.size else (math.nan, math.nan))
        out.append((point[k], float(lo), float(hi)))
    return out


def _detected_by(pairs: list[tuple[dict, dict]], side: int, horizon: float) -> np.ndarray:
    """(n,) bool: was run ``side`` of each pair detected by ``horizon``?"""
    return np.array([p[side]["detect_time_s"] not in ("", "None")
                     and num(p[side]["detect_time_s"]) <= horizon + 1e-9 for p in pairs])
