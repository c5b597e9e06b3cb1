"""``searchtrack figures streets``: how a belief spreads along the streets once the target is
lost, against how the true vehicles spread.

From one sighting (a Gaussian of ``sigma0`` [m] around a point on a street, cut to the
streets), predictions over ``times`` seconds with no observation:

- the truth: ``vehicles`` simulated vehicles of the scenario's street model
  (:class:`world.streets.StreetTarget`: speed with noise, turns at crossings, stops), started
  from the sighting's belief, binned on the grid;
- the agents' filter on the streets: the random walk confined to the street cells
  (:class:`agents.filter.RoadWalk`, Eq. 28 on streets);
- the free random walk (what a filter that ignores the map predicts);
- the walk on the streets with a wider ``wide_q`` (the same approximation tuned for losses
  of tens of seconds).

The figure shows them side by side at each time (a row each); the numbers score each prediction
against the simulated truth: the share of true vehicles inside its 95 % region (the fewest
cells holding 95 % of its probability: 0.95 if it is calibrated), that region's area [m^2],
and the probability it puts within 25 m of a true vehicle, on average (how much a footprint
at the true position would find).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.signal import fftconvolve

from agents.filter import GridFilter, RandomWalk, RoadWalk
from agents.grid import Grid
from world.scenario import Scenario, with_overrides
from world.streets import street_mask, street_network, street_target
from world.target import draw_from_prior

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["spread", "spread_figure", "write_street_figures"]


def _sighting(grid: Grid, mask: np.ndarray, xy: np.ndarray, sigma0: float) -> np.ndarray:
    """The belief just after a sighting at ``xy`` (2,) [m]: N(xy, sigma0^2 I) on the street
    cells (ny, nx), normalised."""
    g = np.exp(-0.5 * ((grid.xs[None, :] - xy[0]) ** 2 + (grid.ys[:, None] - xy[1]) ** 2)
               / sigma0**2) * mask
    return g / g.sum()


def _region(b: np.ndarray, level: float) -> np.ndarray:
    """The fewest cells of ``b`` (ny, nx) holding ``level`` of its probability (bool)."""
    flat = b.ravel()
    order = np.argsort(flat)[::-1]
    n = int(np.searchsorted(np.cumsum(flat[order]), level * flat.sum())) + 1
    out = np.zeros(flat.size, bool)
    out[order[:n]] = True
    return out.reshape(b.shape)


def spread(scenario: Scenario, xy=(400.0, 500.0), sigma0: float = 10.0,
           times=(0, 10, 30, 60), vehicles: int = 2000, seed: int = 0,
           wide_q: float | None = 400.0) -> dict:
    """The predictions after a sighting at ``xy`` [m] and their scores (module doc); with
    ``wide_q`` [m^2] also the walk on the streets with that variance per step (the same
    approximation tuned for longer losses: "streets_wide").

    Returns ``{"times": [...], "beliefs": {name: (len(times), ny, nx)}, "scores": {name:
    {"in_95": [...], "area_95_m2": [...], "within_25m": [...]}}, "truth_entropy": [...]
    (of the binned vehicles, nats), ...}``; the
    arrays are NumPy (the JSON written by :func:`write_street_figures` drops them).
    """
    sc = with_overrides(scenario, {"target.model": "streets"})
    grid = Grid.from_params(sc.grid)
    mask = street_mask(sc)
    net = street_network(sc)
    edge, along = net.nearest(np.asarray(xy, dtype=float))
    start = net.point(edge, along)
    prior = _sighting(grid, mask, start, sigma0)
    rng = np.random.default_rng([seed, 11])
    times = [int(t) for t in times]
    steps = max(times)
    dt = sc.world.dt
    # the truth: vehicles started from the sighting's belief, each its own street target
    fleet = []
    pos = np.empty((vehicles, steps + 1, 2))
    for i in range(vehicles):
        v = street_target(sc, net)
        p0 = draw_from_prior(prior, grid.x0, grid.y0, grid.cell, rng)
        pos[i, 0] = v.reset(p0, rng)
        fleet.append(v)
    for k in range(1, steps + 1):
        for i, v in enumerate(fleet):
            pos[i, k] = v.step(rng)
    filters = {"streets": GridFilter(grid, RoadWalk(sc.target.q, mask), prior),
               "random_walk": GridFilter(grid, RandomWalk(sc.target.q), prior)}
    if wide_q is not None:
        filters["streets_wide"] = GridFilter(grid, RoadWalk(wide_q, mask), prior)
    beliefs = {name: [] for name in ("truth", *filters)}
    scores = {name: {"in_95": [], "area_95_m2": [], "within_25m": []} for name in filters}
    truth_entropy = []
    area = grid.cell_area
    r25 = math.ceil(25.0 / grid.cell)
    yy, xx = np.mgrid[-r25:r25 + 1, -r25:r25 + 1]
    disc = (np.hypot(yy, xx) * grid.cell <= 25.0).astype(float)
    for k in range(steps + 1):
        if k > 0:
            for f in filters.values():
                f.predict()
        if k not in times:
            continue
        p = pos[:, k]
        ix = np.clip(((p[:, 0] - grid.x0) // grid.cell).astype(int), 0, grid.nx - 1)
        iy = np.clip(((p[:, 1] - grid.y0) // grid.cell).astype(int), 0, grid.ny - 1)
        hist = np.zeros(grid.shape)
        np.add.at(hist, (iy, ix), 1.0 / vehicles)
        beliefs["truth"].append(hist)
        nz = hist[hist > 0]
        truth_entropy.append(float(-(nz * np.log(nz / area)).sum()))
        for name, f in filters.items():
            b = f.belief
            beliefs[name].append(b.copy())
            region = _region(b, 0.95)
            scores[name]["in_95"].append(float(region[iy, ix].mean()))
            scores[name]["area_95_m2"].append(float(region.sum() * area))
            near = fftconvolve(b, disc, mode="same")
            scores[name]["within_25m"].append(float(np.clip(near[iy, ix], 0, 1).mean()))
    return {"times": times, "dt": dt, "sighting": start.tolist(), "sigma0": sigma0,
            "vehicles": vehicles, "seed": seed, "q": sc.target.q, "speed": sc.target.speed,
            "wide_q": wide_q,
            "beliefs": {k: np.array(v) for k, v in beliefs.items()}, "scores": scores,
            "truth_entropy": truth_entropy, "grid": sc.grid, "network": net}


def spread_figure(result: dict, half: float = 300.0) -> Figure:
    """Rows: the truth, the filter on the streets, the free walk; columns: the times. Each
    panel the probability per cell (log colour), a ``half`` [m] window around the
    sighting, the street centre lines grey."""
    from matplotlib.figure import Figure

    g = result["grid"]
    extent = (g.x0, g.x0 + g.width, g.y0, g.y0 + g.height)
    names = [("truth", "true vehicles"),
             ("streets", f"filter: walk on the streets, q = {result['q']:g} m^2"),
             ("random_walk", f"filter: free random walk, q = {result['q']:g} m^2")]
    if "streets_wide" in result["beliefs"]:
        names.append(("streets_wide", f"walk on the streets, q = {result['wide_q']:g} m^2"))
    times = result["times"]
    fig = Figure(figsize=(2.6 * len(times), 2.7 * len(names)), dpi=100)
    axes = fig.subplots(len(names), len(times), squeeze=False)
    cx, cy = result["sighting"]
    net = result["network"]
    for r, (name, label) in enumerate(names):
        for c, t in enumerate(times):
            ax = axes[r][c]
            b = result["beliefs"][name][c]
            ax.imshow(np.log10(b + 1e-9), origin="lower", extent=extent, cmap="viridis",
                      vmin=-6, vmax=-1)
            for a, bnode in net.edges:
                (x0, y0), (x1, y1) = net.nodes[a], net.nodes[bnode]
                ax.plot([x0, x1], [y0, y1], color="0.7", lw=0.4)
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
            ax.set_xticks([])
            ax.set_yticks([])
            title = f"t = {t * result['dt']:g} s"
            if name != "truth":
                sc = result["scores"][name]
                title += (f"\n{100 * sc['in_95'][c]:.0f} % of vehicles in its 95 % region "
                          f"({sc['area_95_m2'][c] / 1e4:.1f} ha)")
            else:
                title += f"\nentropy {result['truth_entropy'][c]:.1f} nats"
            ax.set_title(title, fontsize=7)
            if c == 0:
                ax.set_ylabel(label, fontsize=8)
    fig.suptitle(f"after a sighting on a street: true vehicles ({result['speed']:g} m/s, "
                 f"turns, stops) vs the filters' predictions", fontsize=9)
    fig.tight_layout()
    return fig


def write_street_figures(scenario: Scenario, out: str | Path, **kw) -> dict:
    """Write ``streets_spread.png`` and ``streets_spread.json`` (the scores) into ``out``;
    returns the JSON's content."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = spread(scenario, **kw)
    spread_figure(result).savefig(out / "streets_spread.png")
    summary = {k: result[k] for k in ("times", "dt", "sighting", "sigma0", "vehicles", "seed",
                                      "q", "wide_q", "speed", "scores", "truth_entropy")}
    (out / "streets_spread.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
