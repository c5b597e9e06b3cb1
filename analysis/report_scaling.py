"""The scaling section of ``searchtrack report`` (studies with ``scaling = true``, e.g.
studies/scaling.toml): how search and tracking, and what they cost each agent, change with
the team size M, each strategy paired against independent agents at every M.

A *cell* is a series, a team size and a strategy. A study design that sweeps ``team.agents``
is a series of its own (e.g. M = 2 .. 32 on 1 km²); designs of one team size each whose names
differ only by a trailing number are one series (``density_2`` .. ``density_64``: the area
grows with M), named without it. Per run, from its logs (:func:`run_figures`): the plan rounds
a step held (``plan_rounds`` of steps.jsonl), the plan time per agent-step, the bytes and
messages sent, and those delivered (by kind, where summary.json has ``delivered_by_kind``),
per agent-step, the wall time per step, the rms error after the first detection, and the peak
memory of an agent process where summary.json has ``peak_memory_mb`` (runs over Zenoh).
Per cell: the Rao-Blackwellised P(detected by t) and restricted mean detection time with
paired bootstrap intervals (:func:`analysis.report_search._rb_stats`, as the search section),
redundancy and tracking (means with Student-t intervals, :func:`analysis.report_stats.mean_ci`)
and those costs; then each strategy against independent agents of the same M on the same
seeds (:func:`gains`), the runs' wall times per cell (what the study costs), the per-run
figures as ``scaling.csv`` and the figures against M (analysis/report_figures.py).
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from analysis.report_figures import scaling_figures
from analysis.report_search import _hazards, _interval, _paired_times, _rb_stats
from analysis.report_stats import mean_ci, num

__all__ = ["TIME_FRACTIONS", "gains", "run_figures", "scaling_section", "series_of"]

TIME_FRACTIONS = (0.25, 0.5, 1.0)     # P(detected by t) at these fractions of the run length

FIGURES = ("plan_rounds_mean", "plan_rounds_max", "plan_ms", "bytes_per_agent_step",
           "msgs_per_agent_step", "delivered_per_agent_step", "plan_delivered_per_agent_step",
           "likelihood_delivered_per_agent_step", "wall_step_s", "first_step_s", "startup_s",
           "run_wall_s", "rmse_after_detection", "peak_agent_mb", "peak_agent_max_mb")


def series_of(designs: dict[str, dict[str, list]]) -> dict[str, str]:
    """Design -> the name of its series: the design's own when it sweeps ``team.agents``
    (or does not set it), its name without a trailing number (and the separator before it)
    when it has one team size (``density_16`` -> ``density``)."""
    out = {}
    for name, factors in designs.items():
        if len(factors.get("team.agents", [])) == 1:
            out[name] = re.sub(r"[ _.\-]*\d+$", "", name) or name
        else:
            out[name] = name
    return out


def _run_length(d: Path, run: str) -> tuple[float, float]:
    """The time step dt and the length ``run.steps`` dt of a study's run [s] (its
    ``config.toml``): the censoring time of its cell's detection figures."""
    from world.scenario import load_scenario

    sc = load_scenario(d / "runs" / run / "config.toml")
    return float(sc.world.dt), float(sc.run.steps * sc.world.dt)


def _jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x]


