"""What the agents' street approximation costs against the true vehicle model.

On a street map (``target.model = "streets"``) the world drives a vehicle along the street
centre lines (:class:`world.streets.StreetTarget`: a noisy speed, turns at the crossings,
random stops), while the agents' grid filter predicts a Gaussian random walk confined to the
street cells (:class:`agents.filter.RoadWalk`). This module replays the observations of real
team runs through three filters and scores each against the truth:

- ``"streets"``: the grid filter with :class:`~agents.filter.RoadWalk` (what the agents run);
- ``"random_walk"``: the grid filter with the free :class:`~world.target.RandomWalk`;
- ``"truth_model"``: a particle filter whose particles drive the streets by the vehicle's own
  rules (:class:`StreetParticles`), the (approximately) exact Bayes filter of the true
  model: the reference.

A run's world is a function of its seed and the controls applied, so re-simulating it with
the logged controls gives the very observations the agents had (:func:`replay_observations`
checks the re-simulated truth against the log). Every filter fuses every UAV's observation of
a step (the step's likelihoods, in agent order), is scored against the truth observed at that
step, then predicts to the next step, as the agents do (:meth:`agents.core.AgentCore.
finish_step`).

Usage::

    from analysis.street_filters import compare_filters, format_table
    from world.scenario import load_scenario
    result = compare_filters(load_scenario("scenarios/streets.toml"), seeds=range(6))
    print(format_table(result))
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from agents.filter import GridFilter, RoadWalk, cell_likelihood_box
from agents.grid import Grid
from analysis.replay import ReplayMismatch
from world.core import WorldCore, team_footprints
from world.scenario import Scenario, with_overrides
from world.streets import StreetTarget, street_mask, street_target
from world.target import RandomWalk, prior_belief

__all__ = ["FILTERS", "METRICS", "PARTICLES", "PHASES", "Observations", "StreetParticles",
           "agents_prior", "compare_filters", "compare_seed", "format_table", "hpd_region",
           "replay_observations", "score_filters"]

FILTERS = ("streets", "random_walk", "truth_model")
"""The filters compared, in table order; ``truth_model`` is the reference."""

PHASES = ("search", "tracking")
"""Steps before the first detection (search) and from it on (tracking)."""

METRICS = ("rms_error_m", "coverage", "area_m2")
"""Per phase: rms error of the posterior mean [m], fraction of steps with the truth in the
95 % highest-probability region, mean area of that region [m^2]."""

PARTICLES = 32000
"""The true-model filter's default particle count. Its tracking figures (rms error,
coverage) agree within their seed-to-seed noise from 8000 particles on, but the 95 % region
is found by binning the particles on the grid's cells, which needs several particles per
cell: with too few, empty cells drop out and the region shrinks. On scenarios/streets.toml
(seeds 0-2, three particle-draw replicates each) the search-phase region was 48, 72, 76, 78,
79 thousand m^2 at 2000, 8000, 16000, 32000, 64000 particles (search coverage 0.49-0.75 at
2000, 0.94-1.0 from 32000 on) and the tracking region 1020, 1060, 1130, 1145, 1150 m^2 (seed
0): at 32000 both are within about 1-2 % of 64000, at about 3 s per 300-step run."""

_SMEAR = 4          # points across the street width per particle when binning (smear=True)
_RECOVER = 20       # fresh prior draws per particle when every particle lost its weight


# --- the observations of a run -----------------------------------------------------------------

@dataclass(frozen=True)
class Observations:
    """Everything the world gave the team over a run of K steps and M UAVs.

    truth : (K, 2) target position observed at each step [m].
    poses : (K, M, 3) UAV poses at each step [m, m, rad].
    corners : (K, M, 4, 2) camera footprints at each step [m].
    z : (K, M) observations (NaN = no detection) [rad or m].
    first_detection : the first step with any detection, or None.
    """

    truth: NDArray[np.float64]
    poses: NDArray[np.float64]
    corners: NDArray[np.float64]
    z: NDArray[np.float64]
    first_detection: int | None


def replay_observations(scenario: Scenario, records: list[dict]) -> Observations:
    """Re-simulate a run's world (``WorldCore(scenario).reset(scenario.seed)``) with the
    controls its log applied at each step, and return the observations.

    ``records``: the run's per-step log lines (``Run.records``); line k holds step k's truth
    (the target and poses *before* the step's world update) and the controls applied at
    step k. The corners are computed the way :meth:`world.core.WorldCore.step` does (the
    clipped controls at the step's poses).

    Raises
    ------
    analysis.replay.ReplayMismatch
        If a logged step number, truth (target or poses) or detection flag differs from the
        re-simulation: the log and the replay are misaligned.
    """
    sc = scenario
    world = WorldCore(sc)
    world.reset(sc.seed)
    m = world.n_agents
    truth, poses, corners, zs = [], [], [], []
    for k, rec in enumerate(records):
        if rec["step"] != k:
            raise ReplayMismatch(f"log line {k} is step {rec['step']}")
        target = np.array(rec["target"], dtype=float)
        logged_poses = np.array(rec["poses"], dtype=float)
        if not np.array_equal(world.target, target):
            raise ReplayMismatch(f"step {k}: re-simulated target {world.target} != logged "
                                 f"{target}")
        if not np.array_equal(world.poses, logged_poses):
            raise ReplayMismatch(f"step {k}: UAV poses differ")
        u = np.clip(np.array(rec["controls"], dtype=float), -sc.uav.max_turn_rate,
                    sc.uav.max_turn_rate)
        _, c = team_footprints(sc, world.poses, u)
        truth.append(world.target.copy())
        poses.append(world.poses.copy())
        corners.append(np.asarray(c, dtype=float))
        obs = world.step({j: float(rec["controls"][j]) for j in range(m)})
        z = np.array([obs[j].z for j in range(m)])
        zs.append(z)
        for a in rec["agents"]:          # what each agent fused says which z were detections
            for j in a.get("fused", []):
                if (j in a["detected"]) != (not math.isnan(z[j])):
                    raise ReplayMismatch(
                        f"step {k}: agent {a['agent']}'s log and the replay disagree on "
                        f"whether UAV {j} detected")
    z_all = np.array(zs).reshape(len(records), m)
    hit = np.flatnonzero(~np.all(np.isnan(z_all), axis=1))
    return Observations(np.array(truth).reshape(-1, 2), np.array(poses).reshape(-1, m, 3),
                        np.array(corners).reshape(-1, m, 4, 2), z_all,
                        int(hit[0]) if len(hit) else None)


def agents_prior(scenario: Scenario, grid: Grid) -> NDArray[np.float64]:
    """The agents' initial belief (ny, nx) (:meth:`agents.core.AgentCore.initial_belief`:
    uniform, or :func:`world.target.prior_belief`), before any cut to the streets."""
    t = scenario.target
    if t.prior == "uniform":
        return np.full(grid.shape, 1.0 / (grid.nx * grid.ny))
    return prior_belief(t, grid.xs, grid.ys)


# --- the true-model particle filter ------------------------------------------------------------

class StreetParticles:
    """A particle filter of a vehicle on a street map, the particles driving by the vehicle's
    own rules (:class:`world.streets.StreetTarget`), vectorised over the particles.

    Each particle's state: ``edge`` (N,) int, ``along`` (N,) [m] from the edge's node 0,
    ``forward`` (N,) bool, ``stop_left`` (N,) int (steps of a stop still to stand);
    ``w`` (N,) its normalised weight; ``xy`` (N, 2) its position [m]. One step of
    :meth:`predict` draws per particle what ``StreetTarget.step`` draws (the stop decision,
    the stop length or the speed, the turn at each node passed) from the same distributions,
    though not in the same order, so a single particle is not the world's trajectory for the
    same seed.

    Parameters
    ----------
    target : StreetTarget
        The vehicle model (network, speed [m/s], speed_std [m/s], turn probabilities,
        stop_prob, stop_time [s], dt [s]).
    n : int
        Number of particles.
    rng : numpy.random.Generator
        Every draw of the filter.
    """

    def __init__(self, target: StreetTarget, n: int, rng: np.random.Generator) -> None:
        if n < 1:
            raise ValueError(f"need at least one particle, got {n}")
        self.target = target
        self.network = net = target.network
        self.n = int(n)
        self.rng = rng
        self._a = net.nodes[net.edges[:, 0]]                       # (E, 2) [m]
        self._vec = net.edge_vectors()                              # (E, 2) [m]
        self._len = np.asarray(net.edge_lengths, dtype=float)       # (E,) [m]
        self._normal = np.stack([-self._vec[:, 1], self._vec[:, 0]], 1) / self._len[:, None]
        self._stop_p = 1.0 / max(1.0, target.stop_time / target.dt)
        self._next, self._cum = self._turn_table()
        self.edge = np.zeros(self.n, dtype=np.int64)
        self.along = np.zeros(self.n)
        self.forward = np.ones(self.n, dtype=bool)
        self.stop_left = np.zeros(self.n, dtype=np.int64)
        self.w = np.full(self.n, 1.0 / self.n)
        self.xy = self.positions(self.edge, self.along)
        off = ((np.arange(_SMEAR) + 0.5) / _SMEAR - 0.5) * net.width    # across the street
        self._smear = off[None, :, None] * self._normal[:, None, :]    # (E, _SMEAR, 2) [m]
        self.prior: NDArray | None = None
        self.grid: Grid | None = None
        self.resamples = 0
        self.collapses = 0

    # ---------------------------------------------------------------- set-up
    def _turn_table(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Onward choices of each directed edge ``d = 2 edge + (0 forward, 1 back)``: the next
        directed edges (2E, K) and their cumulative probabilities (2E, K), last entry 1,
        by :meth:`StreetTarget._choose`'s rule (a class by the turn probabilities
        renormalised over the classes present, then an edge uniformly within it; back when
        no present class has a positive probability)."""
        net, turn = self.network, self.target.turn
        rows = []
        for d in range(2 * len(net.edges)):
            opts = net.turn_options(d // 2, d % 2 == 0)
            w = [turn[k] if opts[k] else 0.0 for k in range(4)]
            tot = sum(w)
            if tot <= 0.0:
                e, f = opts[3][0]
                rows.append([(2 * e + (0 if f else 1), 1.0)])
                continue
            rows.append([(2 * e + (0 if f else 1), w[k] / tot / len(opts[k]))
                         for k in range(4) if w[k] > 0.0 for e, f in opts[k]])
        width = max(len(r) for r in rows)
        nxt = np.zeros((len(rows), width), dtype=np.int64)
        cum = np.ones((len(rows), width))
        for d, r in enumerate(rows):
            ids = [x[0] for x in r]
            nxt[d, :len(r)] = ids
            nxt[d, len(r):] = ids[-1]
            cum[d, :len(r)] = np.cumsum([x[1] for x in r])
            cum[d, len(r) - 1:] = 1.0
        return nxt, cum

    def snap(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The network points nearest positions (P, 2) [m] (vectorised
        :meth:`StreetNetwork.nearest`, the lowest edge on a tie): edge (P,), along (P,) [m]."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        edge = np.empty(len(xy), dtype=np.int64)
        along = np.empty(len(xy))
        chunk = max(1, 2**18 // len(self._len))                    # (chunk, E) at a time
        for i in range(0, len(xy), chunk):
            rel = xy[i:i + chunk, None, :] - self._a[None]          # (P, E, 2)
            t = np.clip((rel * self._vec).sum(-1) / self._len**2, 0.0, 1.0)
            d2 = ((rel - t[..., None] * self._vec) ** 2).sum(-1)
            e = np.argmin(d2, axis=1)
            edge[i:i + chunk] = e
            along[i:i + chunk] = t[np.arange(len(e)), e] * self._len[e]
        return edge, along

    def draw(self, n: int) -> tuple[NDArray, NDArray, NDArray]:
        """``n`` states from the initial distribution, as the world draws the truth from the
        agents' prior (``target.start = "prior"``, :meth:`WorldCore.reset`): a cell by the
        prior cut to the streets, uniformly inside it, snapped to the nearest street point,
        heading either way. Returns edge (n,), along (n,) [m], forward (n,)."""
        if self.prior is None or self.grid is None:
            raise RuntimeError("call reset(prior, grid) first")
        g = self.grid
        flat = self.prior.ravel()
        cum = np.cumsum(flat / flat.sum())
        idx = np.minimum(np.searchsorted(cum, self.rng.random(n), side="right"), flat.size - 1)
        iy, ix = np.divmod(idx, g.nx)
        u = self.rng.random((n, 2))
        xy = np.stack([g.x0 + (ix + u[:, 0]) * g.cell, g.y0 + (iy + u[:, 1]) * g.cell], 1)
        edge, along = self.snap(xy)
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
        self.edge, self.along, self.forward = self.draw(self.n)
        self.stop_left = np.zeros(self.n, dtype=np.int64)
        self.w = np.full(self.n, 1.0 / self.n)
        self.xy = self.positions(self.edge, self.along)

    # ---------------------------------------------------------------- state
    def positions(self, edge: NDArray | None = None, along: NDArray | None = None) -> NDArray:
        """(N, 2) positions on the centre lines [m] of the particles (a fresh array; the
        filter keeps the current ones in :attr:`xy`) or of the given states."""
        e = self.edge if edge is None else edge
        s = self.along if along is None else along
        return self._a[e] + (s / self._len[e])[:, None] * self._vec[e]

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
        return self.w @ self.xy

    def cell_mass(self, grid: Grid, smear: bool = True) -> NDArray[np.float64]:
        """The particles' probability binned on the grid's cells, (ny * nx,) flat.

        ``smear``: each particle's weight is spread over ``_SMEAR`` points evenly across the
        street's width (perpendicular to its edge), as the grid filters spread a street over
        all of its cells; without it the mass sits on the centre line, which for streets on
        cell borders fills one of the two cell columns a street covers."""
        w, pos = self.w, self.xy
        if smear:
            pos = (pos[:, None, :] + self._smear[self.edge]).reshape(-1, 2)
            w = np.repeat(w * (1.0 / _SMEAR), _SMEAR)
        ix = np.clip(np.floor((pos[:, 0] - grid.x0) / grid.cell), 0, grid.nx - 1)
        iy = np.clip(np.floor((pos[:, 1] - grid.y0) / grid.cell), 0, grid.ny - 1)
        flat = (iy * grid.nx + ix).astype(np.intp)
        return np.bincount(flat, weights=w, minlength=grid.nx * grid.ny)

    # ---------------------------------------------------------------- filter
    def predict(self) -> None:
        """Advance every particle one step ``dt`` by :meth:`StreetTarget.step`'s rules."""
        t, rng = self.target, self.rng
        moving = self.stop_left == 0
        self.stop_left[~moving] -= 1
        idx = np.flatnonzero(moving)
        if t.stop_prob > 0.0 and idx.size:
            stop = rng.random(idx.size) < t.stop_prob
            starting = idx[stop]
            self.stop_left[starting] = rng.geometric(self._stop_p, starting.size) - 1
            idx = idx[~stop]
        if not idx.size:
            return
        v = t.speed + t.speed_std * rng.standard_normal(idx.size) if t.speed_std > 0.0 \
            else np.full(idx.size, t.speed)
        self._drive(idx, np.maximum(v, 0.0) * t.dt)

    def _drive(self, idx: NDArray[np.intp], dist: NDArray[np.float64]) -> None:
        """Move particles ``idx`` by ``dist`` (len(idx),) [m] along the network, choosing the
        onward edge at each node passed."""
        e, s, f = self.edge[idx], self.along[idx], self.forward[idx]
        dist = dist.copy()
        todo = np.arange(idx.size)
        while todo.size:
            ee, ss, ff, dd = e[todo], s[todo], f[todo], dist[todo]
            L = self._len[ee]
            to_go = np.where(ff, L - ss, ss)
            fin = dd <= to_go
            s[todo[fin]] = np.clip(np.where(ff[fin], ss[fin] + dd[fin], ss[fin] - dd[fin]),
                                   0.0, L[fin])
            go, on = todo[~fin], ~fin
            dist[go] = dd[on] - to_go[on]
            d = 2 * ee[on] + (~ff[on]).astype(np.int64)
            pick = np.argmax(self.rng.random(go.size)[:, None] < self._cum[d], axis=1)
            nxt = self._next[d, pick]
            e[go] = nxt // 2
            f[go] = nxt % 2 == 0
            s[go] = np.where(f[go], 0.0, self._len[e[go]])
            todo = go
        self.edge[idx], self.along[idx], self.forward[idx] = e, s, f
        self.xy[idx] = self.positions(e, s)

    def _loglik(self, sensors, z, poses, corners, xy) -> NDArray[np.float64]:
        """Sum over the UAVs of ``log P(z_j | x)`` at positions xy (P, 2) -> (P,).

        ``sensor.likelihood`` is evaluated on the points in the footprint's bounding box
        only: outside it nothing is detected, so P(no detection) = 1 and a detection has
        likelihood 0 there, as ``sensor.likelihood`` itself gives."""
        out = np.zeros(len(xy))
        with np.errstate(divide="ignore"):
            for j, sensor in enumerate(sensors):
                c = np.asarray(corners[j], dtype=float)
                lo, hi = c.min(axis=0), c.max(axis=0)
                near = np.flatnonzero((xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0])
                                      & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1]))
                if math.isnan(z[j]):
                    out[near] += np.log(sensor.likelihood(z[j], poses[j], c, xy[near]))
                else:
                    far = np.ones(len(xy), dtype=bool)
                    far[near] = False
                    out[far] = -np.inf
                    out[near] += np.log(sensor.likelihood(z[j], poses[j], c, xy[near]))
        return out

    def update(self, sensors, z: ArrayLike, poses: ArrayLike, corners: ArrayLike) -> bool:
        """Multiply the weights by every UAV's likelihood ``sensor.likelihood`` of this
        step's observations z (M,) at poses (M, 3) with footprints (M, 4, 2); then resample
        (systematic) when the effective sample size falls below N/2.

        If no particle keeps any weight (a detection where none lies), the set is redrawn
        from the initial distribution (``_RECOVER`` N candidates) weighted by this step's
        likelihoods; if none of those fits either, the observation is ignored. Returns
        whether that happened (counted in :attr:`collapses`)."""
        z = np.asarray(z, dtype=float)
        logw = self.logw + self._loglik(sensors, z, poses, corners, self.xy)
        top = logw.max()
        collapsed = not np.isfinite(top)
        if collapsed:
            self.collapses += 1
            e, s, f = self.draw(_RECOVER * self.n)
            ll = self._loglik(sensors, z, poses, corners, self.positions(e, s))
            if np.isfinite(ll.max()):
                w = np.exp(ll - ll.max())
                keep = self._systematic(w / w.sum())
                self.edge, self.along, self.forward = e[keep], s[keep], f[keep]
                self.stop_left = np.zeros(self.n, dtype=np.int64)
                self.xy = self.positions(self.edge, self.along)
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
        keep = self._systematic(self.w)
        self.edge, self.along, self.xy = self.edge[keep], self.along[keep], self.xy[keep]
        self.forward, self.stop_left = self.forward[keep], self.stop_left[keep]
        self.w = np.full(self.n, 1.0 / self.n)
        self.resamples += 1
        return True


# --- scoring -----------------------------------------------------------------------------------

def hpd_region(p: ArrayLike, truth_cell: int, level: float = 0.95) -> tuple[float, int]:
    """The smallest set of cells holding ``level`` of the probability ``p`` (C,) (any
    normalisation): whether it holds cell ``truth_cell`` and its number of cells.

    Cells tied at the set's threshold probability are taken in no particular order, so a
    truth in a tied cell counts as the fraction of the tied cells the set takes (its chance
    under a random tie-break). Returns (coverage in [0, 1], cells)."""
    p = np.asarray(p, dtype=float).ravel()
    s = np.sort(p[p > 0])[::-1]
    c = np.cumsum(s)
    k = min(int(np.searchsorted(c, level * c[-1], side="left")), len(s) - 1)
    thr = s[k]
    pt = p[truth_cell]
    if pt > thr:
        return 1.0, k + 1
    if pt < thr:
        return 0.0, k + 1
    above = int(np.count_nonzero(s > thr))
    return (k + 1 - above) / int(np.count_nonzero(s == thr)), k + 1


def score_filters(scenario: Scenario, obs: Observations, particles: int = PARTICLES,
                  rng: np.random.Generator | None = None, level: float = 0.95,
                  smear: bool = True) -> dict:
    """Run the three filters over a run's observations and score them at every step.

    Each step k: fuse every UAV's observation of step k (in agent order), score the posterior
    against ``obs.truth[k]``, then predict to k + 1 (the agents' order).

    Returns ``{filter: {"error_m": (K,) distance of the posterior mean from the truth [m],
    "coverage": (K,) truth in the ``level`` region (fractional on ties), "area_m2": (K,)
    that region's area [m^2], "entropy": (K,) posterior entropy [nats] (grid filters only)},
    "particles": {"resamples", "collapses", "ess_mean"}}``.
    """
    sc = scenario
    rng = np.random.default_rng([sc.seed, 7]) if rng is None else rng
    grid = Grid.from_params(sc.grid)
    prior = agents_prior(sc, grid)
    world = WorldCore(sc)                              # its measurement models only
    sensors = world.sensors
    grids = {"streets": GridFilter(grid, RoadWalk(sc.target.q, street_mask(sc)), prior),
             "random_walk": GridFilter(grid, RandomWalk(sc.target.q), prior)}
    pf = StreetParticles(street_target(sc), particles, rng)
    pf.reset(prior, grid)
    K, M = obs.z.shape
    out = {name: {"error_m": np.empty(K), "coverage": np.empty(K), "area_m2": np.empty(K)}
           for name in FILTERS}
    for name in grids:
        out[name]["entropy"] = np.empty(K)
    truth_cells = grid.cell_of(obs.truth)
    truth_flat = truth_cells[:, 0] * grid.nx + truth_cells[:, 1]
    ess = np.empty(K)
    for k in range(K):
        z, poses, corners = obs.z[k], obs.poses[k], obs.corners[k]
        for name, f in grids.items():
            f.update_boxes([cell_likelihood_box(sensors[j], float(z[j]), poses[j],
                                                corners[j], grid) for j in range(M)])
            o = out[name]
            o["entropy"][k] = float(f.entropy())
            o["error_m"][k] = math.dist(f.mean(), obs.truth[k])
            cov, cells = hpd_region(f.belief, int(truth_flat[k]), level)
            o["coverage"][k], o["area_m2"][k] = cov, cells * grid.cell_area
            f.predict()
        pf.update(sensors, z, poses, corners)
        ess[k] = pf.ess()
        o = out["truth_model"]
        o["error_m"][k] = math.dist(pf.mean(), obs.truth[k])
        cov, cells = hpd_region(pf.cell_mass(grid, smear), int(truth_flat[k]), level)
        o["coverage"][k], o["area_m2"][k] = cov, cells * grid.cell_area
        pf.resample_if_needed()
        pf.predict()
    out["particles"] = {"resamples": pf.resamples, "collapses": pf.collapses,
                        "ess_mean": float(ess.mean()) if K else math.nan}
    return out


def _phase_metrics(scores: dict, first: int | None, K: int) -> dict:
    """Per filter and phase: rms error [m], coverage fraction, mean area [m^2], steps."""
    cut = K if first is None else first
    phases = {"search": slice(0, cut), "tracking": slice(cut, K)}
    res = {}
    for name in FILTERS:
        s = scores[name]
        res[name] = {}
        for ph, sl in phases.items():
            err = s["error_m"][sl]
            n = len(err)
            res[name][ph] = {
                "steps": n,
                "rms_error_m": float(np.sqrt(np.mean(err**2))) if n else None,
                "coverage": float(np.mean(s["coverage"][sl])) if n else None,
                "area_m2": float(np.mean(s["area_m2"][sl])) if n else None}
    return res


def compare_seed(scenario: Scenario, seed: int, particles: int = PARTICLES,
                 steps: int | None = None, level: float = 0.95, smear: bool = True) -> dict:
    """One seed: run the team (:func:`analysis.launch.api.run_team`, in this process), replay its
    observations (:func:`replay_observations`) and score the three filters
    (:func:`score_filters`, particle draws from ``default_rng([seed, 7])``).

    Returns ``{"seed", "steps", "first_detection", "detections" (steps with one),
    "team_s", "filters_s" [s], "particles": {...}, "filters": {filter: {phase: {"steps",
    "rms_error_m", "coverage", "area_m2"}}}}`` (None where a phase has no steps)."""
    from analysis.launch.api import run_team

    sc = with_overrides(scenario, {"seed": int(seed),
                                   "run.steps": int(steps or scenario.run.steps)})
    t0 = time.perf_counter()
    run = run_team(sc)
    t1 = time.perf_counter()
    obs = replay_observations(sc, run.records)
    scores = score_filters(sc, obs, particles, np.random.default_rng([int(seed), 7]), level,
                           smear)
    t2 = time.perf_counter()
    K = len(obs.z)
    return {"seed": int(seed), "steps": K, "first_detection": obs.first_detection,
            "detections": int(np.count_nonzero(~np.all(np.isnan(obs.z), axis=1))),
            "team_s": t1 - t0, "filters_s": t2 - t1, "particles": scores["particles"],
            "filters": _phase_metrics(scores, obs.first_detection, K)}


# --- aggregation -------------------------------------------------------------------------------

def _interval(values: Iterable[float | None]) -> dict:
    """Mean and 95 % t interval of the finite values: {"n", "mean", "lo", "hi", "half"}."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return {"n": 0, "mean": None, "lo": None, "hi": None, "half": None}
    mean = float(v.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "lo": None, "hi": None, "half": None}
    half = float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return {"n": n, "mean": mean, "lo": mean - half, "hi": mean + half, "half": half}


def compare_filters(scenario: Scenario, seeds: Iterable[int], particles: int = PARTICLES,
                    steps: int | None = None, *, level: float = 0.95,
                    smear: bool = True) -> dict:
    """Compare the agents' street filter, the free random walk and the true-model particle
    filter on the same observations, over seeds (:func:`compare_seed` each).

    Parameters
    ----------
    scenario : Scenario
        A street scenario (``target.model = "streets"``), e.g. scenarios/streets.toml.
    seeds : iterable of int
        The runs' seeds (each overrides ``scenario.seed``).
    particles : int
        Particles of the true-model filter (:data:`PARTICLES`, see there for the choice).
    steps : int, optional
        Steps per run (default ``scenario.run.steps``).
    level : float
        Probability of the highest-probability region scored (0.95).
    smear : bool
        Bin the particles across the street width (:meth:`StreetParticles.cell_mass`).

    Returns
    -------
    A JSON-serialisable dict:

    - ``settings``: seeds, particles, steps, level, smear, scenario's q, speed, spacing;
    - ``per_seed``: :func:`compare_seed`'s dicts;
    - ``aggregate[filter][phase][metric]``: mean over the seeds with a value and its 95 %
      t interval (``{"n", "mean", "lo", "hi", "half"}``); metrics :data:`METRICS`;
    - ``differences["streets - truth_model" | "random_walk - truth_model"][phase][metric]``:
      the per-seed paired difference, its mean and 95 % t interval;
    - ``particles``: summed resamples and collapses, mean ESS;
    - ``wall_s``: total wall time [s] (``team_s``, ``filters_s``: its parts).
    """
    if scenario.target.model != "streets":
        raise ValueError("compare_filters needs a street scenario (target.model = 'streets')")
    t0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    per_seed = [compare_seed(scenario, s, particles, steps, level, smear) for s in seeds]
    aggregate = {name: {ph: {m: _interval(r["filters"][name][ph][m] for r in per_seed)
                             for m in METRICS} for ph in PHASES} for name in FILTERS}
    differences = {}
    for name in ("streets", "random_walk"):
        key = f"{name} - truth_model"
        differences[key] = {}
        for ph in PHASES:
            differences[key][ph] = {}
            for m in METRICS:
                d = []
                for r in per_seed:
                    a, b = r["filters"][name][ph][m], r["filters"]["truth_model"][ph][m]
                    d.append(None if a is None or b is None else a - b)
                differences[key][ph][m] = {**_interval(d), "per_seed": d}
    t = scenario.target
    return {
        "settings": {"seeds": seeds, "particles": int(particles),
                     "steps": int(steps or scenario.run.steps), "level": level,
                     "smear": smear, "agents": scenario.team.agents, "q_m2": t.q,
                     "speed_mps": t.speed, "street_spacing_m": t.street_spacing,
                     "filters": list(FILTERS), "reference": "truth_model"},
        "per_seed": per_seed,
        "aggregate": aggregate,
        "differences": differences,
        "particles": {"resamples": int(sum(r["particles"]["resamples"] for r in per_seed)),
                      "collapses": int(sum(r["particles"]["collapses"] for r in per_seed)),
                      "ess_mean": float(np.mean([r["particles"]["ess_mean"]
                                                 for r in per_seed])) if per_seed else None},
        "detected_seeds": int(sum(r["first_detection"] is not None for r in per_seed)),
        "wall_s": time.perf_counter() - t0,
        "team_s": float(sum(r["team_s"] for r in per_seed)),
        "filters_s": float(sum(r["filters_s"] for r in per_seed)),
    }


# --- the table ---------------------------------------------------------------------------------

def _fmt(iv: dict, digits: int) -> str:
    """``mean [lo, hi]`` of an interval dict, or ``-``."""
    if iv["mean"] is None:
        return "-"
    if iv["lo"] is None:
        return f"{iv['mean']:.{digits}f}"
    return f"{iv['mean']:.{digits}f} [{iv['lo']:.{digits}f}, {iv['hi']:.{digits}f}]"


def format_table(result: dict) -> str:
    """:func:`compare_filters`'s result as a plain-text table: per phase, each filter's
    mean over seeds with its 95 % interval for each metric, then the paired differences
    against the true-model filter."""
    st = result["settings"]
    names = {"rms_error_m": "rms error [m]", "coverage": f"{st['level']:.0%} coverage",
             "area_m2": f"{st['level']:.0%} area [m^2]"}
    digits = {"rms_error_m": 1, "coverage": 3, "area_m2": 0}
    lines = [f"street filters: {len(st['seeds'])} seeds x {st['steps']} steps, "
             f"{st['particles']} particles, q = {st['q_m2']:g} m^2, speed {st['speed_mps']:g} "
             f"m/s; {result['detected_seeds']} seeds with a detection; mean over seeds "
             f"[95 % t interval]"]
    rows_by = {ph: [] for ph in PHASES}
    for ph in PHASES:
        for name in FILTERS:
            agg = result["aggregate"][name][ph]
            rows_by[ph].append([name, str(agg["rms_error_m"]["n"])]
                               + [_fmt(agg[m], digits[m]) for m in METRICS])
        for key, diff in result["differences"].items():
            rows_by[ph].append([key, str(diff[ph]["rms_error_m"]["n"])]
                               + [_fmt(diff[ph][m], digits[m]) for m in METRICS])
    head = ["filter", "seeds"] + [names[m] for m in METRICS]
    allrows = [head] + [r for ph in PHASES for r in rows_by[ph]]
    widths = [max(len(r[i]) for r in allrows) for i in range(len(head))]

    def row(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    for ph in PHASES:
        title = ("search (before the first detection)" if ph == "search"
                 else "tracking (from the first detection on)")
        lines += ["", title, row(head), "  ".join("-" * w for w in widths)]
        lines += [row(r) for r in rows_by[ph][:len(FILTERS)]]
        lines += [row(r) for r in rows_by[ph][len(FILTERS):]]
    p = result["particles"]
    lines += ["", f"particle filter: {p['resamples']} resamplings, {p['collapses']} "
              f"collapses (redrawn), mean ESS {p['ess_mean']:.0f}; wall {result['wall_s']:.0f} s "
              f"(team runs {result['team_s']:.0f} s, filters {result['filters_s']:.0f} s)"]
    return "\n".join(lines)
