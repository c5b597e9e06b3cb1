"""Figures of one run."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from world.footprint import view_footprints
from world.scenario import Scenario

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_run"]


def plot_run(scenario: Scenario, records: list[dict], path: str | Path,
             belief: np.ndarray | None = None) -> Figure:
    """Trajectories, last footprints, the target's track and the entropy over time, with the
    first detection marked (or a plain note that the target was not found), saved to
    ``path``; returns the figure (built without pyplot: no backend is touched)."""
    from matplotlib.figure import Figure

    g = scenario.grid
    fig = Figure(figsize=(11, 5), dpi=110)
    ax, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.1, 1]})
    poses = np.array([r["poses"] for r in records])                 # (K, M, 3)
    target = np.array([r["target"] for r in records])

    def of(r: dict, j: int) -> dict | None:     # agent j's record (None while it is down)
        return next((a for a in r["agents"] if a.get("agent", j) == j), None)

    for j in range(poses.shape[1]):
        ax.plot(poses[:, j, 0], poses[:, j, 1], lw=1.2, label=f"UAV {j}")
        u = records[-1]["controls"][j] if "controls" in records[-1] else 0.0
        _, c = view_footprints(poses[-1, j], u or 0.0, scenario.platform(j),
                               scenario.world.gravity)
        ax.fill(c[:, 0], c[:, 1], alpha=0.25)
        est = np.array([of(r, j)["mean"] if of(r, j) else [np.nan, np.nan] for r in records])
        if j == 0:
            ax.plot(est[:, 0], est[:, 1], ":", color="0.4", lw=0.8, label="estimate (UAV 0)")
    ax.plot(target[:, 0], target[:, 1], "k-", lw=2, label="target")
    ax.plot(target[-1, 0], target[-1, 1], "k*", ms=12)
    first = next((i for i, r in enumerate(records) if any(a["detected"] for a in r["agents"])),
                 None)
    found_at = None if first is None else (records[first]["step"] + 1) * scenario.world.dt
    if first is not None:
        ax.plot(target[first, 0], target[first, 1], "o", mfc="none", mec="red", ms=14, mew=2,
                label=f"first detection, t = {found_at:.0f} s")
        who = sorted({j for a in records[first]["agents"] for j in a["detected"]})
        ax.plot(poses[first, who, 0], poses[first, who, 1], "x", color="red", ms=8)
    else:
        ax.text(0.02, 0.02, f"target NOT found in {len(records) * scenario.world.dt:.0f} s",
                transform=ax.transAxes, color="red", fontsize=10, weight="bold")
    ax.set_xlim(g.x0, g.x0 + g.width)
    ax.set_ylim(g.y0, g.y0 + g.height)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{scenario.team.agents} UAVs, {scenario.team.strategy} / "
                 f"{scenario.team.coupling}, N = {scenario.planner.horizon}", fontsize=9)
    steps = [r["step"] for r in records]
    for j in range(poses.shape[1]):
        ax2.plot(steps, [of(r, j)["entropy"] if of(r, j) else np.nan for r in records], lw=1,
                 label=f"UAV {j} belief")
    if found_at is not None:
        ax2.axvline(records[first]["step"], color="red", lw=1, ls="--",
                    label=f"first detection ({found_at:.0f} s)")
    ax2.set_xlabel("step k [s]")
    ax2.set_ylabel("entropy of the belief [nats]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    return fig