def run_figures(run_dir: Path) -> dict:
    """The scaling figures of one finished run, from its ``summary.json``, ``steps.jsonl``
    and ``timings.jsonl``: ``agents`` M, ``agent_steps`` (the agent records logged, Σ_k M_k
    over the steps, an agent that is down logging none), ``plan_rounds_mean`` and
    ``plan_rounds_max`` over the steps; ``plan_ms`` the mean plan time of an agent-step [ms]
    and ``wall_step_s`` the mean wall time of a step [s], both over the steps after the first
    (``first_step_s``: the first, which holds the one-time set-up of the planners); bytes,
    messages sent, and messages delivered in all and by kind (``plan``, ``likelihood``, from
    ``delivered_by_kind`` where the summary has it), each divided by ``agent_steps``;
    ``startup_s``, ``run_wall_s`` (the run's own wall time), ``rmse_after_detection`` [m] and
    the mean and largest peak memory of an agent process [MB] (``peak_memory_mb``, where the
    summary has it). A figure the run does not have is NaN."""
    summary = json.loads((run_dir / "summary.json").read_text())
    lines = _jsonl(run_dir / "steps.jsonl")
    timings = _jsonl(run_dir / "timings.jsonl")
    agent_steps = sum(len(x["agents"]) for x in lines)
    rounds = [x["plan_rounds"] for x in lines if "plan_rounds" in x]
    plan = [a["plan_s"] for t in timings[1:] for a in t["agents"]]
    walls = [t["wall_s"] for t in timings[1:]]
    nan = math.nan

    def per_agent_step(value) -> float:
        return float(value) / agent_steps if value is not None and agent_steps else nan

    kinds = summary.get("delivered_by_kind")
    peak = summary.get("peak_memory_mb")
    peak = peak if isinstance(peak, dict) else {}
    after = summary.get("rmse_after_detection")
    return {
        "agents": int(summary.get("agents", len(lines[0]["poses"]) if lines else 0)),
        "agent_steps": agent_steps,
        "plan_rounds_mean": float(np.mean(rounds)) if rounds else nan,
        "plan_rounds_max": float(max(rounds)) if rounds else nan,
        "plan_ms": 1e3 * float(np.mean(plan)) if plan else nan,
        "wall_step_s": float(np.mean(walls)) if walls else nan,
        "first_step_s": float(timings[0]["wall_s"]) if timings else nan,
        "bytes_per_agent_step": per_agent_step(summary.get("bytes_sent")),
        "msgs_per_agent_step": per_agent_step(summary.get("messages_sent")),
        "delivered_per_agent_step": per_agent_step(summary.get("messages_delivered")),
        "plan_delivered_per_agent_step": (per_agent_step(kinds.get("plan", 0))
                                          if isinstance(kinds, dict) else nan),
        "likelihood_delivered_per_agent_step": (per_agent_step(kinds.get("likelihood", 0))
                                                if isinstance(kinds, dict) else nan),
        "startup_s": float(summary.get("startup_s", nan)),
        "run_wall_s": float(summary.get("wall_s", nan)),
        "rmse_after_detection": nan if after is None else float(after),
        "peak_agent_mb": float(peak["agent_mean"]) if peak.get("agent_mean") else nan,
        "peak_agent_max_mb": float(peak["agent_max"]) if peak.get("agent_max") else nan,
    }


def _cells(d: Path, ok: list[dict], pair_on: str, series: dict[str, str]
           ) -> tuple[dict[tuple, dict[str, list[dict]]], dict[str, dict]]:
    """(series, M) -> strategy -> the runs.csv rows, in the study's order (M ascending within
    a series); and run hash -> :func:`run_figures` (a run two designs share, read once)."""
    figs: dict[str, dict] = {}
    cells: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in ok:
        if r["run"] not in figs:
            figs[r["run"]] = run_figures(d / "runs" / r["run"])
        name = series.get(r.get("design", ""), r.get("design", "")) or "all"
        cells[(name, figs[r["run"]]["agents"])][r.get(pair_on, "all")].append(r)
    order = {name: i for i, name in enumerate(dict.fromkeys(k[0] for k in cells))}
    return dict(sorted(cells.items(), key=lambda kv: (order[kv[0][0]], kv[0][1]))), figs


def _mean(rows: list[dict], value) -> tuple[float, float, int]:
    return mean_ci(value(r) for r in rows)


def _fmt(m: float, h: float, fmt: str) -> str:
    """``m ± h``: h in ``fmt``'s fixed decimals (unsigned), or two significant digits."""
    if not math.isfinite(m):
        return "–"
    if not math.isfinite(h):
        return format(m, fmt)
    return f"{format(m, fmt)} ± {format(h, fmt.lstrip('+') if fmt.endswith('f') else '.2g')}"


def _ci(point: float, boot) -> tuple[float, float, float]:
    """(point, 2.5 %, 97.5 %) of bootstrap replicates (NaNs when there are none)."""
    boot = np.asarray(boot, dtype=float)
    boot = boot[np.isfinite(boot)]
    if not math.isfinite(point) or boot.size == 0:
        return math.nan, math.nan, math.nan
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(point), float(lo), float(hi)


