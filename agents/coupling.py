"""Information between the observations of two limited-range sensors (Eq. 18-23).

A sensor is seen through its *discretised view* on a set of n state cells
(:class:`DiscretizedSensor`): in cell c it detects with probability ``p_detect[c]`` and then
reports ``z ~ N(mean[c], sigma^2)`` (wrapped on the circle when ``circular``); otherwise it
reports z = ∅. The observation space is {∅} ∪ R, and the state prior is a probability vector
``prior`` (n,) over the same cells. All quantities are in nats.

Exact information (:func:`mutual_information`, Eq. 18) sums the four outcome blocks
(∅∅, ∅z, z∅, zz) of ``P(z1, z2) log P(z1, z2) / (P(z1) P(z2))``; the continuous parts are
integrated by the quadrature below. The most informative upper bound
(:func:`most_informative_bound`, Eq. 21-23) needs only sensor 1's *region*. For disjoint
footprints the information has the closed form of Eq. 20 (:func:`disjoint_mutual_information`).

Quadrature
----------
Every density here is a finite Gaussian mixture ``g(z) = sum_c w_c N(z; m_c, sigma^2)``, an
analytic function, and every integrand (``g log g``, ``f log f / (g1 g2)``) is smooth on the
scale sigma. Integrals are taken with the trapezoidal rule on a uniform node set of step
``h = sigma / points_per_sigma``: on the real line over ``[min m - 9 sigma, max m + 9 sigma]``
(the tails beyond hold < 1e-18 of the mass), on the circle over the full period (where the
trapezoidal rule is spectrally accurate for periodic integrands) or, when all means fit in an
arc that leaves a gap wider than 18 sigma, over that arc padded by 9 sigma. For a Gaussian the
trapezoidal error decays like ``exp(-2 pi^2 points_per_sigma^2)``; with the default 4 points per
sigma the measured change against 16 points per sigma is below 1e-9 nats on the Fig. 4/5
set-ups (``tests/agents/test_coupling.py``), far inside the 1e-3 nats the reference needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# (scipy.special is imported by the functions that use it, so that an agent process, which
# needs only what agents.bound takes from here, does not load it)
from world.sensors import gaussian_density

__all__ = [
    "DiscretizedSensor",
    "conditional_observation_entropy",
    "disjoint_mutual_information",
    "expected_conditional_entropy",
    "mixed_entropy",
    "most_informative_bound",
    "mutual_information",
    "noise_entropy",
    "observation_entropy",
]

_PAD_SIGMAS = 9.0


@dataclass(frozen=True, eq=False)
class DiscretizedSensor:
    """A sensor's view of n state cells.

    Parameters
    ----------
    p_detect : (n,) ``P(z != ∅ | x_c)`` in [0, 1].
    mean : (n,) mean of the measurement given x_c (x itself for a scalar position sensor,
        the bearing [rad] or range [m] otherwise).
    sigma : Gaussian noise std (same unit as ``mean``), > 0.
    circular : True for bearings: residuals wrap at 2 pi, the density is the wrapped normal.
    """

    p_detect: NDArray[np.float64]
    mean: NDArray[np.float64]
    sigma: float
    circular: bool = False

    def __post_init__(self) -> None:
        pd = np.asarray(self.p_detect, dtype=float)
        mu = np.asarray(self.mean, dtype=float)
        if pd.ndim != 1 or mu.shape != pd.shape:
            raise ValueError(f"p_detect and mean must both have shape (n,), got {pd.shape} and "
                             f"{mu.shape}")
        if not np.all(np.isfinite(pd)) or np.any(pd < 0) or np.any(pd > 1):
            raise ValueError("p_detect must be finite and in [0, 1]")
        if not np.all(np.isfinite(mu)):
            raise ValueError("mean must be finite")
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be finite and > 0, got {self.sigma!r}")
        if self.circular and self.sigma > math.pi:
            raise ValueError(f"circular sigma must be <= pi rad, got {self.sigma!r}")
        object.__setattr__(self, "p_detect", pd)
        object.__setattr__(self, "mean", mu)

    @property
    def n(self) -> int:
        """Number of cells."""
        return self.p_detect.shape[0]

    @classmethod
    def from_sensor(cls, sensor, pose: ArrayLike, corners: ArrayLike,
                    points: ArrayLike) -> DiscretizedSensor:
        """The view of a :class:`world.sensors.Sensor` at ``pose`` with footprint ``corners``
        on cell centres ``points`` (n, 2) [m]."""
        p_detect, mu = sensor.discretize(pose, corners, points)
        return cls(p_detect=p_detect, mean=mu, sigma=sensor.sigma, circular=sensor.circular)

    def density(self, z: ArrayLike, cells: ArrayLike | None = None) -> NDArray[np.float64]:
        """Noise density ``N(z_k; mean_c, sigma^2)`` (no detection factor): (m,) -> (m, n_cells)."""
        mu = self.mean if cells is None else self.mean[cells]
        z = np.asarray(z, dtype=float)
        return gaussian_density(z[:, None] - mu[None, :], self.sigma, self.circular)


# --- quadrature --------------------------------------------------------------------------------

def _nodes(means: NDArray, sigma: float, circular: bool,
           points_per_sigma: float) -> tuple[NDArray, float]:
    """Quadrature nodes and step for integrating mixtures with these means (module docstring)."""
    h = sigma / points_per_sigma
    if means.size == 0:
        return np.zeros(0), h
    if circular:
        m = np.sort(np.mod(means, 2.0 * math.pi))
        gaps = np.diff(np.concatenate([m, m[:1] + 2.0 * math.pi]))
        i = int(np.argmax(gaps))
        if gaps[i] <= 2.0 * _PAD_SIGMAS * sigma:
            k = math.ceil(2.0 * math.pi / h)
            return -math.pi + (2.0 * math.pi / k) * np.arange(k), 2.0 * math.pi / k
        # all means lie in the arc from m[i+1] to m[i] (+2 pi); integrate over it only
        start = m[(i + 1) % m.size]
        end = m[i] + (2.0 * math.pi if i + 1 < m.size else 0.0)
        if end < start:
            end += 2.0 * math.pi
        lo, hi = start - _PAD_SIGMAS * sigma, end + _PAD_SIGMAS * sigma
    else:
        lo, hi = means.min() - _PAD_SIGMAS * sigma, means.max() + _PAD_SIGMAS * sigma
    k = max(2, math.ceil((hi - lo) / h) + 1)
    z = np.linspace(lo, hi, k)
    return z, float(z[1] - z[0])


def _check_prior(prior: ArrayLike, n: int) -> NDArray[np.float64]:
    w = np.asarray(prior, dtype=float)
    if w.shape != (n,):
        raise ValueError(f"prior must have shape ({n},) like the sensors' cells, got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("prior must be finite and non-negative")
    total = w.sum()
    if abs(total - 1.0) > 1e-6:
        raise ValueError(f"prior must sum to 1, sums to {total!r}")
    return w / total


def _same_cells(s1: DiscretizedSensor, s2: DiscretizedSensor) -> None:
    if s1.n != s2.n:
        raise ValueError(f"the two sensors are discretised on different cells ({s1.n} vs {s2.n})")


# --- entropies ---------------------------------------------------------------------------------

def mixed_entropy(p_null: ArrayLike, density: ArrayLike, dz: float) -> NDArray[np.float64]:
    """Entropy of an observation z in {∅} ∪ R [nats].

    ``H(z) = -P(∅) log P(∅) - ∫ p(z) log p(z) dz``, the integral a trapezoidal sum of step dz
    over density samples on the last axis. ``p_null`` (...) and ``density`` (..., m).
    """
    from scipy.special import xlogy

    dens = np.asarray(density, dtype=float)
    return -xlogy(p_null, p_null) - dz * xlogy(dens, dens).sum(axis=-1)


def noise_entropy(sigma: float, circular: bool = False) -> float:
    """Differential entropy of the measurement noise [nats].

    ``1/2 log(2 pi e sigma^2)``; for a circular sensor the wrapped normal's, by quadrature over
    the circle when sigma >= 0.5 rad (below, the two agree to 1e-8).
    """
    if not circular or sigma < 0.5:
        return 0.5 * math.log(2.0 * math.pi * math.e * sigma * sigma)
    from scipy.special import xlogy

    z, h = _nodes(np.zeros(1), sigma, True, 16.0)
    f = gaussian_density(z, sigma, True)
    return float(-h * xlogy(f, f).sum())


def conditional_observation_entropy(sensor: DiscretizedSensor) -> NDArray[np.float64]:
    """``H(z | x_c)`` for every cell (n,) [nats]: the binary detection entropy plus, if
    detected, the noise entropy: ``-(1-d) log(1-d) - d log d + d h_noise``."""
    from scipy.special import xlogy

    d = sensor.p_detect
    return -xlogy(1.0 - d, 1.0 - d) - xlogy(d, d) + d * noise_entropy(sensor.sigma,
                                                                      sensor.circular)


def expected_conditional_entropy(prior: ArrayLike, sensor: DiscretizedSensor) -> float:
    """``H(z | x) = sum_c P(x_c) H(z | x_c)`` [nats]."""
    w = _check_prior(prior, sensor.n)
    return float(w @ conditional_observation_entropy(sensor))


def observation_entropy(prior: ArrayLike, sensor: DiscretizedSensor,
                        points_per_sigma: float = 4.0) -> float:
    """Entropy of the predicted observation ``H(P(z))`` [nats], z in {∅} ∪ R.

    ``P(∅) = sum_c w_c (1 - d_c)`` and ``p(z) = sum_c w_c d_c N(z; m_c, sigma^2)``.
    """
    w = _check_prior(prior, sensor.n)
    p_null, _z, h, g = _marginal(w, sensor, points_per_sigma)
    return float(mixed_entropy(p_null, g, h))


def _marginal(w: NDArray, s: DiscretizedSensor, pps: float):
    """``P(∅)``, the nodes, step and detection density of one sensor's observation."""
    det = w * s.p_detect
    cells = np.flatnonzero(det > 0)
    z, h = _nodes(s.mean[cells], s.sigma, s.circular, pps)
    g = s.density(z, cells) @ det[cells] if cells.size else np.zeros(0)
    return float(w @ (1.0 - s.p_detect)), z, h, g


