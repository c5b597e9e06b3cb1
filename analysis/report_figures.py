"""The figures of ``searchtrack report`` (analysis/report.py): each ``build_*`` function
returns a :class:`matplotlib.figure.Figure`, built without pyplot (no backend is touched,
nothing is registered), and its saver writes it as ``report_*.png`` into the study directory
and returns the file's name for REPORT.md.

The mean entropy per factor combination (:func:`build_entropy_figure`), the checked steps'
gaps against the coupling bound (:func:`build_bound_figure`), the metrics against one swept
factor (:func:`build_line_figure`) or a map over two (:func:`build_map_figure`), chosen per
design by :func:`sweep_figures`; the paired differences against independent agents
(:func:`build_paired_figure`); the search section's detection curves
(:func:`build_search_figure`); and the scaling section's gains against independent agents
and costs against the team size (:func:`build_scaling_gain_figure`,
:func:`build_scaling_cost_figure`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analysis.report_stats import mean_ci, num

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["bound_figure", "build_bound_figure", "build_entropy_figure", "build_line_figure",
           "build_map_figure", "build_paired_figure", "build_scaling_cost_figure",
           "build_scaling_gain_figure", "build_search_figure", "entropy_figure",
           "paired_figure", "scaling_figures", "search_figure", "sweep_figures"]


def _new_figure(**kwargs) -> Figure:
    """A figure built without pyplot: no backend is touched, nothing is registered."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _save(fig: Figure | None, d: Path, name: str, **kwargs) -> str | None:
    """Save ``fig`` as ``d / name``; the name, or None when there is no figure."""
    if fig is None:
        return None
    fig.savefig(d / name, **kwargs)
    return name


def entropy_figure(d: Path, groups, factors, summary) -> str | None:
    """:func:`build_entropy_figure` saved as ``report_entropy.png`` in ``d``; its name."""
    return _save(build_entropy_figure(groups, factors, summary), d, "report_entropy.png")


def build_entropy_figure(groups, factors, summary) -> Figure | None:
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


def bound_figure(d: Path, steps) -> str:
    """:func:`build_bound_figure` saved as ``report_bound.png`` in ``d``; its name."""
    return _save(build_bound_figure(steps), d, "report_bound.png")


def build_bound_figure(steps) -> Figure:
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


def sweep_figures(d: Path, ok: list[dict], factors: list[str], meta: dict) -> list[str]:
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
    """:func:`build_line_figure` saved in ``d``; its name."""
    return _save(build_line_figure(rows, x, series_cols, dname), d,
                 f"report_{(dname or 'sweep').replace(' ', '_')}.png")