def gains(rb: dict, base: str = "independent") -> dict[str, dict]:
    """Each strategy of a cell's Rao-Blackwellised statistics (``rb`` of
    :func:`analysis.report_search._rb_stats`, bootstrap replicates drawn on the same seeds
    for all) against ``base``: ``delta`` its restricted mean detection time minus base's [s],
    ``time_ratio`` their ratio (< 1: sooner) and ``p_ratio`` the ratio of P(detected by the
    run's length) (> 1: more often), each as (point, 2.5 %, 97.5 %) of the paired
    bootstrap."""
    out = {}
    a = rb[base]
    for name, b in rb.items():
        if name in (base, "n"):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            out[name] = {
                "delta": _ci(b["mean"] - a["mean"], b["mean_boot"] - a["mean_boot"]),
                "time_ratio": _ci(b["mean"] / a["mean"], b["mean_boot"] / a["mean_boot"]),
                "p_ratio": _ci(b["p_h"] / a["p_h"] if a["p_h"] > 0 else math.nan,
                               b["p_h_boot"] / a["p_h_boot"])}
    return out


def _paired(rows: list[dict], ref: list[dict], value) -> tuple[float, float, int]:
    """Mean and 95 % half-width of value(row) - value(ref row) over the seeds both have
    where both are numbers."""
    by = {r["seed"]: value(r) for r in ref}
    diffs = [value(r) - by[r["seed"]] for r in rows if r["seed"] in by]
    return mean_ci(x for x in diffs if math.isfinite(x))


def scaling_section(d: Path, ok: list[dict], factors: list[str], pair_on: str,
                    meta: dict) -> list[str]:
    """The scaling section's lines (module docstring); writes ``scaling.csv`` and the
    figures into ``d``."""
    series = series_of(meta.get("designs") or {})
    cells, figs = _cells(d, ok, pair_on, series)
    hazards = _hazards(d)
    label = "strategy" if pair_on in ("variant", "team.strategy") else pair_on

    def fig(name: str):
        return lambda r: figs[r["run"]][name]

    lines = ["", "## Scaling: against the team size M", "",
             "A cell is a series, a team size M and a strategy. Detection: Rao-Blackwellised "
             "P(detected by t) and restricted mean time E[min(T, run length)] (95 % paired "
             "bootstrap intervals over the seeds every strategy of the cell has, as in the "
             "search section); redundancy and tracked as there; the rms error of the agents' "
             "means after the first detection over the runs that detected. Costs, per "
             "agent-step (an agent's step): plan rounds a step held (mean, and the largest in "
             "brackets), plan time, bytes and messages sent and delivered (plan / likelihood "
             "where the runs count them by kind); the wall time of a step (one process: the "
             "whole team's step) and the first step's (the planners' one-time set-up), the "
             "steps after the first; the run's start-up (its processes' start over Zenoh). "
             "Plan time is the wall time of an agent's decisions, "
             "which share the cores with the other agents' (threads of one process, or "
             "processes over Zenoh): with more agents than cores it grows with M however "
             "little each plans. Peak memory of an agent process where the runs have it "
             "(over Zenoh). Means ± 95 % intervals over the seeds.", ""]
    gain_points, cost_points = [], []
    det_rows, cost_rows, gain_rows = [], [], []
    for (name, m), by in cells.items():
        dt, horizon = _run_length(d, next(iter(by.values()))[0]["run"])
        times = sorted({max(round(f * horizon / dt), 1) * dt for f in TIME_FRACTIONS})
        rb = _rb_stats(d, by, hazards, horizon, times)
        for strat, rs in by.items():
            x = rb[strat] if rb else None
            p_cells = ([_interval(x["p"][i], x["p_boot"][:, i], ".3f")
                        for i in range(len(times))] if x else ["–"] * len(times))
            rmean = _interval(x["mean"], x["mean_boot"], ".1f") if x else "–"
            red = _mean(rs, lambda r: num(r["redundancy"]))
            trk = _mean(rs, lambda r: num(r.get("track_error_ok", "")))
            rms = _mean(rs, fig("rmse_after_detection"))
            left = sum(r["detect_time_s"] in ("", "None") for r in rs)   # still searching
            det_rows.append((name, m, strat, len(rs), left, p_cells, rmean, red, trk, rms,
                             times))
            stats = {k: _mean(rs, fig(k)) for k in FIGURES}
            stats["rounds_max"] = max((figs[r["run"]]["plan_rounds_max"] for r in rs),
                                      default=math.nan)
            cost_rows.append((name, m, strat, len(rs), stats))
            cost_points.append({"series": name, "M": m, "strategy": strat,
                                **{k: stats[k][:2] for k in ("plan_rounds_mean", "plan_ms",
                                                              "bytes_per_agent_step",
                                                              "wall_step_s")}})
        if rb and "independent" in by:
            for strat, g in gains(rb).items():
                ref = by["independent"]
                red = _paired(by[strat], ref, lambda r: num(r["redundancy"]))
                rms = _paired(by[strat], ref, fig("rmse_after_detection"))
                plain = _paired_times(ref, by[strat], horizon)
                tail = all(any(r["detect_time_s"] in ("", "None") for r in by[s])
                           for s in (strat, "independent"))
                gain_rows.append((name, m, strat, rb["n"], g, red, rms, plain, tail))
                gain_points.append({"series": name, "M": m, "strategy": strat, **g,
                                    "biased": not tail})
    any_kind = any(math.isfinite(s["plan_delivered_per_agent_step"][0])
                   for *_, s in cost_rows)
    any_peak = any(math.isfinite(s["peak_agent_mb"][0]) for *_, s in cost_rows)
    lines += _detection_table(det_rows, label)
    lines += _cost_table(cost_rows, label, any_kind, any_peak)
    lines += _gain_table(gain_rows, label)
    lines += _cost_of_study(ok, cells, figs)
    _write_csv(d, ok, figs, series, pair_on)
    lines += ["", "Per run: `scaling.csv` (one row per run of each design)."]
    for f in scaling_figures(d, gain_points, cost_points):
        lines += ["", f"![{f}]({f})"]
    return [*lines, ""]


