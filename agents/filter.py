"""Recursive Bayes filter on a grid (Eq. 27-29), as pure functions and a thin stateful class.

A belief is an array of cell probabilities of shape ``(ny, nx)``, or ``(batch, ny, nx)`` for a
batch of beliefs (the planner filters many sampled futures at once); it sums to one over the
last two axes. Cell ``[iy, ix]`` holds the probability that the target is in that cell; the
density is taken as uniform inside a cell, so the differential entropy is
``H = -sum_c p_c log(p_c / A)`` with A the cell area (Eq. 1 on the grid).

Every function here broadcasts over the leading batch axes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents import kernels
from agents.bayes import Measurement
from agents.grid import Grid
from world.streets import street_mask
from world.target import MotionModel, RandomWalk

__all__ = [
    "BeliefCollapseError",
    "BoxLikelihood",
    "GridFilter",
    "RoadWalk",
    "RoadWeights",
    "cell_likelihood",
    "cell_likelihood_box",
    "covariance",
    "entropy",
    "filter_motion",
    "map_cell",
    "mass_in",
    "mean",
    "motion_weights",
    "normalize",
    "predict",
    "predict_fast",
    "random_walk_kernel",
    "road_arrays",
    "uniform_belief",
    "update",
]

_TINY = 1e-280  # below this total mass the linear-space product is redone in log space


def cell_likelihood(sensor, z: float, pose: ArrayLike, corners: ArrayLike, grid: Grid,
                    sub: int = 4) -> NDArray[np.float64]:
    """The likelihood of one observation on the grid, averaged over each cell (Eq. 29).

    A cell's belief is the probability that the target lies *somewhere* in it, so its
    likelihood is the average of ``P(z | x)`` over the cell, here over ``sub x sub`` evenly
    spaced points: a cell the footprint edge cuts gets the detection probability of the part
    inside, and the bearing spread across the cell is kept. Evaluated only on the cells the
    footprint touches; elsewhere ``P(∅ | x) = 1`` and a detection has likelihood 0. (Deciding
    at the cell centre alone can give a detection zero likelihood on every cell near the
    target, when two footprints that both see it overlap in a sliver holding no centre.)

    sensor : a :class:`world.sensors.Sensor`. z : the observation (NaN = ∅). pose : (3,).
    corners : (4, 2) footprint [m]. Returns (ny, nx): a probability for ∅, a density
    [1/rad or 1/m] for a detection.
    """
    corners = np.asarray(corners, dtype=float)
    null = math.isnan(z)
    out = np.ones(grid.shape) if null else np.zeros(grid.shape)
    ix0 = max(int(np.floor((corners[:, 0].min() - grid.x0) / grid.cell)), 0)
    ix1 = min(int(np.ceil((corners[:, 0].max() - grid.x0) / grid.cell)), grid.nx)
    iy0 = max(int(np.floor((corners[:, 1].min() - grid.y0) / grid.cell)), 0)
    iy1 = min(int(np.ceil((corners[:, 1].max() - grid.y0) / grid.cell)), grid.ny)
    if ix0 >= ix1 or iy0 >= iy1:
        return out
    offs = ((np.arange(sub) + 0.5) / sub - 0.5) * grid.cell                 # (sub,)
    px = (grid.xs[ix0:ix1, None] + offs).ravel()                             # (wx sub,)
    py = (grid.ys[iy0:iy1, None] + offs).ravel()                             # (wy sub,)
    gx, gy = np.meshgrid(px, py)
    lik = sensor.likelihood(z, pose, corners, np.stack([gx.ravel(), gy.ravel()], -1))
    wy, wx = iy1 - iy0, ix1 - ix0
    out[iy0:iy1, ix0:ix1] = lik.reshape(wy, sub, wx, sub).mean(axis=(1, 3))
    return out


@dataclass(frozen=True, eq=False)
class BoxLikelihood:
    """A likelihood on the grid that differs from a constant only on a box of cells:
    ``values`` (rows, cols) there, ``outside`` (1 for ∅, 0 for a detection) elsewhere."""

    rows: slice
    cols: slice
    values: NDArray[np.float64]
    outside: float

    def dense(self, grid: Grid) -> NDArray[np.float64]:
        """The likelihood on every cell (ny, nx)."""
        out = np.full(grid.shape, float(self.outside))
        out[self.rows, self.cols] = self.values
        return out


def _footprint_box(corners: NDArray, grid: Grid) -> tuple[int, int, int, int]:
    """Rows [iy0, iy1) and columns [ix0, ix1) of the cells a footprint (4, 2) touches."""
    ix0 = max(int(np.floor((corners[:, 0].min() - grid.x0) / grid.cell)), 0)
    ix1 = min(int(np.ceil((corners[:, 0].max() - grid.x0) / grid.cell)), grid.nx)
    iy0 = max(int(np.floor((corners[:, 1].min() - grid.y0) / grid.cell)), 0)
    iy1 = min(int(np.ceil((corners[:, 1].max() - grid.y0) / grid.cell)), grid.ny)
    return iy0, iy1, ix0, ix1


def cell_likelihood_box(sensor, z: float, pose: ArrayLike, corners: ArrayLike, grid: Grid,
                        sub: int = 4) -> BoxLikelihood:
    """:func:`cell_likelihood` on the cells the footprint touches, compiled
    (:func:`agents.kernels.cell_likelihood_box`; NumPy for other sensor models): the same
    values to round-off, without the full-grid array."""
    corners = kernels.as_input(corners)
    null = math.isnan(z)
    iy0, iy1, ix0, ix1 = _footprint_box(corners, grid)
    if ix0 >= ix1 or iy0 >= iy1:
        return BoxLikelihood(slice(0, 0), slice(0, 0), np.zeros((0, 0)), 1.0 if null else 0.0)
    if getattr(sensor, "code", -1) >= 0:   # a kind the kernels know (catalogue.SENSOR_KINDS)
        values = kernels.cell_likelihood_box(
            *sensor.kernel_params(), float(z), kernels.as_input(pose), corners,
            grid.xs[ix0:ix1], grid.ys[iy0:iy1], float(grid.cell), int(sub))
    else:
        values = cell_likelihood(sensor, z, pose, corners, grid, sub)[iy0:iy1, ix0:ix1]
    return BoxLikelihood(slice(iy0, iy1), slice(ix0, ix1), values, 1.0 if null else 0.0)


class BeliefCollapseError(RuntimeError):
    """The likelihoods left no probability anywhere on the grid (``on_collapse='raise'``)."""


def uniform_belief(grid: Grid, batch: tuple[int, ...] = ()) -> NDArray[np.float64]:
    """The uniform prior over the area, shape ``batch + (ny, nx)``."""
    return np.full(batch + grid.shape, 1.0 / (grid.nx * grid.ny))


def normalize(p: ArrayLike) -> NDArray[np.float64]:
    """``p / sum(p)`` over the last two axes (filterpy's discrete Bayes ``normalize``)."""
    p = np.asarray(p, dtype=float)
    return p / p.sum(axis=(-2, -1), keepdims=True)


def random_walk_kernel(q: float, cell: float, radius_sigmas: float = 3.0) -> NDArray:
    """1-D transition kernel of a Gaussian random walk on cells of side ``cell``.

    A Gaussian shape sampled at whole-cell offsets ``-r .. r`` (``r = ceil(3 std / cell)``),
    normalised, with its width tuned so that the kernel's variance is exactly ``q / cell^2``
    cells^2 (a plainly sampled Gaussian of std 0.63 cells, the paper's q = 10 m^2 on 5 m
    cells, is 1.2 % narrow). The walk is separable, so this kernel applied along x and then y
    is the 2-D transition ``P(x_k | x_{k-1})`` of Eq. 28, with exactly the variance q per axis.

    Returns ``(2r + 1,)`` weights summing to one.
    """
    if q < 0:
        raise ValueError(f"random-walk variance q must be >= 0 m^2, got {q!r}")
    if q == 0:
        return np.ones(1)
    target = q / cell**2  # [cells^2]
    r = max(1, math.ceil(radius_sigmas * math.sqrt(target)))
    offsets = np.arange(-r, r + 1, dtype=float)

    def kernel(width: float) -> NDArray:
        k = np.exp(-0.5 * (offsets / width) ** 2)
        return k / k.sum()

    # the kernel's variance grows monotonically with the sampled width: bisect for it
    lo, hi = 1e-3, 2.0 * math.sqrt(target) + 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if float(kernel(mid) @ offsets**2) < target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return kernel(0.5 * (lo + hi))


@dataclass(frozen=True, eq=False)
class RoadWeights:
    """The weights that restrict the random walk of Eq. 28 to the streets.

    With ``m`` (ny, nx) the fraction of each cell that is street and K the walk's 2-D kernel,
    the road-constrained transition moves a target from cell s to cell d with probability
    ``P(d | s) = m_d K(d - s) / (K * m)_s``: the walk's step, conditioned on landing on a
    street. Its Chapman-Kolmogorov sum is then one more convolution with the same kernel,

    ``P(x_k) = m ⊙ K * (P(x_{k-1}) ⊘ (K * m))``   (Eq. 28 on streets),

    exact because K is symmetric. ``post`` is m, ``pre`` is ``1 / (K * m)`` (0 where no street
    is within the kernel's reach: mass there has nowhere to go). Both (ny, nx), C-contiguous.
    """

    post: NDArray[np.float64]
    pre: NDArray[np.float64]

    @classmethod
    def build(cls, mask: ArrayLike, kernel: ArrayLike) -> RoadWeights:
        """The weights of the street fraction ``mask`` (ny, nx) in [0, 1] for the walk's 1-D
        kernel (2r + 1,); the convolution reflects at the borders, as :func:`predict`."""
        m = np.ascontiguousarray(mask, dtype=float)
        if m.ndim != 2 or not np.all((m >= 0) & (m <= 1)):
            raise ValueError("a street mask is (ny, nx) with values in [0, 1]")
        if not m.any():
            raise ValueError("the street mask has no street cell")
        norm = predict(m, kernel)
        pre = np.divide(1.0, norm, out=np.zeros_like(norm), where=norm > 1e-12)
        return cls(post=m, pre=np.ascontiguousarray(pre))

    def crop(self, rows: slice, cols: slice) -> RoadWeights:
        """The weights on a box of cells (contiguous copies)."""
        return RoadWeights(post=np.ascontiguousarray(self.post[rows, cols]),
                           pre=np.ascontiguousarray(self.pre[rows, cols]))

    def arrays(self) -> tuple[NDArray, NDArray]:
        """(pre, post) as the compiled kernels take them."""
        return self.pre, self.post


NO_ROAD = (np.zeros((0, 0)), np.zeros((0, 0)))   # the kernels' (pre, post) of a free walk


def road_arrays(road: RoadWeights | None) -> tuple[NDArray, NDArray]:
    """(pre, post) for the compiled kernels: the road's weights, or empty arrays (no road)."""
    return NO_ROAD if road is None else road.arrays()


def predict(p: ArrayLike, kernel: ArrayLike,
            road: RoadWeights | None = None) -> NDArray[np.float64]:
    """Chapman-Kolmogorov prediction (Eq. 28) for a separable, symmetric transition kernel.

    ``P(x_k | z_{1:k-1}) = sum_{x_{k-1}} P(x_{k-1} | z_{1:k-1}) P(x_k | x_{k-1})``, computed as
    two 1-D convolutions (along x, then y).

    The border reflects: the target is known to stay inside the area, so probability that the
    walk would carry across an edge is mirrored back into the cells it crossed from (the
    world's truth reflects the same way, :func:`world.target.reflect_into`). Mass is therefore
    conserved exactly, as long as the kernel is no wider than the grid.

    With ``road`` the walk is confined to the streets (:class:`RoadWeights`):
    ``road.post ⊙ K * (p ⊙ road.pre)``, which conserves the mass of a belief on the streets.

    Parameters
    ----------
    p : (..., ny, nx) belief. kernel : (2r + 1,) symmetric weights summing to 1.
    road : the street weights on the same (ny, nx) cells, or None (a free walk).

    Returns
    -------
    (..., ny, nx) predicted belief.
    """
    from scipy.ndimage import convolve1d  # the reference: agent processes use the kernel

    p = np.asarray(p, dtype=float)
    kernel = np.asarray(kernel, dtype=float)
    if kernel.size == 1:
        return p * kernel[0]
    if road is not None:
        p = p * road.pre
    out = convolve1d(p, kernel, axis=-1, mode="reflect")
    out = convolve1d(out, kernel, axis=-2, mode="reflect", output=out)
    if road is not None:
        out *= road.post
    return out


def predict_fast(p: ArrayLike, kernel: NDArray,
                 road: RoadWeights | None = None) -> NDArray[np.float64]:
    """:func:`predict`, compiled for one belief (ny, nx) (:func:`agents.kernels.predict`,
    :func:`agents.kernels.predict_road`: the same numbers), NumPy for a batch or a
    one-cell kernel. ``kernel`` (2r + 1,) C-contiguous."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or kernel.size == 1:
        return predict(p, kernel, road)
    b = kernels.as_input(p)
    if road is None:
        return kernels.predict(b, kernel)
    return kernels.predict_road(b, kernel, *road.arrays())


def update(p: ArrayLike, likelihoods: Iterable[ArrayLike] | NDArray, *,
           on_collapse: str = "reset") -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Bayes update with the product of independent likelihoods (Eq. 27 with Eq. 29).

    ``P(x | z^1 .. z^M) ∝ P(x) prod_j P(z^j | x)``: observations of different sensors are
    independent given the target position, so the team's likelihood is the product.

    The product is taken in linear space (fast); if its total falls below 1e-280 it is
    recomputed in log space (no underflow). If no cell keeps any probability — an observation
    that the belief holds impossible, e.g. repeated ∅ with P_miss = 0 over all the mass, or a
    detection where the belief has none after the target left its support — the belief has
    *collapsed*, and ``on_collapse`` says what happens:

    - ``"reset"`` (default): restart from the uniform prior updated with the same
      likelihoods (re-acquisition); if even that has no mass, the uniform prior. The returned
      flag marks these beliefs, so the caller can log the event. Never NaN.
    - ``"raise"``: raise :class:`BeliefCollapseError`.

    Parameters
    ----------
    p : (..., ny, nx) prior belief.
    likelihoods : iterable of arrays broadcastable to ``p`` (probabilities for ∅, densities
        otherwise; any positive scale), or one stacked array ``(M, ..., ny, nx)``.

    Returns
    -------
    posterior : (..., ny, nx), sums to 1. collapsed : (...) bool.
    """
    if on_collapse not in ("reset", "raise"):
        raise ValueError(f"on_collapse must be 'reset' or 'raise', got {on_collapse!r}")
    prior = np.asarray(p, dtype=float)
    liks = [np.asarray(lik, dtype=float) for lik in likelihoods]
    post = prior
    for lik in liks:
        post = post * lik
    if not liks:
        post = prior.copy()
    z = post.sum(axis=(-2, -1), keepdims=True)
    bad = ~(z > _TINY)
    if np.any(bad):
        post, z = _log_space_product(prior, liks, post, z, bad)
        bad = ~(z > 0)
    collapsed = bad[..., 0, 0]
    if np.any(collapsed):
        if on_collapse == "raise":
            raise BeliefCollapseError(
                f"no probability left in {int(collapsed.sum())} belief(s) after the update")
        flat = np.ones_like(prior)
        fresh, fz = _log_space_product(flat, liks, flat.copy(), np.zeros_like(z), bad)
        fresh = np.where(fz > 0, fresh, 1.0)
        fz = np.where(fz > 0, fz, fresh.sum(axis=(-2, -1), keepdims=True))
        post = np.where(bad, fresh, post)
        z = np.where(bad, fz, z)
    return post / z, collapsed


def _log_space_product(prior: NDArray, liks: list[NDArray], post: NDArray, z: NDArray,
                       redo: NDArray) -> tuple[NDArray, NDArray]:
    """Recompute ``prior * prod(liks)`` in log space where ``redo`` (..., 1, 1) is set,
    rescaled so that its largest cell is 1; returns the product and its total."""
    with np.errstate(divide="ignore"):
        logp = np.log(prior)
        for lik in liks:
            logp = logp + np.log(lik)
    top = logp.max(axis=(-2, -1), keepdims=True)
    finite = np.isfinite(top)
    scaled = np.where(finite, np.exp(logp - np.where(finite, top, 0.0)), 0.0)
    post = np.where(redo, scaled, post)
    z = np.where(redo, post.sum(axis=(-2, -1), keepdims=True), z)
    return post, z


def entropy(p: ArrayLike, cell_area: float) -> NDArray[np.float64]:
    """Differential entropy of a gridded belief [nats] (Eq. 1).

    ``H = -sum_c p_c log(p_c / A) = sum_c entr(p_c) + log A`` for a belief that sums to one,
    with the density uniform inside each cell of area A [m^2] (0 log 0 = 0). Can be negative.
    (..., ny, nx) -> (...).
    """
    p = np.asarray(p, dtype=float)
    flat = p.reshape((*p.shape[:-2], -1))
    # -sum p log p, with log(p + 1e-300) so that 0 log 0 = 0 without the slow entr ufunc:
    # the shift changes no term by more than 1e-297.
    logp = np.log(flat + 1e-300)
    return -np.einsum("...i,...i->...", flat, logp) + math.log(cell_area)


def mean(p: ArrayLike, grid: Grid) -> NDArray[np.float64]:
    """Mean target position ``E[x]`` [m]: (..., ny, nx) -> (..., 2)."""
    p = np.asarray(p, dtype=float)
    mx = p.sum(axis=-2) @ grid.xs
    my = p.sum(axis=-1) @ grid.ys
    return np.stack([mx, my], axis=-1)


def covariance(p: ArrayLike, grid: Grid) -> NDArray[np.float64]:
    """Covariance of the target position [m^2]: (..., ny, nx) -> (..., 2, 2).

    Cell-centre moments; add ``cell^2 / 12`` to the diagonal for the uniform-in-cell density.
    """
    p = np.asarray(p, dtype=float)
    px = p.sum(axis=-2)
    py = p.sum(axis=-1)
    mx, my = px @ grid.xs, py @ grid.ys
    vxx = px @ grid.xs**2 - mx**2
    vyy = py @ grid.ys**2 - my**2
    vxy = np.einsum("...ij,i,j->...", p, grid.ys, grid.xs) - mx * my
    return np.stack([np.stack([vxx, vxy], -1), np.stack([vxy, vyy], -1)], -2)


def map_cell(p: ArrayLike, grid: Grid) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Most likely cell: its indices (..., 2) ``[iy, ix]`` and centre (..., 2) [m]."""
    p = np.asarray(p, dtype=float)
    flat = p.reshape((*p.shape[:-2], -1)).argmax(axis=-1)
    iy, ix = np.divmod(flat, grid.nx)
    return np.stack([iy, ix], -1), np.stack([grid.xs[ix], grid.ys[iy]], -1)


def mass_in(p: ArrayLike, mask: ArrayLike) -> NDArray[np.float64]:
    """Probability that the target is in the masked cells (e.g. a footprint): (..., ny, nx)
    with a broadcastable bool mask -> (...)."""
    p = np.asarray(p, dtype=float)
    return np.where(mask, p, 0.0).sum(axis=(-2, -1))


@dataclass(frozen=True, eq=False)
class RoadWalk:
    """The filter's model of a target on streets: the Gaussian random walk of variance ``q``
    [m^2] per step per axis, conditioned on landing on a street (:class:`RoadWeights`).
    ``mask`` (ny, nx): the fraction of each grid cell that is street, in [0, 1]."""

    q: float
    mask: NDArray[np.float64]


def filter_motion(scenario) -> RandomWalk | RoadWalk:
    """The motion model the agents' filter and planner apply in a scenario: on streets
    (``target.model = "streets"``) the random walk of variance ``target.q`` confined to the
    street map's cells (:func:`world.streets.street_mask`), unless ``target.filter_model =
    "random_walk"`` has them assume the free walk; else the free walk."""
    t = scenario.target
    if t.model == "streets" and t.filter_model == "truth":
        return RoadWalk(t.q, street_mask(scenario))
    return RandomWalk(t.q)


def motion_weights(motion: MotionModel | RoadWalk,
                   grid: Grid) -> tuple[NDArray, RoadWeights | None]:
    """The filter's transition for a motion model: the walk's 1-D kernel (2r + 1,) and, for
    a :class:`RoadWalk`, its street weights (None when the kernel is one cell wide: the
    target then never leaves its cell)."""
    if not isinstance(motion, RandomWalk | RoadWalk):
        raise TypeError(f"the grid filter has no predictor for {type(motion).__name__}")
    kernel = np.ascontiguousarray(random_walk_kernel(motion.q, grid.cell))
    if not isinstance(motion, RoadWalk) or kernel.size == 1:
        return kernel, None
    if motion.mask.shape != grid.shape:
        raise ValueError(f"street mask {motion.mask.shape} is not the grid's {grid.shape}")
    return kernel, RoadWeights.build(motion.mask, kernel)


class GridFilter:
    """Stateful recursive Bayes filter holding one belief (or a batch) on a grid; for one
    belief it meets the :class:`agents.bayes.BayesFilter` contract (:meth:`fuse`).

    A thin shell around :func:`predict`, :func:`update` and the summaries: composition, not
    flags — the motion model is a component (``motion=``: a :class:`RandomWalk`, or a
    :class:`RoadWalk` for a target on streets, whose belief is cut to the streets).
    """

    def __init__(self, grid: Grid, motion: MotionModel | RoadWalk,
                 belief: ArrayLike | None = None, on_collapse: str = "reset") -> None:
        self.grid = grid
        self.motion = motion
        self.kernel, self.road = motion_weights(motion, grid)
        self.on_collapse = on_collapse
        self.belief = uniform_belief(grid) if belief is None else normalize(belief)
        if self.belief.shape[-2:] != grid.shape:
            raise ValueError(f"belief shape {self.belief.shape} does not end in the grid's "
                             f"{grid.shape}")
        if isinstance(motion, RoadWalk):
            on_street = self.belief * motion.mask
            if not np.all(on_street.sum(axis=(-2, -1)) > 0):
                raise ValueError("the initial belief puts no probability on a street")
            self.belief = normalize(on_street)
        self.collapses = 0

    def predict(self) -> NDArray[np.float64]:
        """Advance the belief one step (Eq. 28; compiled for a single belief, the same numbers
        as :func:`predict`). On streets, mass the reset after a collapse left beyond the
        streets' reach is dropped and the rest renormalised."""
        self.belief = predict_fast(self.belief, self.kernel, self.road)
        if self.road is not None:
            total = self.belief.sum(axis=(-2, -1), keepdims=True)
            if np.any(np.abs(total - 1.0) > 1e-9):
                self.belief = self.belief / np.where(total > 0, total, 1.0)
        return self.belief

    def update(self, *likelihoods: ArrayLike) -> NDArray[np.bool_]:
        """Fuse any number of likelihoods (Eq. 27, 29); returns the collapse flags."""
        self.belief, collapsed = update(self.belief, likelihoods, on_collapse=self.on_collapse)
        self.collapses += int(np.sum(collapsed))
        return collapsed

    def update_boxes(self, likelihoods: list[BoxLikelihood]) -> bool:
        """Fuse likelihoods given on boxes (Eq. 27, 29), the same numbers as :meth:`update`
        with their dense arrays: the products are taken box by box in the same order, and
        the rare underflow or collapse goes to :func:`update`. Returns the collapse flag."""
        post = self.belief.copy()
        for lik in likelihoods:
            post[lik.rows, lik.cols] *= lik.values
            if lik.outside != 1.0:
                keep = post[lik.rows, lik.cols].copy()
                post *= lik.outside
                post[lik.rows, lik.cols] = keep
        z = post.sum(axis=(-2, -1), keepdims=True)
        if self.belief.ndim != 2 or not z > _TINY:
            return bool(np.any(self.update(*[lik.dense(self.grid) for lik in likelihoods])))
        self.belief = post / z
        return False

    def step(self, likelihood: ArrayLike) -> float:
        """Predict (Eq. 28), fuse one dense likelihood (Eq. 27) and return the posterior's
        entropy [nats] (Eq. 1), in one compiled pass for a single belief
        (:func:`agents.kernels.predict_update_entropy`); the same numbers as
        :meth:`predict`, :meth:`update` and :meth:`entropy` to round-off."""
        lik = kernels.as_input(likelihood)
        if self.belief.ndim == 2 and lik.shape == self.belief.shape:
            post, h, _ = kernels.predict_update_entropy(kernels.as_input(self.belief),
                                                        self.kernel, *road_arrays(self.road),
                                                        lik, math.log(self.grid.cell_area))
            if math.isfinite(h):
                self.belief = post
                return h
        self.predict()
        self.update(likelihood)
        return float(np.mean(self.entropy()))

    def entropy(self) -> NDArray[np.float64]:
        """Differential entropy [nats] (Eq. 1; compiled for a single belief)."""
        if self.belief.ndim == 2:
            return np.float64(kernels.entropy(kernels.as_input(self.belief),
                                              math.log(self.grid.cell_area)))
        return entropy(self.belief, self.grid.cell_area)

    def mean(self) -> NDArray[np.float64]:
        """Mean position [m]."""
        return mean(self.belief, self.grid)

    def covariance(self) -> NDArray[np.float64]:
        """Position covariance [m^2]."""
        return covariance(self.belief, self.grid)

    def map_cell(self) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Most likely cell (indices, centre)."""
        return map_cell(self.belief, self.grid)

    def mass_in(self, mask: ArrayLike) -> NDArray[np.float64]:
        """Probability inside the masked cells."""
        return mass_in(self.belief, mask)

    def fuse(self, measurements: Sequence[Measurement]) -> bool:
        """Fuse a step's measurements (the :class:`agents.bayes.BayesFilter` contract):
        :meth:`update_boxes` with each one's cell-averaged likelihood
        (:func:`cell_likelihood_box`, Eq. 29), in order (Eq. 27). Returns the collapse
        flag."""
        return self.update_boxes([cell_likelihood_box(m.sensor, float(m.z), m.pose,
                                                      m.corners, self.grid)
                                  for m in measurements])
