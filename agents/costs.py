"""The costs a plan decision minimises, as components composed into one objective.

A cost component maps a batch of C candidate plans to C values [nats]:
``cost(ctx, batch) -> (C,)``, with ``ctx`` the decision's :class:`agents.decision.Context`
(the predicted prior, the common random numbers, the memo of individual costs;
:class:`Context`) and ``batch``
a :class:`Batch` (the candidates' turn rates (C, T) and, computed once and shared, their
views). :func:`compose` builds the objective the scenario names, and the decision, the work
done ahead of time, the tests, the figures and the predictions all evaluate these same objects:

- :class:`Individual`: ``J_q`` (Eq. 11), the agent's own expected entropy over the horizon;
- :class:`BoundCoupling`: ``sum_m sum_t w_t Î_t(z^m; z^q)`` from the teammates' announced
  footprints (Eq. 9, 10, 23; ``w_t``: :func:`agents.bound.coupling_weights`);
- :class:`JointCoupling`: the team's expected entropy with every teammate's sensor simulated
  (Eq. 3); it replaces :class:`Individual`, whose part it contains;
- :class:`ReachBeyondHorizon`: minus the value of what the plan can still sweep after the
  horizon (``planner.terminal = "reach"``, docs/EQUATIONS.md);
- :class:`OutsidePenalty`: ``planner.outside_cost`` per pose outside the area, while searching.

A new term is one class with a ``name`` and ``__call__(ctx, batch)`` and one
:func:`register_cost` line; a planner built with ``extra_costs=(name, ...)`` adds it to every
objective it composes (tests/agents/test_costs.py does it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agents.bound import coupling_weights, horizon_bound
from agents.horizon import Draws, PredictedPrior, SensorTrack
from world.catalogue import COUPLINGS

__all__ = [
    "COUPLINGS",
    "Batch",
    "BoundCoupling",
    "Composition",
    "Context",
    "Cost",
    "Individual",
    "JointCoupling",
    "Objective",
    "OutsidePenalty",
    "PlannerParts",
    "ReachBeyondHorizon",
    "check_coupling",
    "compose",
    "cost_names",
    "pair_bound",
    "register_cost",
]

#: A teammate's planned views: its track (1, T) and its footprints (1, T, 4, 2) [m].
View = tuple[SensorTrack, NDArray]


def check_coupling(coupling: str) -> str:
    """``coupling`` if it is one of :data:`COUPLINGS`; ValueError naming them otherwise."""
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling must be one of {COUPLINGS}, got {coupling!r}")
    return coupling


class PlannerParts(Protocol):
    """What the components use of a planner (:class:`agents.planner.RecedingHorizonPlanner`)."""

    steps: int
    params: object
    estimator: Callable
    composition: Composition

    def track(self, pose: NDArray, controls: NDArray) -> SensorTrack: ...

    def outside(self, track: SensorTrack) -> NDArray: ...

    def terminal_weight(self, prior: PredictedPrior) -> float: ...

    def claims(self, prior: PredictedPrior, others: list[View]) -> NDArray: ...


class Context(Protocol):
    """What the components use of a decision (:class:`agents.decision.Context`)."""

    planner: PlannerParts
    prior: PredictedPrior
    pose: NDArray

    def individual(self, controls: NDArray) -> NDArray: ...

    def reach(self, controls: NDArray, claim: NDArray) -> NDArray: ...


class Batch:
    """C candidate plans of one decision: ``controls`` (C, T) [rad/s] and their views
    ``track`` (a :class:`SensorTrack` of (C, T, 3) poses and (C, T, 4, 2) footprints),
    computed on first use and shared by every component that needs them."""

    __slots__ = ("_track", "controls", "ctx")

    def __init__(self, ctx: Context, controls: NDArray) -> None:
        self.ctx = ctx
        self.controls = np.ascontiguousarray(controls, dtype=float)
        self._track: SensorTrack | None = None

    def __len__(self) -> int:
        return len(self.controls)

    @property
    def track(self) -> SensorTrack:
        if self._track is None:
            self._track = self.ctx.planner.track(self.ctx.pose, self.controls)
        return self._track


class Cost(Protocol):
    """A cost component: values (C,) [nats] of a batch's C candidates."""

    name: str

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class Individual:
    """``J_q`` (C,) [nats] summed over the horizon (Eq. 11): the agent's own expected
    entropy, from the decision's memo where a candidate was evaluated before."""

    name: str = "individual"

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]:
        return ctx.individual(batch.controls).sum(axis=1)


def pair_bound(prior: PredictedPrior, track: SensorTrack, corners: NDArray,
               weights: NDArray) -> NDArray[np.float64]:
    """``sum_t w_t Î_t`` (C,) [nats]: the bound on the coupling of ``track``'s C candidates
    with one teammate's footprints ``corners`` (1, T, 4, 2) (Eq. 21-23, extended over the
    horizon by ``weights`` (T,))."""
    return horizon_bound(prior, track, corners) @ weights


@dataclass(frozen=True, eq=False)
class BoundCoupling:
    """The bound coupling term ``sum_m sum_t w_t Î_t(z^m; z^q)`` (C,) [nats] (Eq. 9, 23):
    teammate m taken as a perfect sensor on its announced footprints."""

    others: list[View]
    weights: NDArray                 # (T,) the horizon's extension of the per-step bounds
    name: str = "coupling"
    shares: tuple[float, ...] | None = None   # each view's probability (Dec-MCTS), or all 1

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]:
        # with shares, the expectation over each teammate's distribution of sequences
        # (Dec-MCTS): the bound is a sum of pairs, so it is the probability-weighted sum
        # (a share of 1 is exact: the plain sum, to the bit)
        shares = self.shares or (1.0,) * len(self.others)
        return sum(share * pair_bound(ctx.prior, batch.track, corners, self.weights)
                   for (_, corners), share in zip(self.others, shares, strict=True))