def _detection_table(rows: list, label: str) -> list[str]:
    out = []
    for (name, m, strat, n, left, p_cells, rmean, red, trk, rms, times) in rows:
        if not out or out[-1][0] != name:
            out.append((name, times, []))
        out[-1][2].append(f"| {m} | {strat} | {n} | {left} | " + " | ".join(p_cells)
                          + f" | {rmean} | {_fmt(red[0], red[1], '.3f')} | "
                          f"{_fmt(trk[0], trk[1], '.2f')} | {_fmt(rms[0], rms[1], '.1f')} "
                          f"({rms[2]}) |")
    lines = []
    for name, times, body in out:
        lines += ["", f"### Detection and tracking: {name}", "",
                  "| M | " + label + " | n | undetected | "
                  + " | ".join(f"RB P(by {t:g} s)" for t in times)
                  + " | RB restricted mean [s] | redundancy | tracked | rms after "
                  "detection [m] (runs) |", "|" + "---|" * (len(times) + 8), *body]
    lines += ["", "Undetected: the runs still searching at the run's end. Where there are "
              "none, every run of the strategy left the Rao-Blackwellised estimate's risk set "
              "by its detection, so the RB curve stops falling at the last of them: its "
              "P(by t) beyond it is too low and its restricted mean too high. Read the "
              "0/1 figures there (the search section, and the last column below)."]
    return lines