def build_line_figure(rows: list[dict], x: str, series_cols: list[str], dname: str) -> Figure:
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
            stats_ = [mean_ci(num(r[metric]) for r in group if float(r[x]) == v)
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
    """:func:`build_map_figure` saved in ``d``; its name."""
    return _save(build_map_figure(rows, swept, series_cols, dname), d,
                 f"report_{(dname or 'map').replace(' ', '_')}.png")


def build_map_figure(rows: list[dict], swept: list[str], series_cols: list[str],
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
                vals = [num(r["mean_entropy"]) for r in group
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


def paired_figure(d: Path, ok: list[dict], factors: list[str], pair_on: str) -> str | None:
    """:func:`build_paired_figure` saved as ``report_paired.png`` in ``d``; its name, or
    None if there is no such figure."""
    return _save(build_paired_figure(ok, factors, pair_on), d, "report_paired.png")


def build_paired_figure(ok: list[dict], factors: list[str], pair_on: str) -> Figure | None:
    """Paired Δ mean entropy against independent agents, and bytes sent per run, for each
    strategy (or variant), against the one other factor if there is one (e.g. team size);
    None if the study has several other factors."""
    others = [f for f in factors if f not in (pair_on, "design")]
    levels = sorted({r[pair_on] for r in ok})
    if len(others) > 1 or "independent" not in levels:
        return None
    x = others[0] if others else None
    xs = sorted({r[x] if x else "" for r in ok},
                key=lambda v: (num(v) is None, num(v) or 0.0, v))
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
            m, h, _ = mean_ci(num(runs[s]["mean_entropy"]) - num(ref[s]["mean_entropy"])
                              for s in seeds)
            means.append(m)
            halves.append(h if math.isfinite(h) else 0.0)
            sent = [num(r["bytes_sent"]) for r in runs.values()]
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


def search_figure(d: Path, index: int, label: str, curves: dict, anchor: dict) -> str:
    """:func:`build_search_figure` saved as ``report_search_<index>.png`` in ``d``; its
    name."""
    return _save(build_search_figure(label, curves, anchor), d, f"report_search_{index}.png",
                 bbox_inches="tight")


def build_search_figure(label: str, curves: dict, anchor: dict) -> Figure:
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


def scaling_figures(d: Path, gains: list[dict], costs: list[dict]) -> list[str]:
    """:func:`build_scaling_gain_figure` and :func:`build_scaling_cost_figure` saved as
    ``report_scaling_gain.png`` and ``report_scaling_cost.png`` in ``d``; their names (none
    for a figure without points)."""
    order = list(dict.fromkeys(p["strategy"] for p in [*costs, *gains]))   # one colour each
    out = [_save(build_scaling_gain_figure(gains, order), d, "report_scaling_gain.png"),
           _save(build_scaling_cost_figure(costs, order), d, "report_scaling_cost.png")]
    return [name for name in out if name]


def _against_m(ax, points: list[dict], key: str, interval: str,
               strategies: list[str] | None = None) -> None:
    """One line per strategy (a colour, by its place in ``strategies``) and series (a line
    style) of ``points[i][key]`` against M: ``interval`` "boot" for (point, low, high), "t"
    for (mean, half-width)."""
    strategies = strategies or list(dict.fromkeys(p["strategy"] for p in points))
    series = list(dict.fromkeys(p["series"] for p in points))
    styles = ("-o", "--s", ":^", "-.v")
    for si, name in enumerate(series):
        for ci, strat in enumerate(strategies):
            pts = sorted((p for p in points if p["series"] == name and p["strategy"] == strat),
                         key=lambda p: p["M"])
            if not pts:
                continue
            xs = [p["M"] for p in pts]
            if interval == "boot":
                ys = [p[key][0] for p in pts]
                err = [[max(p[key][0] - p[key][1], 0.0) if math.isfinite(p[key][1]) else 0.0
                        for p in pts],
                       [max(p[key][2] - p[key][0], 0.0) if math.isfinite(p[key][2]) else 0.0
                        for p in pts]]
            else:
                ys = [p[key][0] for p in pts]
                err = [p[key][1] if math.isfinite(p[key][1]) else 0.0 for p in pts]
            ax.errorbar(xs, ys, yerr=err, fmt=styles[si % len(styles)], color=f"C{ci}",
                        capsize=3, ms=4, label=f"{strat}, {name}" if len(series) > 1 else strat)
            bad = [(p["M"], p[key][0]) for p in pts if p.get("biased")]
            if bad:                         # a point the table marks as biased: crossed out
                ax.plot(*zip(*bad, strict=True), "x", color="k", ms=9)
    ax.set_xscale("log", base=2)
    ms = sorted({p["M"] for p in points})
    ax.set_xticks(ms, [str(m) for m in ms])
    ax.minorticks_off()
    ax.set_xlabel("team size M")
    ax.grid(alpha=0.3)


def build_scaling_gain_figure(gains: list[dict],
                              strategies: list[str] | None = None) -> Figure | None:
    """Each strategy against independent agents at each M (``gains``: {series, M,
    strategy, time_ratio, p_ratio, biased}, each ratio (point, 2.5 %, 97.5 %) of a paired
    bootstrap): the restricted mean detection time as a fraction of independent agents',
    and P(detected by the run's length) as a multiple of theirs, a point crossed out where
    ``biased``; a colour per strategy by its place in ``strategies``; None without points.
    """
    if not gains:
        return None
    fig = _new_figure(figsize=(10, 4.0), dpi=110)
    axes = fig.subplots(1, 2)
    _against_m(axes[0], gains, "time_ratio", "boot", strategies)
    _against_m(axes[1], gains, "p_ratio", "boot", strategies)
    for ax in axes:
        ax.axhline(1.0, color="k", lw=0.8)
    axes[0].set_ylabel("restricted mean detection time\n÷ independent's (RB; < 1 sooner)")
    axes[1].set_ylabel("P(detected by the run's end)\n÷ independent's (RB; > 1 more often)")
    axes[0].legend(fontsize=7)
    fig.suptitle("cooperation against independent agents, paired on seeds (95 % bootstrap "
                 "intervals; x: no run of a side undetected at the end, biased)", fontsize=9)
    fig.tight_layout()
    return fig


def build_scaling_cost_figure(costs: list[dict],
                              strategies: list[str] | None = None) -> Figure | None:
    """What a strategy costs against M (``costs``: {series, M, strategy, plan_rounds_mean,
    plan_ms, bytes_per_agent_step, wall_step_s}, each (mean, 95 % half-width) over seeds):
    plan rounds a step, plan time and bytes sent per agent-step, wall time per step; a colour
    per strategy by its place in ``strategies``; None without points."""
    if not costs:
        return None
    fig = _new_figure(figsize=(10, 7.2), dpi=110)
    axes = fig.subplots(2, 2).ravel()
    for ax, key, ylabel in zip(axes, ("plan_rounds_mean", "plan_ms", "bytes_per_agent_step",
                                      "wall_step_s"),
                               ("plan rounds per step", "plan time per agent-step [ms]",
                                "bytes sent per agent-step", "wall time per step [s]"),
                               strict=True):
        _against_m(ax, costs, key, "t", strategies)
        ax.set_ylabel(ylabel)
    for ax in axes[1:]:
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle("costs against the team size (means, 95 % intervals over seeds)", fontsize=9)
    fig.tight_layout()
    return fig
