"""A particle filter of a vehicle on a street map, the particles driving by the vehicle's own
rules: the (approximately) exact Bayes filter of the true street model.

The particles are a :class:`world.streets.StreetFleet` of N vehicles of the truth's model
(a noisy speed, random stops, turns at the crossings), so predicting is driving the fleet
one step (Eq. 28 by Monte Carlo); fusing multiplies each particle's weight by the sensor
likelihood at its position (Eq. 27 with Eq. 26 / Eq. 19 at points, not averaged over
cells). It meets the :class:`agents.bayes.BayesFilter` contract, its belief the weights
binned on a grid's cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.bayes import Measurement
from agents.filter import entropy
from agents.grid import Grid
from world.streets import StreetTarget

__all__ = ["StreetParticles"]

_SMEAR = 4          # points across the street width per particle when binning (smear=True)
_RECOVER = 20       # fresh prior draws per particle when every particle lost its weight


class StreetParticles:
    """A particle filter of a vehicle on a street map (module docstring).

    State: :attr:`fleet` (a :class:`~world.streets.StreetFleet` of N: ``edge``, ``along``
    [m], ``forward``, ``stop_left`` per particle; ``xy`` (N, 2) positions [m]) and ``w``
    (N,) the normalised weights. :meth:`predict` first resamples (systematic) when the
    effective sample size has fallen below N/2, then drives the fleet one step; the fleet
    draws per particle what the truth draws (the stop decision, the stop length or the
    speed, the turn at each node passed) from the same distributions, in the fleet's order
    (:class:`~world.streets.StreetFleet`), so a particle is not the world's trajectory for
    the same seed.

    Parameters
    ----------
    target : StreetTarget
        The vehicle model (network, speed [m/s], speed_std [m/s], turn probabilities,
        stop_prob, stop_time [s], dt [s]).
    n : int
        Number of particles.
    rng : numpy.random.Generator
        Every draw of the filter.
    smear : bool
        How :attr:`belief` bins the particles (:meth:`cell_mass`).
    """

    def __init__(self, target: StreetTarget, n: int, rng: np.random.Generator,
                 smear: bool = True) -> None:
        if n < 1:
            raise ValueError(f"need at least one particle, got {n}")
        self.target = target
        self.network = net = target.network
        self.n = int(n)
        self.rng = rng
        self.smear = bool(smear)
        self.fleet = target.fleet.spawn(self.n)
        self.fleet.place(np.zeros(self.n, dtype=np.int64), np.zeros(self.n),
                         np.ones(self.n, dtype=bool))
        self.w = np.full(self.n, 1.0 / self.n)
        vec, length = net.edge_vectors(), net.edge_lengths
        normal = np.stack([-vec[:, 1], vec[:, 0]], 1) / length[:, None]  # (E, 2) unit
        off = ((np.arange(_SMEAR) + 0.5) / _SMEAR - 0.5) * net.width    # across the street
        self._smear = off[None, :, None] * normal[:, None, :]          # (E, _SMEAR, 2) [m]
        self.prior: NDArray | None = None
        self.grid: Grid | None = None
        self.resamples = 0
        self.collapses = 0

    # ---------------------------------------------------------------- set-up
    def draw(self, n: int) -> tuple[NDArray, NDArray, NDArray]:
        """``n`` states from the initial distribution, as the world draws the truth from the
        agents' prior (``target.start = "prior"``, :meth:`world.core.WorldCore.reset`): a
        cell by the prior cut to the streets, uniformly inside it, snapped to the nearest
        street point (:meth:`~world.streets.StreetNetwork.nearest_points`), heading either
        way. Returns edge (n,), along (n,) [m], forward (n,)."""
        if self.prior is None or self.grid is None:
            raise RuntimeError("call reset(prior, grid) first")
        g = self.grid
        flat = self.prior.ravel()
        cum = np.cumsum(flat / flat.sum())
        idx = np.minimum(np.searchsorted(cum, self.rng.random(n), side="right"), flat.size - 1)
        iy, ix = np.divmod(idx, g.nx)
        u = self.rng.random((n, 2))
        xy = np.stack([g.x0 + (ix + u[:, 0]) * g.cell, g.y0 + (iy + u[:, 1]) * g.cell], 1)
        edge, along = self.network.nearest_points(xy)
        return edge, along, self.rng.random(n) < 0.5

    def reset(self, prior: ArrayLike, grid: Grid) -> None:
        """Draw the particles from ``prior`` (ny, nx) (the agents' belief at step 0, any
        normalisation) cut to the streets of ``grid``: see :meth:`draw`; equal weights."""
        self.grid = grid
        mask = self.network.mask(grid.xs, grid.ys, cell=grid.cell)
        p = np.asarray(prior, dtype=float) * mask
        if not p.sum() > 0:
            raise ValueError("the prior puts no probability on a street")
        self.prior = p
        self.fleet.place(*self.draw(self.n))
        self.w = np.full(self.n, 1.0 / self.n)

    # ---------------------------------------------------------------- state
    @property
    def xy(self) -> NDArray[np.float64]:
        """(N, 2) the particles' positions on the centre lines [m] (the fleet's array)."""
        return self.fleet.xy

    @property
    def logw(self) -> NDArray[np.float64]:
        """(N,) log of the normalised weights :attr:`w`."""
        with np.errstate(divide="ignore"):
            return np.log(self.w)

    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2``."""
        return float(1.0 / np.dot(self.w, self.w))

    def mean(self) -> NDArray[np.float64]:
        """(2,) weighted mean position [m]."""
        return self.w @ self.fleet.xy

    def covariance(self) -> NDArray[np.float64]:
        """(2, 2) weighted covariance of the positions [m^2] (of the particles' points on the
        centre lines, not of the binned belief)."""
        d = self.fleet.xy - self.mean()
        return (self.w[:, None] * d).T @ d

    def cell_mass(self, grid: Grid, smear: bool = True) -> NDArray[np.float64]:
        """The particles' probability binned on the grid's cells, (ny * nx,) flat.

        ``smear``: each particle's weight is spread over ``_SMEAR`` points evenly across the
        street's width (perpendicular to its edge), as the grid filters spread a street over
        all of its cells; without it the mass sits on the centre line, which for streets on
        cell borders fills one of the two cell columns a street covers."""
        w, pos = self.w, self.fleet.xy
        if smear:
            pos = (pos[:, None, :] + self._smear[self.fleet.edge]).reshape(-1, 2)
            w = np.repeat(w * (1.0 / _SMEAR), _SMEAR)
        ix = np.clip(np.floor((pos[:, 0] - grid.x0) / grid.cell), 0, grid.nx - 1)
        iy = np.clip(np.floor((pos[:, 1] - grid.y0) / grid.cell), 0, grid.ny - 1)
        flat = (iy * grid.nx + ix).astype(np.intp)
        return np.bincount(flat, weights=w, minlength=grid.nx * grid.ny)

    @property
    def belief(self) -> NDArray[np.float64]:
        """(ny, nx) the weights binned on the cells of :attr:`grid` (:meth:`cell_mass` with
        :attr:`smear`), summing to 1."""
        if self.grid is None:
            raise RuntimeError("call reset(prior, grid) first")
        return self.cell_mass(self.grid, self.smear).reshape(self.grid.shape)

    def entropy(self) -> float:
        """Differential entropy of :attr:`belief` [nats] (Eq. 1 on the grid)."""
        return float(entropy(self.belief, self.grid.cell_area))

    # ---------------------------------------------------------------- filter
    def predict(self) -> None:
        """Resample if the weights have degenerated (:meth:`resample_if_needed`), then drive
        every particle one step ``dt`` by the vehicle's rules (Eq. 28 by Monte Carlo)."""
        self.resample_if_needed()
        self.fleet.step(self.rng)

    def _loglik(self, ms: Sequence[Measurement], xy: NDArray) -> NDArray[np.float64]:
        """Sum over the measurements of ``log P(z_j | x)`` at positions xy (P, 2) -> (P,).

        ``sensor.likelihood`` is evaluated on the points in the footprint's bounding box
        only: outside it nothing is detected, so P(no detection) = 1 and a detection has
        likelihood 0 there, as ``sensor.likelihood`` itself gives."""
        out = np.zeros(len(xy))
        with np.errstate(divide="ignore"):
            for m in ms:
                c = np.asarray(m.corners, dtype=float)
                lo, hi = c.min(axis=0), c.max(axis=0)
                near = np.flatnonzero((xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0])
                                      & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1]))
                if not math.isnan(m.z):
                    far = np.ones(len(xy), dtype=bool)
                    far[near] = False
                    out[far] = -np.inf
                out[near] += np.log(m.sensor.likelihood(m.z, m.pose, c, xy[near]))
        return out

    def fuse(self, measurements: Sequence[Measurement]) -> bool:
        """Multiply the weights by every measurement's likelihood ``sensor.likelihood`` at the
        particles' positions (Eq. 27) and renormalise.

        If no particle keeps any weight (a detection where none lies), the set is redrawn
        from the initial distribution (``_RECOVER`` N candidates) weighted by this step's
        likelihoods; if none of those fits either, the observation is ignored. Returns
        whether that happened (counted in :attr:`collapses`)."""
        logw = self.logw + self._loglik(measurements, self.fleet.xy)
        top = logw.max()
        if not np.isfinite(top):
            self.collapses += 1
            e, s, f = self.draw(_RECOVER * self.n)
            ll = self._loglik(measurements, self.network.points(e, s))
            if np.isfinite(ll.max()):
                w = np.exp(ll - ll.max())
                keep = self._systematic(w / w.sum())
                self.fleet.place(e[keep], s[keep], f[keep])
            self.w = np.full(self.n, 1.0 / self.n)
            return True
        w = np.exp(logw - top)
        self.w = w / w.sum()
        return False

    def _systematic(self, w: NDArray[np.float64]) -> NDArray[np.intp]:
        """N indices drawn by systematic resampling of the normalised weights w."""
        u = (self.rng.random() + np.arange(self.n)) / self.n
        return np.minimum(np.searchsorted(np.cumsum(w), u, side="right"), len(w) - 1)

    def resample_if_needed(self) -> bool:
        """Systematic resampling when the effective sample size is below N/2; returns
        whether it resampled."""
        if self.ess() >= 0.5 * self.n:
            return False
        self.fleet.select(self._systematic(self.w))
        self.w = np.full(self.n, 1.0 / self.n)
        self.resamples += 1
        return True