# --- mutual information ------------------------------------------------------------------------

def mutual_information(prior: ArrayLike, s1: DiscretizedSensor, s2: DiscretizedSensor,
                       points_per_sigma: float = 4.0) -> float:
    """Mutual information of two sensors' simultaneous observations (Eq. 18) [nats].

    ``I(z1; z2) = ∫∫ P(z1, z2) log [P(z1, z2) / (P(z1) P(z2))]`` with
    ``P(z1, z2) = sum_c P(z1 | x_c) P(z2 | x_c) P(x_c)``, over the four outcome blocks:

    - ∅∅ : ``P(∅, ∅) = sum_c w_c (1 - d1_c)(1 - d2_c)``;
    - ∅z and z∅ : densities ``sum_c w_c (1 - d1_c) d2_c N2_c(z2)`` and its mirror;
    - zz : ``F(z1, z2) = sum_c w_c d1_c d2_c N1_c(z1) N2_c(z2)``, a matrix product over cells.

    Each block is ``sum rel_entr(joint, product of marginals)``, so every term is >= 0 up to
    quadrature error (module docstring: error well below 1e-6 nats at the default).

    Parameters
    ----------
    prior : (n,) cell probabilities, sums to 1. s1, s2 : views on the same n cells.
    points_per_sigma : quadrature density (module docstring).
    """
    from scipy.special import rel_entr

    _same_cells(s1, s2)
    w = _check_prior(prior, s1.n)
    d1, d2 = s1.p_detect, s2.p_detect
    n1, n2 = 1.0 - d1, 1.0 - d2
    p_null1, z1, h1, g1 = _marginal(w, s1, points_per_sigma)
    p_null2, z2, h2, g2 = _marginal(w, s2, points_per_sigma)

    total = float(rel_entr(w @ (n1 * n2), p_null1 * p_null2))          # ∅∅
    cells2 = np.flatnonzero(w * n1 * d2 > 0)
    if cells2.size:                                                     # ∅1 z2
        f = s2.density(z2, cells2) @ (w * n1 * d2)[cells2]
        total += h2 * _kl_sum(f, p_null1 * g2)
    cells1 = np.flatnonzero(w * d1 * n2 > 0)
    if cells1.size:                                                     # z1 ∅2
        f = s1.density(z1, cells1) @ (w * d1 * n2)[cells1]
        total += h1 * _kl_sum(f, g1 * p_null2)
    both = np.flatnonzero(w * d1 * d2 > 0)
    if both.size:                                                       # z1 z2
        a = s1.density(z1, both) * (w * d1 * d2)[both]                  # (m1, k)
        joint = a @ s2.density(z2, both).T                              # (m1, m2)
        total += h1 * h2 * _kl_sum(joint, np.outer(g1, g2))
    return max(total, 0.0) if total > -1e-12 else total


