"""``searchtrack report DIR``: a study's tables and figures as REPORT.md.

Means with 95 % confidence intervals (Student t over seeds) per factor combination; when
the study compares variants or strategies, the paired differences between them on the same
seeds (every other factor held equal), which cancel most of the seed-to-seed variation; the
step-by-step check of the coupling bound on the two-agent runs, if the study asked for it
(the fraction of steps where the gap is within the bound, and every step where it is not);
and a figure per design: metrics against a swept factor with their intervals, or a map over
two swept factors.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["mean_ci", "write_report"]

HEADLINE = ("mean_entropy", "final_entropy", "rmse", "in_view_fraction", "bytes_sent",
            "plan_ms_per_step")


def mean_ci(values) -> tuple[float, float, int]:
    """Mean and half-width of its 95 % confidence interval (Student t), and n."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(x[0]), math.nan, 1
    half = stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)
    return float(x.mean()), float(half), n


def _level_key(key: tuple) -> tuple:
    """Sort factor levels numerically where they are numbers (blank: a design's absent
    factor, first)."""
    return tuple((0, 0.0, "") if v == "" else (1, _num(v), "") if _num(v) is not None
                 else (2, 0.0, v) for v in key)


def _num(v: str):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def write_report(study_dir: str | Path) -> Path:
    """Write ``REPORT.md`` (and ``report_entropy.png``) into the study directory."""
    d = Path(study_dir)
    meta = json.loads((d / "study.json").read_text())
    factors = list(meta.get("columns", meta["factors"]))
    with (d / "runs.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    ok = [r for r in rows if r["status"] == "ok"]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in ok:
        groups[tuple(r[f] for f in factors)].append(r)
    lines = [f"# Study {meta['name']}", "",
             f"{len(rows)} runs ({len(rows) - len(ok)} failed) over {meta['transport']}; "
             f"factors {', '.join(factors) or 'none'}; seeds {meta['seeds']}.", "",
             "## Means with 95 % confidence intervals", "",
             "| " + " | ".join([*factors, "n", *HEADLINE]) + " |",
             "|" + "---|" * (len(factors) + 1 + len(HEADLINE))]
    summary = {}
    for key in sorted(groups, key=_level_key):
        cells = [*key]
        group = groups[key]
        cells.append(str(len(group)))
        for metric in HEADLINE:
            m, h, _ = mean_ci(_num(r[metric]) for r in group)
            summary[(key, metric)] = (m, h)
            cells.append(f"{m:.3g} ± {h:.2g}" if math.isfinite(h) else f"{m:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failed runs", "", "| run | seed | error |", "|---|---|---|"]
        lines += [f"| {r['run']} | {r['seed']} | {r['error']} |" for r in failed]
    pair_on = "variant" if "variant" in factors else "team.strategy"
    if pair_on in factors:
        lines += _paired(ok, factors, pair_on)
        levels = {r[pair_on] for r in ok}
        if {"adaptive", "greedy"} <= levels:   # what adaptive saves, and what it costs
            lines += _paired(ok, factors, pair_on, base="greedy", only=("adaptive",))
        fig = _paired_figure(d, ok, factors, pair_on)
        if fig:
            lines += ["", f"![paired differences]({fig})"]
    if meta.get("bound_check"):
        lines += _bound_section(d, ok, meta["bound_check"])
    if meta.get("search"):
        lines += _search_section(d, ok, factors, pair_on)
    sweeps = _sweep_figures(d, ok, factors, meta)
    if sweeps:
        lines += ["", "## Against the swept factors (means, 95 % intervals over seeds)", ""]
        lines += [f"![{name}]({name})" for name in sweeps]
    figure = _figure(d, groups, factors, summary)
    if figure:
        lines += ["", f"![mean entropy]({figure})"]
    out = d / "REPORT.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def _paired(ok: list[dict], factors: list[str], pair_on: str = "team.strategy",
            base: str | None = None, only: tuple[str, ...] | None = None) -> list[str]:
    """Paired differences of each strategy (or variant; or those in ``only``) against
    ``base`` (default: independent agents, or the first level), per level of the other
    factors."""
    others = [f for f in factors if f != pair_on]
    levels = sorted({r[pair_on] for r in ok})
    if base is None:
        base = "independent" if "independent" in levels else levels[0]
    label = "variant" if pair_on == "variant" else "strategy"
    lines = ["", f"## Paired differences against `{base}` (same seeds; negative = better)",
             "", "| " + " | ".join([*others, label, "n", "Δ mean entropy", "Δ rmse",
                                    "Δ bytes sent"]) + " |", "|" + "---|" * (len(others) + 5)]
    by = defaultdict(dict)
    for r in ok:
        key = tuple(r[f] for f in others)
        by[(key, r[pair_on])][r["seed"]] = r
    for (key, strat), runs in sorted(by.items(), key=lambda kv: (_level_key(kv[0][0]),
                                                                 kv[0][1])):
        if strat == base or (key, base) not in by or (only and strat not in only):
            continue
        ref = by[(key, base)]
        seeds = sorted(set(runs) & set(ref))
        cells = [*key, strat, str(len(seeds))]
        for metric in ("mean_entropy", "rmse", "bytes_sent"):
            diffs = [_num(runs[s][metric]) - _num(ref[s][metric]) for s in seeds
                     if _num(runs[s][metric]) is not None and _num(ref[s][metric]) is not None]
            m, h, _ = mean_ci(diffs)
            cells.append(f"{m:+.3g} ± {h:.2g}" if math.isfinite(h) else f"{m:+.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _new_figure(**kwargs) -> Figure:
    """A figure built without pyplot: no backend is touched, nothing is registered."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _figure(d: Path, groups, factors, summary) -> str | None:
    """:func:`_build_figure` saved as ``report_entropy.png`` in ``d``; its name."""
    fig = _build_figure(groups, factors, summary)
    if fig is None:
        return None
    name = "report_entropy.png"
    fig.savefig(d / name)
    return name


def _build_figure(groups, factors, summary) -> Figure | None:
    """The mean entropy (95 % CI) per factor combination; None without groups."""
    if not groups:
        return None
    keys = sorted(groups)
    means = [summary[(k, "mean_entropy")][0] for k in keys]
    halves = [summary[(k, "mean_entropy")][1] for k in keys]
    halves = [h if math.isfinite(h) else 0.0 for h in halves]
    fig = _new_figure(figsize=(max(5.0, 0.6 * len(keys) + 2), 4), dpi=110)
    ax = fig.subplots()
    ax.bar(range(len(keys)), means, yerr=halves, capsize=3, color="C0")
    ax.set_xticks(range(len(keys)))
    ax.set_xticklabels([", ".join(k) for k in keys], rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("mean entropy of the belief [nats] (95 % CI)")
    ax.set_xlabel(", ".join(factors))
    fig.tight_layout()
    return fig


def _bound_section(d: Path, ok: list[dict], which: str) -> list[str]:
    """The coupling-bound check aggregated over the checked runs (analysis/boundcheck.py)."""
    checks = {}
    for r in ok:
        f = d / "runs" / r["run"] / "bound_check.json"
        if f.exists() and r["run"] not in checks:
            checks[r["run"]] = (r, json.loads(f.read_text()))
    lines = ["", f"## The coupling bound, step by step (two-agent `{which}` runs)", ""]
    if not checks:
        return [*lines, "No two-agent run of it was checked."]
    steps = [(r, x) for r, c in checks.values() for x in c["rows"]]
    n = len(steps)
    within = sum(x["within"] for _, x in steps)
    within_g = sum(x.get("within_greedy", True) for _, x in steps)
    gap = mean_ci(x["gap"] for _, x in steps)
    gap_g = mean_ci(x.get("gap_greedy", math.nan) for _, x in steps)
    bound = mean_ci(x["bound"] for _, x in steps)
    opt = [x for _, x in steps if not x.get("independent_suboptimal", False)]
    opt_within = sum(x["within"] for x in opt)
    lines += [
        "At every checked step, from the run's belief and poses, the independent, greedy and "
        "fully cooperative plans are computed with common random numbers; the gaps are the "
        "team's expected-entropy cost (Eq. 3, summed over the horizon) of the independent "
        "(or greedy) plans minus that of the full ones, and the bound is the coupling upper "
        "bound sum_t Î_t (Eq. 23) at the independent plans.", "",
        "| runs | steps | gap ≤ bound (independent − full) | gap ≤ bound (greedy − full) "
        "| gap ≤ bound where the independent plans were not beaten on their own costs "
        "| mean gap ind − full [nats] | mean gap greedy − full [nats] | mean bound [nats] |",
        "|---|---|---|---|---|---|---|---|",
        f"| {len(checks)} | {n} | {within}/{n} ({100 * within / n:.1f} %) | {within_g}/{n} "
        f"({100 * within_g / n:.1f} %) | {opt_within}/{len(opt)} "
        f"({100 * opt_within / max(len(opt), 1):.1f} %) | {gap[0]:.3g} ± {gap[1]:.2g} | "
        f"{gap_g[0]:.3g} ± {gap_g[1]:.2g} | {bound[0]:.3g} ± {bound[1]:.2g} |"]
    bad = [(r, x) for r, x in steps if not (x["within"] and x.get("within_greedy", True))]
    if bad:
        bad.sort(key=lambda rx: -(max(rx[1]["gap"], rx[1].get("gap_greedy", -math.inf))
                                 - rx[1]["bound"]))
        premise = sum(x.get("independent_suboptimal", False) for _, x in bad)
        lines += ["", f"Steps where a gap exceeds the bound: {len(bad)}. At {premise} of them "
                  "the full plans also beat the independent plans on the sum of the "
                  "individual costs, i.e. the budgeted local optimiser missed the independent "
                  "optimum the bound's argument assumes; the others are the bound's own "
                  "misses (it ignores redundancy between different time steps; the costs are "
                  "Monte-Carlo estimates). Worst first, at most 20:", "",
                  "| run | seed | step | gap ind − full | gap greedy − full | bound | "
                  "independent optimiser beaten by |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['run']} | {r['seed']} | {x['step']} | {x['gap']:.3g} | "
                  f"{x.get('gap_greedy', math.nan):.3g} | {x['bound']:.3g} | "
                  f"{x.get('individual_gain_of_full', math.nan):.3g} |"
                  for r, x in bad[:20]]
    else:
        lines += ["", "The gap never exceeds the bound."]
    fig = _bound_figure(d, steps)
    return [*lines, "", f"![bound check]({fig})"]


def _bound_figure(d: Path, steps) -> str:
    """:func:`_build_bound_figure` saved as ``report_bound.png`` in ``d``; its name."""
    name = "report_bound.png"
    _build_bound_figure(steps).savefig(d / name)
    return name


def _build_bound_figure(steps) -> Figure:
    """The checked steps' gaps against the coupling bound."""
    b = np.array([x["bound"] for _, x in steps])
    g = np.array([x["gap"] for _, x in steps])
    gg = np.array([x.get("gap_greedy", math.nan) for _, x in steps])
    fig = _new_figure(figsize=(4.8, 4.2), dpi=110)
    ax = fig.subplots()
    top = max(float(np.nanmax(b)), float(np.nanmax(g)), 1e-3) * 1.05
    ax.plot([0, top], [0, top], "k--", lw=1, label="gap = bound")
    ax.scatter(b, g, s=10, alpha=0.6, label="independent − full")
    ax.scatter(b, gg, s=10, alpha=0.6, marker="x", label="greedy − full")
    ax.set_xlabel("coupling bound Σ Î at the independent plans [nats]")
    ax.set_ylabel("team-cost gap to full cooperation [nats]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


_ZERO_IS_UNLIMITED = ("comms.bandwidth", "comms.comm_range")


def _sweep_figures(d: Path, ok: list[dict], factors: list[str], meta: dict) -> list[str]:
    """Per design (or for the whole study): mean entropy and rms error against each swept
    numeric factor, one line per level of the other factors; for two swept numeric factors, a
    map of the mean entropy per level of the others."""
    designs = meta.get("designs") or {"": meta["factors"]}
    out = []
    for dname, dfactors in designs.items():
        rows = [r for r in ok if not dname or r.get("design") == dname]
        swept = [f for f in dfactors if len(dfactors[f]) > 1
                 and all(isinstance(v, int | float) and not isinstance(v, bool)
                         for v in dfactors[f])]
        # the other factors that vary within this design's rows name the series
        series_cols = [f for f in factors if f not in swept and f != "design"
                       and len({r.get(f, "") for r in rows}) > 1]
        if len(swept) == 1:
            out.append(_line_figure(d, rows, swept[0], series_cols, dname))
        elif len(swept) == 2:
            out.append(_map_figure(d, rows, swept, series_cols, dname))
    return out


def _series(rows: list[dict], cols: list[str]) -> dict[tuple, list[dict]]:
    by: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        by[tuple(r.get(c, "") for c in cols)].append(r)
    return dict(sorted(by.items()))


def _line_figure(d: Path, rows: list[dict], x: str, series_cols: list[str], dname: str) -> str:
    """:func:`_build_line_figure` saved in ``d``; its name."""
    name = f"report_{(dname or 'sweep').replace(' ', '_')}.png"
    _build_line_figure(rows, x, series_cols, dname).savefig(d / name)
    return name


def _build_line_figure(rows: list[dict], x: str, series_cols: list[str], dname: str) -> Figure:
    """Mean entropy and rms error against the swept factor ``x``, a line per series."""
    fig = _new_figure(figsize=(9, 3.6), dpi=110)
    axes = fig.subplots(1, 2)
    levels_all = sorted({float(r[x]) for r in rows})
    # 0 means "unlimited" for these limits: drawn at the right end of a log axis, as ∞
    unlimited = x in _ZERO_IS_UNLIMITED and 0.0 in levels_all and len(levels_all) > 1
    finite = [v for v in levels_all if v > 0]
    at_inf = 2.0 * max(finite) if unlimited else 0.0

    def pos(v: float) -> float:
        return at_inf if unlimited and v == 0.0 else v

    for key, group in _series(rows, series_cols).items():
        levels = sorted({float(r[x]) for r in group}, key=pos)
        for ax, metric in zip(axes, ("mean_entropy", "rmse"), strict=True):
            stats_ = [mean_ci(_num(r[metric]) for r in group if float(r[x]) == v)
                      for v in levels]
            ax.errorbar([pos(v) for v in levels], [m for m, _, _ in stats_],
                        yerr=[h if math.isfinite(h) else 0.0 for _, h, _ in stats_],
                        marker="o", capsize=3, label=", ".join(key) or "all")
    axes[0].set_ylabel("mean entropy [nats]")
    axes[1].set_ylabel("rms error of the estimate mean [m]")
    for ax in axes:
        ax.set_xlabel(x + (" (∞ = unlimited)" if unlimited else ""))
        if unlimited:
            ax.set_xscale("log")
            ticks = [*finite, at_inf]
            ax.set_xticks(ticks, [f"{v:g}" for v in finite] + ["∞"])
            ax.minorticks_off()
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{dname or 'study'}: 95 % intervals over seeds", fontsize=9)
    fig.tight_layout()
    return fig


def _map_figure(d: Path, rows: list[dict], swept: list[str], series_cols: list[str],
                dname: str) -> str:
    """:func:`_build_map_figure` saved in ``d``; its name."""
    name = f"report_{(dname or 'map').replace(' ', '_')}.png"
    _build_map_figure(rows, swept, series_cols, dname).savefig(d / name)
    return name


def _build_map_figure(rows: list[dict], swept: list[str], series_cols: list[str],
                      dname: str) -> Figure:
    """Maps of the mean entropy over the two swept factors, one per series."""
    series = _series(rows, series_cols)
    fig = _new_figure(figsize=(4.4 * len(series), 3.8), dpi=110)
    axes = fig.subplots(1, len(series), squeeze=False)
    def order(key: str) -> list[float]:
        """Levels from the mildest limit to the harshest (0 = unlimited first)."""
        levels = sorted({float(r[key]) for r in rows})
        if key in _ZERO_IS_UNLIMITED and 0.0 in levels:
            return [0.0, *sorted((v for v in levels if v > 0), reverse=True)]
        return levels

    def label(key: str, v: float) -> str:
        return "∞" if key in _ZERO_IS_UNLIMITED and v == 0.0 else f"{v:g}"

    xs, ys = order(swept[0]), order(swept[1])
    grids = {}
    for key, group in series.items():
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                vals = [_num(r["mean_entropy"]) for r in group
                        if float(r[swept[0]]) == xv and float(r[swept[1]]) == yv]
                grid[i, j] = mean_ci(vals)[0]
        grids[key] = grid
    lo = np.nanmin([np.nanmin(g) for g in grids.values()])
    hi = np.nanmax([np.nanmax(g) for g in grids.values()])
    for ax, (key, grid) in zip(axes[0], grids.items(), strict=True):
        im = ax.imshow(grid, origin="lower", cmap="viridis", vmin=lo, vmax=hi, aspect="auto")
        for i in range(len(ys)):
            for j in range(len(xs)):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="w")
        ax.set_xticks(range(len(xs)), [label(swept[0], v) for v in xs])
        ax.set_yticks(range(len(ys)), [label(swept[1], v) for v in ys])
        ax.set_xlabel(swept[0])
        ax.set_ylabel(swept[1])
        ax.set_title(", ".join(key) or "all", fontsize=8)
    fig.colorbar(im, ax=axes[0].tolist(), label="mean entropy [nats]")
    return fig


def _paired_figure(d: Path, ok: list[dict], factors: list[str], pair_on: str) -> str | None:
    """:func:`_build_paired_figure` saved as ``report_paired.png`` in ``d``; its name, or
    None if there is no such figure."""
    fig = _build_paired_figure(ok, factors, pair_on)
    if fig is None:
        return None
    name = "report_paired.png"
    fig.savefig(d / name)
    return name


def _build_paired_figure(ok: list[dict], factors: list[str], pair_on: str) -> Figure | None:
    """Paired Δ mean entropy against independent agents, and bytes sent per run, for each
    strategy (or variant), against the one other factor if there is one (e.g. team size);
    None if the study has several other factors."""
    others = [f for f in factors if f not in (pair_on, "design")]
    levels = sorted({r[pair_on] for r in ok})
    if len(others) > 1 or "independent" not in levels:
        return None
    x = others[0] if others else None
    xs = sorted({r[x] if x else "" for r in ok},
                key=lambda v: (_num(v) is None, _num(v) or 0.0, v))
    by: dict[tuple, dict] = defaultdict(dict)
    for r in ok:
        by[(r[x] if x else "", r[pair_on])][r["seed"]] = r
    fig = _new_figure(figsize=(10, 3.8), dpi=110)
    axes = fig.subplots(1, 2)
    shown = [v for v in levels if v != "independent"]
    width = 0.8 / max(len(shown), 1)
    for i, v in enumerate(shown):
        means, halves, kbytes = [], [], []
        for xv in xs:
            runs, ref = by.get((xv, v), {}), by.get((xv, "independent"), {})
            seeds = sorted(set(runs) & set(ref))
            m, h, _ = mean_ci(_num(runs[s]["mean_entropy"]) - _num(ref[s]["mean_entropy"])
                              for s in seeds)
            means.append(m)
            halves.append(h if math.isfinite(h) else 0.0)
            sent = [_num(r["bytes_sent"]) for r in runs.values()]
            kbytes.append(np.mean(sent) / 1e3 if sent else math.nan)
        pos = np.arange(len(xs)) + (i - (len(shown) - 1) / 2) * width
        axes[0].bar(pos, means, width, yerr=halves, capsize=2, label=v)
        axes[1].bar(pos, kbytes, width, label=v)
    for ax in axes:
        ax.set_xticks(range(len(xs)), xs)
        ax.set_xlabel(x or "")
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("Δ mean entropy vs independent [nats]\n(paired, 95 % CI; < 0 better)")
    axes[1].set_ylabel("bytes sent per run [kB]")
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


# --- search ----------------------------------------------------------------------------------

SEARCH_TIMES = (60.0, 120.0, 200.0, 300.0, 400.0)


def _search_section(d: Path, ok: list[dict], factors: list[str], pair_on: str) -> list[str]:
    """Detection curves (P(detected by t), Wilson intervals) per strategy against the ideal-
    coverage and random-search anchors, one figure per combination of the other factors;
    a table of P(detected by t), the restricted mean and the median time to detection, time
    outside the area and redundancy before the detection, tracking after it and bytes; the
    same detection figures Rao-Blackwellised (from the per-step hazards given each run's
    path, :func:`analysis.search.hazard_curve`, with paired bootstrap intervals over seeds);
    the strategies against the parallel sweep (``lawnmower``: ratios of P(detected by the
    run's length) and of the restricted mean) and cooperation against ``independent``
    (paired differences of the restricted detection time)."""
    from analysis.search import anchors, detection_curve, restricted_mean
    from analysis.study import TRACK_ERROR_M

    others = [f for f in factors if f not in (pair_on,)]
    groups: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in ok:
        groups[tuple(r[f] for f in others)][r[pair_on]].append(r)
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
        horizon = max(_num(r["search_s"]) for rs in by.values() for r in rs)
        rate = _num(next(iter(by.values()))[0]["sweep_rate"])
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
            out_m, _, _ = mean_ci(_num(r["outside_fraction"]) for r in rs)
            red_m, red_h, _ = mean_ci(_num(r["redundancy"]) for r in rs)
            trk_m, trk_h, _ = mean_ci(_num(r.get("track_error_ok", "")) for r in rs)
            b_m, _, _ = mean_ci(_num(r["bytes_sent"]) for r in rs)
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
        base = "independent" if "independent" in by else names[0]
        lines += ["", f"Paired restricted detection time against `{base}` (same seeds; "
                  f"negative = sooner) [s]: " + ", ".join(
                      f"{name} {m:+.1f} ± {h:.1f}" for name in names
                      if name != base for m, h in [_paired_times(by[base], by[name], horizon)])]
        if rb:
            lines += ["", "Rao-Blackwellised: " + ", ".join(
                f"{name} " + _interval(rb[name]["mean"] - rb[base]["mean"],
                                       rb[name]["mean_boot"] - rb[base]["mean_boot"], "+.1f")
                for name in names if name != base)]
        fig = _search_figure(d, gi, label, curves, anchors(rate, np.arange(0.0, horizon + 1)))
        lines += ["", f"![{label}]({fig})", ""]
    return lines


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
    seeds = sorted(seeds, key=lambda s: _num(s) if _num(s) is not None else 0.0)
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
    num = den = 0.0
    for r in rs:
        f, n = _num(r.get(column, "")), _num(r.get("search_steps", ""))
        if f is None or n is None or not math.isfinite(f):
            continue
        num += f * n
        den += n
    return num / den if den else math.nan


def _paired_times(a: list[dict], b: list[dict], horizon: float) -> tuple[float, float]:
    """Mean and 95 % half-width of min(T_b, H) - min(T_a, H) over the seeds both have."""
    from analysis.search import restricted_mean

    ta = dict(zip([r["seed"] for r in a], restricted_mean(_det_times(a), horizon), strict=True))
    tb = restricted_mean(_det_times(b), horizon)
    diffs = [t - ta[r["seed"]] for r, t in zip(b, tb, strict=True) if r["seed"] in ta]
    m, h, _ = mean_ci(diffs)
    return m, h


def _det_times(rows: list[dict]) -> list[float | None]:
    return [None if r["detect_time_s"] in ("", "None") else _num(r["detect_time_s"])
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
                     and _num(p[side]["detect_time_s"]) <= horizon + 1e-9 for p in pairs])


