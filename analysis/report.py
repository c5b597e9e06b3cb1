"""``searchtrack report DIR``: a study's tables and figures as REPORT.md.

Means with 95 % confidence intervals (Student t over seeds) per factor combination, and,
when ``team.strategy`` is a factor, the paired differences between strategies on the same
seeds (every other factor held equal), which cancel most of the seed-to-seed variation.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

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


def _num(v: str):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def write_report(study_dir: str | Path) -> Path:
    """Write ``REPORT.md`` (and ``report_entropy.png``) into the study directory."""
    d = Path(study_dir)
    meta = json.loads((d / "study.json").read_text())
    factors = list(meta["factors"])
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
    for key in sorted(groups):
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
    if "team.strategy" in factors:
        lines += _paired(ok, factors)
    figure = _figure(d, groups, factors, summary)
    if figure:
        lines += ["", f"![mean entropy]({figure})"]
    out = d / "REPORT.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def _paired(ok: list[dict], factors: list[str]) -> list[str]:
    """Paired differences of each strategy against the first one, per other-factor level."""
    others = [f for f in factors if f != "team.strategy"]
    levels = sorted({r["team.strategy"] for r in ok})
    base = "independent" if "independent" in levels else levels[0]
    lines = ["", f"## Paired differences against `{base}` (same seeds; negative = better)",
             "", "| " + " | ".join([*others, "strategy", "n", "Δ mean entropy", "Δ rmse"])
             + " |", "|" + "---|" * (len(others) + 4)]
    by = defaultdict(dict)
    for r in ok:
        key = tuple(r[f] for f in others)
        by[(key, r["team.strategy"])][r["seed"]] = r
    for (key, strat), runs in sorted(by.items()):
        if strat == base or (key, base) not in by:
            continue
        ref = by[(key, base)]
        seeds = sorted(set(runs) & set(ref))
        cells = [*key, strat, str(len(seeds))]
        for metric in ("mean_entropy", "rmse"):
            diffs = [_num(runs[s][metric]) - _num(ref[s][metric]) for s in seeds
                     if _num(runs[s][metric]) is not None and _num(ref[s][metric]) is not None]
            m, h, _ = mean_ci(diffs)
            cells.append(f"{m:+.3g} ± {h:.2g}" if math.isfinite(h) else f"{m:+.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _figure(d: Path, groups, factors, summary) -> str | None:
    if not groups:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(groups)
    means = [summary[(k, "mean_entropy")][0] for k in keys]
    halves = [summary[(k, "mean_entropy")][1] for k in keys]
    halves = [h if math.isfinite(h) else 0.0 for h in halves]
    fig, ax = plt.subplots(figsize=(max(5.0, 0.6 * len(keys) + 2), 4), dpi=110)
    ax.bar(range(len(keys)), means, yerr=halves, capsize=3, color="C0")
    ax.set_xticks(range(len(keys)))
    ax.set_xticklabels([", ".join(k) for k in keys], rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("mean entropy of the belief [nats] (95 % CI)")
    ax.set_xlabel(", ".join(factors))
    fig.tight_layout()
    name = "report_entropy.png"
    fig.savefig(d / name)
    plt.close(fig)
    return name