def _kl_sum(f: NDArray, g: NDArray) -> float:
    """``sum f log(f / g)`` over entries where f carries mass (negligible underflow ignored)."""
    from scipy.special import rel_entr

    keep = f > 1e-300
    return float(rel_entr(f[keep], g[keep]).sum())


def most_informative_bound(prior: ArrayLike, region1: ArrayLike, s2: DiscretizedSensor,
                           points_per_sigma: float = 4.0) -> float:
    """The most informative upper bound ``Î(z1; z2) >= I(z1; z2)`` (Eq. 21-23) [nats].

    Sensor 1 is replaced by a perfect, limited-range sensor (Eq. 22): ``z1 = x`` if x is in
    ``region1``, ``z1 = ∅`` otherwise. Then (Eq. 23)

    ``Î = H(z2) - [ sum_{c in R1} P(x_c) H(z2 | x_c) + P(x ∉ R1) H(z2 | x ∉ R1) ]``,
    ``P(z2 | x ∉ R1) = sum_{c ∉ R1} P(z2 | x_c) P(x_c) / P(x ∉ R1)``;

    cells of R1 − R2 add nothing (there z2 = ∅ for sure). Only sensor 1's region enters, not
    its model: this is what lets agents exchange footprints instead of sensor models.

    Computed in the equivalent, termwise non-negative form
    ``Î = sum_{c in R1} w_c KL(P(z2 | x_c) || P(z2)) + P(x ∉ R1) KL(P(z2 | x ∉ R1) || P(z2))``
    (the mutual information of z2 with the perfect sensor's outcome), which avoids cancelling
    large entropies; ``tests/agents/test_coupling.py`` checks it against Eq. 23 literally.
    Î >= I holds whenever sensor 1 never detects outside ``region1`` (data processing: the
    real z1 is a noisy function of the perfect one).

    Parameters
    ----------
    prior : (n,) cell probabilities. region1 : (n,) bool, sensor 1's footprint.
    s2 : sensor 2's view on the same n cells.
    """
    from scipy.special import rel_entr

    w = _check_prior(prior, s2.n)
    r1 = np.asarray(region1, dtype=bool)
    if r1.shape != (s2.n,):
        raise ValueError(f"region1 must have shape ({s2.n},), got {r1.shape}")
    d2, n2 = s2.p_detect, 1.0 - s2.p_detect
    p_null2, z2, h2, g2 = _marginal(w, s2, points_per_sigma)

    total = 0.0
    inside = np.flatnonzero(r1 & (w > 0))
    if inside.size:
        # KL(P(z2 | x_c) || P(z2)) for each cell of R1: the ∅ part plus the detection part
        kl_null = rel_entr(n2[inside], p_null2)
        det = np.flatnonzero(d2[inside] > 0)
        kl_det = np.zeros(inside.size)
        if det.size:
            cells = inside[det]
            f = s2.density(z2, cells) * d2[cells]                        # (m, k)
            kl_det[det] = h2 * np.where(f > 1e-300, rel_entr(f, g2[:, None]), 0.0).sum(axis=0)
        total += float(w[inside] @ (kl_null + kl_det))
    out = ~r1
    p_out = float(w[out].sum())
    if p_out > 0:
        wo = np.where(out, w, 0.0) / p_out
        total += p_out * float(rel_entr(wo @ n2, p_null2))
        cells = np.flatnonzero(wo * d2 > 0)
        if cells.size:
            f = s2.density(z2, cells) @ (wo * d2)[cells]
            total += p_out * h2 * _kl_sum(f, g2)
    return total


