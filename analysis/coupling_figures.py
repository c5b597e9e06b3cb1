"""The paper's Figures 4 and 5: I(z1; z2) and the most informative bound as ranges slide.

Two scalar sensors observe a scalar state x with Gaussian noise, ``P(z^i | x) = N(z^i; x,
sigma^2)``, each only inside its range (an interval of width ``width``); sensor 1 covers
``[a, a + width]`` and sensor 2 the same interval shifted by ``offset``, from full overlap
(offset 0) to none (offset >= width). The state x is uniform on ``[0, L]`` (Fig. 4) or
Gaussian (Fig. 5), discretised on ``n`` cells.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agents.coupling import (
    DiscretizedSensor,
    disjoint_mutual_information,
    most_informative_bound,
    mutual_information,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["CouplingSetup", "coupling_curves", "coupling_figure", "write_coupling_figures"]

COLUMNS = ("offset", "overlap", "I", "I_bound_1", "I_bound_2", "I_eq20")


@dataclass(frozen=True)
class CouplingSetup:
    """Parameters of the scalar two-sensor example (lengths in units of x)."""

    length: float = 10.0        # x in [0, length]
    cells: int = 400            # discretisation of x
    width: float = 4.0          # width of each sensor's range
    start: float = 3.0          # sensor 1's range starts here
    sigma: float = 0.5          # measurement noise std
    p_miss: float = 0.0         # the paper's scalar example has no missed detections
    prior_mean: float = 5.0     # Fig. 5's Gaussian prior
    prior_std: float = 1.5
    max_offset: float = 6.0
    offsets: int = 61

    def cell_centres(self) -> np.ndarray:
        """(cells,) cell centres of x."""
        return (np.arange(self.cells) + 0.5) * self.length / self.cells

    def prior(self, kind: str) -> np.ndarray:
        """(cells,) discretised prior: ``"uniform"`` (Fig. 4) or ``"gaussian"`` (Fig. 5)."""
        x = self.cell_centres()
        if kind == "uniform":
            w = np.ones_like(x)
        elif kind == "gaussian":
            w = np.exp(-0.5 * ((x - self.prior_mean) / self.prior_std) ** 2)
        else:
            raise ValueError(f"prior kind must be 'uniform' or 'gaussian', got {kind!r}")
        return w / w.sum()

    def sensor(self, lo: float) -> DiscretizedSensor:
        """A sensor whose range is ``[lo, lo + width)``."""
        x = self.cell_centres()
        inside = (x >= lo) & (x < lo + self.width)
        return DiscretizedSensor(p_detect=(1.0 - self.p_miss) * inside, mean=x,
                                 sigma=self.sigma)


def coupling_curves(setup: CouplingSetup, prior_kind: str) -> dict[str, np.ndarray]:
    """I (Eq. 18), Î with sensor 1 or 2 as the perfect one (Eq. 23), and Eq. 20 where the
    ranges are disjoint (NaN elsewhere), for each offset. Returns arrays keyed by COLUMNS."""
    prior = setup.prior(prior_kind)
    offsets = np.linspace(0.0, setup.max_offset, setup.offsets)
    s1 = setup.sensor(setup.start)
    rows = []
    for d in offsets:
        s2 = setup.sensor(setup.start + d)
        disjoint = not np.any((s1.p_detect > 0) & (s2.p_detect > 0))
        rows.append((
            d,
            max(setup.width - d, 0.0),
            mutual_information(prior, s1, s2),
            most_informative_bound(prior, s1.p_detect > 0, s2),
            most_informative_bound(prior, s2.p_detect > 0, s1),
            disjoint_mutual_information(prior, s1, s2) if disjoint else np.nan,
        ))
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(COLUMNS)}


def coupling_figure(curves: dict[str, np.ndarray], title: str,
                    setup: CouplingSetup) -> Figure:
    """The figure of :func:`coupling_curves`'s ``curves`` (built without pyplot: no backend
    is touched, nothing is registered; save it with ``fig.savefig``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.0), dpi=120)
    ax = fig.subplots()
    d = curves["offset"]
    ax.plot(d, curves["I"], "k-", lw=2, label=r"$I(z^1; z^2)$ (Eq. 18)")
    ax.plot(d, curves["I_bound_1"], "C0--", lw=2,
            label=r"$\hat I(z^1; z^2)$, sensor 1 perfect (Eq. 23)")
    ax.plot(d, curves["I_bound_2"], "C1:", lw=2,
            label=r"$\hat I(z^2; z^1)$, sensor 2 perfect")
    ok = np.isfinite(curves["I_eq20"])
    ax.plot(d[ok], curves["I_eq20"][ok], "C3o", ms=3, label="disjoint ranges, Eq. 20")
    ax.axvline(setup.width, color="0.5", lw=0.8)
    ax.text(setup.width, 0.01, " ranges disjoint", fontsize=8, va="bottom", color="0.3")
    ax.set_xlabel(f"offset between the two sensor ranges [units of x] "
                  f"(each range {setup.width:g} wide)")
    ax.set_ylabel("mutual information [nats]")
    ax.set_title(title, fontsize=10)
    ax.set_xlim(0.0, setup.max_offset)
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def _plot(curves: dict[str, np.ndarray], title: str, path: Path,
          setup: CouplingSetup) -> Figure:
    """:func:`coupling_figure` saved to ``path``; returns it."""
    fig = coupling_figure(curves, title, setup)
    fig.savefig(path)
    return fig


def write_coupling_figures(out: str | Path, setup: CouplingSetup | None = None) -> list[Path]:
    """Write ``fig4_uniform.png``, ``fig5_gaussian.png`` and their curves as CSV into ``out``."""
    setup = setup or CouplingSetup()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, kind, title in (
        ("fig4_uniform", "uniform", f"Fig. 4: uniform P(x) on [0, {setup.length:g}]"),
        ("fig5_gaussian", "gaussian",
         f"Fig. 5: Gaussian P(x), mean {setup.prior_mean:g}, std {setup.prior_std:g}"),
    ):
        curves = coupling_curves(setup, kind)
        csv_path = out / f"{stem}.csv"
        with csv_path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(COLUMNS)
            for row in zip(*(curves[c] for c in COLUMNS), strict=True):
                writer.writerow([f"{v:.10g}" for v in row])
        png = out / f"{stem}.png"
        _plot(curves, f"{title}; sigma = {setup.sigma:g}, P_miss = {setup.p_miss:g}", png,
              setup)
        written += [png, csv_path]
    return written