def _search_figure(d: Path, index: int, label: str, curves: dict, anchor: dict) -> str:
    """:func:`_build_search_figure` saved as ``report_search_<index>.png`` in ``d``; its
    name."""
    name = f"report_search_{index}.png"
    _build_search_figure(label, curves, anchor).savefig(d / name, bbox_inches="tight")
    return name


def _build_search_figure(label: str, curves: dict, anchor: dict) -> Figure:
    """Detection curves per strategy (``{name: (t, p, lo, hi, rb curve or None)}``) against
    the ``anchor`` curves."""
    fig = _new_figure(figsize=(7.5, 4.8), dpi=110)
    ax = fig.subplots()
    for name, (t, p, lo, hi, rb) in curves.items():
        line, = ax.step(t, p, where="post", label=str(name))
        ax.fill_between(t, lo, hi, step="post", alpha=0.15, color=line.get_color())
        if rb is not None:     # the Rao-Blackwellised curve, the same colour, dashed
            ax.plot(np.concatenate([[0.0], rb[0]]), np.concatenate([[0.0], rb[1]]), "--",
                    lw=1.0, color=line.get_color())
    t_a = np.arange(len(next(iter(anchor.values()))))
    for (name, v), style in zip(anchor.items(), ("k--", "k:"), strict=False):
        ax.plot(t_a, v, style, label=name)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("P(target detected by t)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title((label or "detection") + "\nsteps: the 0/1 outcomes (Wilson bands); dashed: "
                 "Rao-Blackwellised", fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    return fig