def _cost_table(rows: list, label: str, any_kind: bool, any_peak: bool) -> list[str]:
    head = ["M", label, "n", "rounds / step", "plan / agent-step [ms]",
            "bytes sent / agent-step", "messages sent / agent-step",
            "delivered / agent-step" + (" (plan / likelihood)" if any_kind else ""),
            "wall / step [s]", "first step [s]", "start-up [s]", "run wall [s]"]
    if any_peak:
        head.append("peak / agent process [MB] (largest)")
    lines, current = [], None
    for name, m, strat, n, s in rows:
        if name != current:
            current = name
            lines += ["", f"### Costs: {name}", "", "| " + " | ".join(head) + " |",
                      "|" + "---|" * len(head)]
        delivered = _fmt(*s["delivered_per_agent_step"][:2], ".3g")
        if any_kind:
            delivered += (f" ({s['plan_delivered_per_agent_step'][0]:.3g} / "
                          f"{s['likelihood_delivered_per_agent_step'][0]:.3g})")
        cells = [str(m), strat, str(n),
                 f"{s['plan_rounds_mean'][0]:.2f} ({s['rounds_max']:g})",
                 _fmt(*s["plan_ms"][:2], ".3g"), _fmt(*s["bytes_per_agent_step"][:2], ".4g"),
                 _fmt(*s["msgs_per_agent_step"][:2], ".3g"), delivered,
                 _fmt(*s["wall_step_s"][:2], ".3g"), _fmt(*s["first_step_s"][:2], ".3g"),
                 _fmt(*s["startup_s"][:2], ".3g"), _fmt(*s["run_wall_s"][:2], ".3g")]
        if any_peak:
            cells.append(f"{_fmt(*s['peak_agent_mb'][:2], '.0f')} "
                         f"({s['peak_agent_max_mb'][0]:.0f})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _gain_table(rows: list, label: str) -> list[str]:
    if not rows:
        return []

    def iv(x: tuple[float, float, float], fmt: str) -> str:
        p, lo, hi = x
        if not math.isfinite(p):
            return "–"
        if not (math.isfinite(lo) and hi - lo > 1e-9 * max(1.0, abs(p))):
            return format(p, fmt)
        return f"{format(p, fmt)} [{format(lo, fmt)}, {format(hi, fmt)}]"

    lines = ["", "### Against independent agents at each M", "",
             "Same seeds; Rao-Blackwellised detection with 95 % paired bootstrap intervals: "
             "the restricted mean detection time minus independent agents' [s] and as a "
             "fraction of theirs (< 1: sooner), P(detected by the run's length) as a multiple "
             "of theirs; the paired differences of redundancy and of the rms error after "
             "detection (seeds where both detected) with Student-t intervals; and the "
             "restricted mean's paired difference from the 0/1 outcomes (Student t). † : a "
             "side without a run undetected at the end, whose RB figures are biased (above); "
             "the 0/1 difference holds there.", "",
             "| series | M | " + label + " | n | Δ restricted mean [s] | time ratio | "
             "P(by end) ratio | Δ redundancy | Δ rms after detection [m] | Δ restricted "
             "mean, 0/1 [s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, m, strat, n, g, red, rms, plain, tail in rows:
        mark = "" if tail else " †"
        lines.append(f"| {name} | {m} | {strat}{mark} | {n} | {iv(g['delta'], '+.1f')} | "
                     f"{iv(g['time_ratio'], '.3f')} | {iv(g['p_ratio'], '.3f')} | "
                     f"{_fmt(red[0], red[1], '+.3f')} | {_fmt(rms[0], rms[1], '+.1f')} | "
                     f"{_fmt(plain[0], plain[1], '+.1f')} |")
    return lines


def _cost_of_study(ok: list[dict], cells: dict, figs: dict[str, dict]) -> list[str]:
    """The runs' own wall times (summary.json ``wall_s``) per series and M: what a cell
    costs, a run shared by two designs counted once in the total."""
    lines = ["", "### Cost of the study", "",
             "The runs' own wall times as recorded (summary.json; a worker also spends a "
             "little on each run's measures, and its first run on loading the kernels); one "
             "seed of M costs the sum over the strategies; the study's elapsed time is about "
             "the total over the runs divided by the workers running in parallel.", "",
             "| series | M | runs | wall per run [s] (largest) | one seed, all strategies [s] "
             "| the cell's runs [s] |", "|---|---|---|---|---|---|"]
    for (name, m), by in cells.items():
        rs = [r for rows in by.values() for r in rows]
        walls = [figs[r["run"]]["run_wall_s"] for r in rs]
        seeds = {r["seed"] for r in rs}
        lines.append(f"| {name} | {m} | {len(rs)} | {np.mean(walls):.1f} ({max(walls):.1f}) | "
                     f"{sum(walls) / max(len(seeds), 1):.1f} | {sum(walls):.0f} |")
    distinct = {r["run"]: figs[r["run"]]["run_wall_s"] for r in ok}
    seeds = {r["seed"] for r in ok}
    total = sum(distinct.values())
    lines += ["", f"In all: {len(distinct)} distinct runs, {total:.0f} s of run wall time "
              f"({total / max(len(seeds), 1):.0f} s a seed)."]
    return lines


def _write_csv(d: Path, ok: list[dict], figs: dict[str, dict], series: dict[str, str],
               pair_on: str) -> None:
    cols = ["run", "series", "design", "agents", pair_on, "seed", "agent_steps", *FIGURES]
    with (d / "scaling.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        for r in ok:
            f = figs[r["run"]]
            w.writerow({"run": r["run"], "series": series.get(r.get("design", ""), ""),
                        "design": r.get("design", ""), pair_on: r.get(pair_on, ""),
                        "seed": r["seed"], **{k: f[k] for k in ("agents", "agent_steps",
                                                               *FIGURES)}})
