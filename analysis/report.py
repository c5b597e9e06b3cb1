"""``searchtrack report DIR``: a study's tables and figures as REPORT.md.

Means with 95 % confidence intervals (Student t over seeds) per factor combination; when
the study compares variants or strategies, the paired differences between them on the same
seeds (every other factor held equal), which cancel most of the seed-to-seed variation; the
step-by-step check of the coupling bound on the two-agent runs, if the study asked for it
(the fraction of steps where the gap is within the bound, and every step where it is not);
and a figure per design: metrics against a swept factor with their intervals, or a map over
two swept factors.

This module writes the text; the figures are built and saved by analysis/report_figures.py,
the search section (time to the first detection) by analysis/report_search.py, the scaling
section (against the team size) by analysis/report_scaling.py, and all use
:func:`analysis.report_stats.mean_ci`.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections import defaultdict
from pathlib import Path

from analysis.report_figures import bound_figure, entropy_figure, paired_figure, sweep_figures
from analysis.report_scaling import scaling_section
from analysis.report_search import search_section
from analysis.report_stats import mean_ci, num

__all__ = ["check_docs", "write_report"]

HEADLINE = ("mean_entropy", "final_entropy", "rmse", "in_view_fraction", "bytes_sent",
            "plan_ms_per_step", "plan_cpu_ms_per_step")


def _level_key(key: tuple) -> tuple:
    """Sort factor levels numerically where they are numbers (blank: a design's absent
    factor, first)."""
    return tuple((0, 0.0, "") if v == "" else (1, num(v), "") if num(v) is not None
                 else (2, 0.0, v) for v in key)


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
            m, h, _ = mean_ci(num(r.get(metric, "")) for r in group)
            summary[(key, metric)] = (m, h)
            cells.append(f"{m:.3g} ± {h:.2g}" if math.isfinite(h) else f"{m:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failed runs", "", "| run | seed | error |", "|---|---|---|"]
        lines += [f"| {r['run']} | {r['seed']} | {r['error']} |" for r in failed]
    pair_on = "variant" if "variant" in factors else "team.strategy"
    declared = list(meta.get("factors", {}))
    if pair_on not in factors and len(declared) == 1 and declared[0] in factors:
        pair_on = declared[0]          # a study of one other factor (in each design)
    name = meta["name"]
    if pair_on in factors:
        lines += _paired(ok, factors, pair_on, block=f"{name}:paired")
        levels = {r[pair_on] for r in ok}
        if {"adaptive", "greedy"} <= levels:   # what adaptive saves, and what it costs
            lines += _paired(ok, factors, pair_on, base="greedy", only=("adaptive",),
                             block=f"{name}:paired-vs-greedy")
        for extra in meta.get("baselines", []):   # [study] baselines: paired against these
            if extra != "independent" and extra in levels:
                lines += _paired(ok, factors, pair_on, base=extra,
                                 only=tuple(sorted(levels - {extra, "independent"})),
                                 block=f"{name}:paired-vs-{extra}")
        fig = paired_figure(d, ok, factors, pair_on)
        if fig:
            lines += ["", f"![paired differences]({fig})"]
    lines += _first_level_section(ok, meta, pair_on if pair_on in factors else None)
    if meta.get("bound_check"):
        lines += _bound_section(d, ok, meta["bound_check"], block=f"{name}:bound")
    if meta.get("search"):
        lines += search_section(d, ok, factors, pair_on, meta.get("baselines", []))
    if meta.get("scaling"):
        lines += scaling_section(d, ok, factors, pair_on, meta)
    sweeps = sweep_figures(d, ok, factors, meta)
    if sweeps:
        lines += ["", "## Against the swept factors (means, 95 % intervals over seeds)", ""]
        lines += [f"![{name}]({name})" for name in sweeps]
    figure = entropy_figure(d, groups, factors, summary)
    if figure:
        lines += ["", f"![mean entropy]({figure})"]
    out = d / "REPORT.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def _cell(diffs: list[float]) -> tuple[str, bool]:
    """A paired difference as ``+m ± h`` (95 % CI) and whether its interval excludes 0; "0"
    when every pair was equal (a level that changes nothing here)."""
    if diffs and all(x == 0.0 for x in diffs):
        return "0", False
    m, h, _ = mean_ci(diffs)
    if not math.isfinite(h):
        return f"{m:+.3f}", False
    return f"{m:+.3f} ± {h:.3f}", abs(m) > h


def _first_level_section(ok: list[dict], meta: dict, pair_on: str | None) -> list[str]:
    """What each level of a one-factor design costs against that design's first level (the
    communication study's ideal link): the paired difference of the mean entropy on the same
    seeds [nats], 95 % CI, one row per design, each cell ``A / B`` over the levels of
    ``pair_on`` (the strategies), bold where an interval excludes 0. Between the markers
    ``<!-- report: STUDY:first_level -->`` and ``<!-- /report -->``, so a page that quotes the
    table can be checked against the study (:func:`check_docs`)."""
    designs = {name: f for name, f in meta.get("designs", {}).items()
               if len(f) == 1 and len(next(iter(f.values()))) > 1}
    if not designs:
        return []
    sides = (list(meta.get("factors", {}).get(pair_on) or meta.get("variants", {}))
             if pair_on else [None])

    def level(v):         # a level as the study file gives it: a number, or a name
        n = num(v) if isinstance(v, str) else v
        return v if n is None else n

    by: dict[tuple, dict] = defaultdict(dict)
    for r in ok:
        if r.get("design") in designs:
            (factor,) = designs[r["design"]]
            by[(r["design"], r.get(pair_on) if pair_on else None, level(r[factor]))][
                r["seed"]] = num(r["mean_entropy"])
    width = max(len(next(iter(f.values()))) for f in designs.values()) - 1
    label = " / ".join(sides) if pair_on else "the team"
    lines = ["", "## Against each design's first level", "",
             f"Paired differences of the mean entropy from the design's first level on the "
             f"same seeds [nats], 95 % CI, {label} (bold: the interval excludes 0).", "",
             f"<!-- report: {meta['name']}:first_level -->",
             "| design: factor, levels | " + " | ".join(f"level {i + 1}" for i in range(width))
             + " |", "|---|" + "---|" * width]
    for name, f in designs.items():
        ((factor, values),) = f.items()
        first, *rest = (level(v) for v in values)
        cells = []
        for level in rest:
            parts = []
            for side in sides:
                ref, got = by[(name, side, first)], by[(name, side, level)]
                text, sure = _cell([got[k] - ref[k] for k in sorted(ref) if k in got])
                parts.append(f"**{text}**" if sure else text)
            cells.append(" / ".join(parts))
        cells += [""] * (width - len(rest))
        shown = [f"{v:g}" if isinstance(v, int | float) else str(v) for v in (first, *rest)]
        lines.append(f"| {name}: `{factor}` {', '.join(shown[1:])} (from {shown[0]}) | "
                     + " | ".join(cells) + " |")
    return [*lines, "<!-- /report -->"]


def _blocks(text: str) -> dict[str, str]:
    """The ``<!-- report: STUDY:NAME -->`` ... ``<!-- /report -->`` blocks of a page, by
    ``STUDY:NAME`` (the study's name, then the table's: ``first_level``, ``paired``,
    ``paired-vs-greedy``, ``bound``)."""
    return {m.group(1): m.group(2).strip() for m in re.finditer(
        r"<!-- report: ([\w.-]+:[\w.-]+) -->\n(.*?)<!-- /report -->", text, re.S)}


def check_docs(study_dir: str | Path, page: str | Path) -> list[str]:
    """Write the study's REPORT.md, then compare each table ``page`` quotes from it (its
    ``<!-- report: STUDY:NAME -->`` blocks, STUDY the study's name; blocks of other studies
    are left alone) with the report's: the problems found, each naming the block and the
    first line that differs; none when the page tells the study's truth."""
    study = json.loads((Path(study_dir) / "study.json").read_text())["name"]
    report = _blocks(write_report(study_dir).read_text())
    quoted = {k: v for k, v in _blocks(Path(page).read_text()).items()
              if k.split(":")[0] == study}
    if not quoted:
        return [f"{page}: quotes no table of study {study!r} (no <!-- report: {study}:NAME "
                f"--> block)"]
    problems = []
    for name, text in quoted.items():
        if name not in report:
            problems.append(f"{page}: block {name!r} is not in {study_dir}'s report "
                            f"(it has: {', '.join(sorted(report)) or 'none'})")
            continue
        if text == report[name]:
            continue
        said, truth = text.splitlines(), report[name].splitlines()
        n = next((i for i, (a, b) in enumerate(zip(said, truth, strict=False)) if a != b),
                 min(len(said), len(truth)))
        problems.append(f"{page}: block {name!r}, line {n + 1}: the page says\n  "
                        f"{said[n] if n < len(said) else '(nothing)'}\nthe study says\n  "
                        f"{truth[n] if n < len(truth) else '(nothing)'}")
    return problems