@dataclass(frozen=True, eq=False)
class JointCoupling:
    """The team's expected entropy (C,) [nats] over the horizon with every teammate's
    planned views simulated with its own sensor model in the same samples (Eq. 3)."""

    others: list[View]
    draws: Draws                     # common random numbers for 1 + len(others) sensors
    name: str = "joint"

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]:
        tracks = [batch.track] + [track for track, _ in self.others]
        return ctx.planner.estimator(ctx.prior, tracks, self.draws).sum(axis=1)


@dataclass(frozen=True, eq=False)
class ReachBeyondHorizon:
    """Minus ``kappa`` times the discounted probability each candidate (C,) can sweep after
    the horizon over what no teammate claims (``claim`` (ny, nx); ``kappa`` [nats per unit
    of probability]: :meth:`agents.planner.RecedingHorizonPlanner.terminal_weight`)."""

    kappa: float
    claim: NDArray
    name: str = "reach"

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]:
        return -(self.kappa * ctx.reach(batch.controls, self.claim))


@dataclass(frozen=True)
class OutsidePenalty:
    """``weight`` [nats] per pose of each candidate (C,) whose ground position is outside
    the area (composed while searching only: a tracked target may lead past the edge)."""

    weight: float
    name: str = "outside"

    def __call__(self, ctx: Context, batch: Batch) -> NDArray[np.float64]:
        return self.weight * ctx.planner.outside(batch.track)


@dataclass(frozen=True)
class Objective:
    """The sum of cost components, in order; ``parts`` keeps each one's values."""

    terms: tuple[Cost, ...]

    def __call__(self, ctx: Context, controls: NDArray) -> NDArray[np.float64]:
        """The objective's values (C,) [nats] of candidate controls (C, T)."""
        return self.parts(ctx, controls)["value"]

    def parts(self, ctx: Context, controls: NDArray) -> dict[str, NDArray]:
        """Each component's values (C,) by its name, and their sum as ``value``."""
        batch = Batch(ctx, controls)
        out: dict[str, NDArray] = {}
        value = None
        for term in self.terms:
            v = out[term.name] = term(ctx, batch)
            value = v if value is None else value + v
        out["value"] = value
        return out

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)


# --- extra terms, by name ----------------------------------------------------------------------
#: name -> factory(ctx, others) building the term for one decision
_EXTRA: dict[str, Callable[[Context, list[View]], Cost]] = {}


def register_cost(name: str, factory: Callable[[Context, list[View]], Cost],
                  replace: bool = False) -> None:
    """Make the cost term ``name`` available to planners built with ``extra_costs``:
    ``factory(ctx, others)`` builds it for one decision (``others``: the teammates' views)."""
    if name in _EXTRA and not replace:
        raise ValueError(f"cost term {name!r} is registered already")
    _EXTRA[name] = factory


def cost_names() -> tuple[str, ...]:
    """The registered extra cost terms."""
    return tuple(_EXTRA)


@dataclass(frozen=True)
class Composition:
    """Which components a planner's objectives hold (from the scenario): the value beyond
    the horizon and the outside penalty by their parameters, extra terms by name."""

    outside_cost: float = 0.0
    extra: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        unknown = [n for n in self.extra if n not in _EXTRA]
        if unknown:
            raise ValueError(f"extra_costs {unknown!r}: registered cost terms are "
                             f"{cost_names()!r}")


def compose(ctx: Context, coupling: str, others: list[View],
            team_draws: Draws | None = None,
            expected: tuple[list[View], tuple[float, ...]] | None = None) -> Objective:
    """The objective of one decision: :class:`JointCoupling` (``joint`` with teammates) or
    :class:`Individual` plus :class:`BoundCoupling` (``bound`` with teammates); then, where
    the value beyond the horizon is on (its weight kappa > 0), :class:`ReachBeyondHorizon`
    and :class:`OutsidePenalty`; then the planner's extra terms. ``expected``: the teammates'
    distributions over sequences (Dec-MCTS intents) as views with their probabilities; the
    bound coupling is then their expectation (``others`` keep the most probable ones, for
    the joint coupling and the claims beyond the horizon)."""
    p = ctx.planner
    check_coupling(coupling)
    terms: list[Cost] = []
    if coupling == "joint" and others:
        terms.append(JointCoupling(others, team_draws))
    else:
        terms.append(Individual())
        if coupling == "bound" and others:
            weights = coupling_weights(p.steps, p.params.coupling_extension)
            terms.append(BoundCoupling(others, weights) if expected is None
                         else BoundCoupling(expected[0], weights, shares=expected[1]))
    kappa = p.terminal_weight(ctx.prior)
    if kappa > 0:
        terms.append(ReachBeyondHorizon(kappa, p.claims(ctx.prior, others)))
        if p.composition.outside_cost > 0:
            terms.append(OutsidePenalty(p.composition.outside_cost))
    terms += [_EXTRA[name](ctx, others) for name in p.composition.extra]
    return Objective(tuple(terms))