def disjoint_mutual_information(prior: ArrayLike, s1: DiscretizedSensor,
                                s2: DiscretizedSensor) -> float:
    """Mutual information of two sensors with disjoint footprints (Eq. 20) [nats].

    ``I = (P(∅1) - 1) log P(∅2) + (P(∅2) - 1) log P(∅1)
    + P(∅1, ∅2) log [P(∅1, ∅2) / (P(∅1) P(∅2))]``, with the no-observation probabilities
    under the prior. Valid when no cell with prior mass is seen by both sensors
    (``d1 d2 = 0`` there); then only the detection *events* are coupled.
    """
    from scipy.special import rel_entr, xlogy

    _same_cells(s1, s2)
    w = _check_prior(prior, s1.n)
    n1, n2 = 1.0 - s1.p_detect, 1.0 - s2.p_detect
    p1, p2 = float(w @ n1), float(w @ n2)
    # the detection probabilities summed directly (not as 1 - P(∅), which can round to a
    # tiny negative number beside a P(∅) of exactly 0 and give -inf)
    q1, q2 = float(w @ s1.p_detect), float(w @ s2.p_detect)
    p12 = float(w @ (n1 * n2))
    return float(-xlogy(q1, p2) - xlogy(q2, p1) + rel_entr(p12, p1 * p2))