def _paired(ok: list[dict], factors: list[str], pair_on: str = "team.strategy",
            base: str | None = None, only: tuple[str, ...] | None = None, *,
            block: str) -> list[str]:
    """Paired differences of each strategy (or variant; or those in ``only``) against
    ``base`` (default: independent agents, or the first level), per level of the other
    factors; the table between ``<!-- report: BLOCK -->`` markers (:func:`check_docs`)."""
    others = [f for f in factors if f != pair_on]
    levels = sorted({r[pair_on] for r in ok})
    if base is None:
        base = "independent" if "independent" in levels else levels[0]
    label = {"variant": "variant", "team.strategy": "strategy"}.get(pair_on, pair_on)
    lines = ["", f"## Paired differences against `{base}` (same seeds; negative = better)",
             "", f"<!-- report: {block} -->",
             "| " + " | ".join([*others, label, "n", "Δ mean entropy", "Δ rmse",
                                    "Δ bytes sent"]) + " |", "|" + "---|" * (len(others) + 5)]
    by = defaultdict(dict)
    for r in ok:
        key = tuple(r[f] for f in others)
        by[(key, r[pair_on])][r["seed"]] = r
    for (key, strat), runs in sorted(by.items(), key=lambda kv: (_level_key(kv[0][0]),
                                                                 _level_key(kv[0][1:]))):
        if strat == base or (key, base) not in by or (only and strat not in only):
            continue
        ref = by[(key, base)]
        seeds = sorted(set(runs) & set(ref))
        cells = [*key, strat, str(len(seeds))]
        for metric in ("mean_entropy", "rmse", "bytes_sent"):
            diffs = [num(runs[s][metric]) - num(ref[s][metric]) for s in seeds
                     if num(runs[s][metric]) is not None and num(ref[s][metric]) is not None]
            m, h, _ = mean_ci(diffs)
            cells.append(f"{m:+.3g} ± {h:.2g}" if math.isfinite(h) else f"{m:+.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, "<!-- /report -->"]


def _bound_section(d: Path, ok: list[dict], which: str, block: str) -> list[str]:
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
        f"<!-- report: {block} -->",
        "| runs | steps | gap ≤ bound (independent − full) | gap ≤ bound (greedy − full) "
        "| gap ≤ bound where the independent plans were not beaten on their own costs "
        "| mean gap ind − full [nats] | mean gap greedy − full [nats] | mean bound [nats] |",
        "|---|---|---|---|---|---|---|---|",
        f"| {len(checks)} | {n} | {within}/{n} ({100 * within / n:.1f} %) | {within_g}/{n} "
        f"({100 * within_g / n:.1f} %) | {opt_within}/{len(opt)} "
        f"({100 * opt_within / max(len(opt), 1):.1f} %) | {gap[0]:.3g} ± {gap[1]:.2g} | "
        f"{gap_g[0]:.3g} ± {gap_g[1]:.2g} | {bound[0]:.3g} ± {bound[1]:.2g} |",
        "<!-- /report -->"]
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
    fig = bound_figure(d, steps)
    return [*lines, "", f"![bound check]({fig})"]
