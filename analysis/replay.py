"""``searchtrack replay RUN --gif FILE``: an animation of one run.

A run is a function of its config and seed, so the replay re-runs ``RUN/config.toml`` in
memory (same code, same seeds: the same run, which it checks step by step against
``RUN/steps.jsonl``) and draws, per step, agent 0's belief as a heat map, the UAV tracks and
footprints, the target (on streets, the street map's centre lines too), and the team
messages in flight at mid-step (sent, not yet delivered: a line from where the sender was
to where the receiver was, dashed for plans, solid for likelihoods) and the ones the links
lost that step (a red cross at the sender). :func:`replay_figure` gives one frame as a
``matplotlib.figure.Figure``. Figures are built without pyplot, so the caller's backend is
left alone.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analysis.view.frames import in_flight
from world.core import team_footprints
from world.scenario import load_scenario

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["ReplayMismatch", "in_flight", "replay", "replay_figure"]


class ReplayMismatch(RuntimeError):
    """The re-run did not reproduce the logged run (different code or a corrupted log)."""


def _rerun(run_dir: Path):
    """Re-run ``run_dir``'s config in memory, checked against its log: (scenario, the step
    lines, agent 0's belief per step, the team messages)."""
    from analysis.launch.run import run_team

    scenario = load_scenario(run_dir / "config.toml")
    logged = [json.loads(x) for x in (run_dir / "steps.jsonl").read_text().splitlines() if x]
    beliefs: dict[int, np.ndarray] = {}

    def capture(agent: int, step: int, posterior: np.ndarray) -> None:
        if agent == 0:
            beliefs[step] = posterior.copy()

    lines: list[dict] = []
    messages: list[dict] = []
    run_team(scenario, None, progress=lines.append, belief_observer=capture,
             message_observer=messages.append)
    for a, b in zip(lines, logged, strict=False):
        if a["target"] != b["target"] or a["agents"] != b["agents"]:
            raise ReplayMismatch(f"step {a['step']}: the re-run differs from {run_dir}")
    return scenario, lines, beliefs, messages


def _new_figure() -> Figure:
    """The replay's figure, built without pyplot (no backend is touched)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 6), dpi=90)
    fig.subplots()
    return fig


def _draw(ax, scenario, lines: list[dict], beliefs: dict[int, np.ndarray],
          messages: list[dict], line: dict) -> None:
    """Draw the frame of step ``line`` on ``ax`` (cleared first)."""
    g = scenario.grid
    extent = (g.x0, g.x0 + g.width, g.y0, g.y0 + g.height)
    k = line["step"]
    ax.clear()
    b = beliefs[k]
    ax.imshow(np.log10(b + 1e-12), origin="lower", extent=extent, cmap="viridis",
              vmin=-8, vmax=max(-1.0, float(np.log10(b.max()))))
    poses = np.array([r["poses"] for r in lines[:k + 1]])
    _, corners = team_footprints(scenario, np.array(line["poses"]),
                                 np.array(line["controls"]))
    if scenario.target.model == "streets":     # the street map's centre lines
        from world.streets import street_network

        net = street_network(scenario)
        for a, b_ in net.edges:
            ax.plot(*zip(net.nodes[a], net.nodes[b_], strict=True), color="0.75", lw=0.4)
    for j in range(poses.shape[1]):
        ax.plot(poses[:, j, 0], poses[:, j, 1], "w-", lw=1)
        ax.fill(corners[j][:, 0], corners[j][:, 1], color=f"C{j + 1}", alpha=0.4)
    ax.plot(*line["target"], "r*", ms=12)
    flying, lost = in_flight(messages, k, scenario.world.dt)
    for m in flying:
        if m["from"] is not None and m["to"] is not None:
            ax.plot([m["from"][0], m["to"][0]], [m["from"][1], m["to"][1]],
                    "--" if m["msg"] == "plan" else "-", color="w", lw=0.8, alpha=0.8)
    for m in lost:
        if m["from"] is not None:
            ax.plot(*m["from"], "rx", ms=8)
    msgs = sum(a["comms"]["delivered"] for a in line["agents"])
    ent = line["agents"][0]["entropy"]
    ax.set_title(f"step {k}: entropy {ent:.2f} nats; messages: {len(flying)} in "
                 f"flight, {len(lost)} lost, {msgs} delivered so far", fontsize=8)
    ax.set_xlim(extent[:2])
    ax.set_ylim(extent[2:])
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")


def replay_figure(run_dir: str | Path, step: int = -1) -> Figure:
    """One frame of the animation as a figure: the run re-run and drawn at ``step`` (an
    index into its steps, the last by default)."""
    scenario, lines, beliefs, messages = _rerun(Path(run_dir))
    fig = _new_figure()
    _draw(fig.axes[0], scenario, lines, beliefs, messages, lines[step])
    return fig


def replay(run_dir: str | Path, gif: str | Path, every: int = 1, fps: int = 8) -> int:
    """Write the animation; returns the number of frames."""
    from matplotlib.animation import PillowWriter

    run_dir = Path(run_dir)
    scenario, lines, beliefs, messages = _rerun(run_dir)
    fig = _new_figure()
    ax = fig.axes[0]
    writer = PillowWriter(fps=fps)
    frames = 0
    with writer.saving(fig, str(gif), dpi=90):
        for line in lines[::max(1, every)]:
            _draw(ax, scenario, lines, beliefs, messages, line)
            writer.grab_frame()
            frames += 1
    return frames
