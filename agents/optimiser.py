"""Optimisers: components that take a decision's objective and its budget and find the plan.

An optimiser is given a :class:`agents.decision.DecisionContext` (its candidate set, its
budget in evaluations) and an objective (values (C,) [nats] of candidate controls (C, T),
:class:`agents.costs.Objective`), and yields after every evaluated batch, so that the same
search can run ahead of time a batch at a time (work done while waiting for teammates) and
be completed later; :meth:`Optimiser.minimise` runs it to the end. Another optimiser (a tree
search) plugs in beside :class:`CoordinateSearch` without touching the costs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["CoordinateSearch", "Optimiser", "SearchStep", "first_best", "tie"]

Value = Callable[[NDArray], NDArray]


class Candidates(Protocol):
    """What an optimiser uses of a decision (:class:`agents.decision.DecisionContext`):
    its candidate set (C, T) [rad/s], the search's starting batch."""

    cands: NDArray


class SearchStep(NamedTuple):
    """The state of a search after one evaluated batch."""

    best: NDArray          # (T,) the best controls so far [rad/s]
    value: float           # its objective [nats]
    index: int | None      # its index in this batch (None: the batch did not improve)
    batch: NDArray         # (B, T) the batch just evaluated
    used: int              # evaluations spent so far


class Optimiser(Protocol):
    """Searches a decision's controls for the objective's minimum."""

    def search(self, ctx: Candidates, value: Value, refine: bool) -> Iterator[SearchStep]:
        """One :class:`SearchStep` per evaluated batch, the best so far last."""
        ...


def tie(value: float) -> float:
    """Cost differences below this are round-off, not information [nats]."""
    return 1e-9 * max(1.0, abs(value))


def first_best(values: NDArray) -> int:
    """Index of the first value within round-off of the minimum (stable tie-break)."""
    low = float(np.min(values))
    return int(np.flatnonzero(values <= low + tie(low))[0])


def minimise(optimiser: Optimiser, ctx: Candidates, value: Value,
             refine: bool = True) -> SearchStep:
    """Run ``optimiser``'s search to its end; the last step holds the decision."""
    *_, last = optimiser.search(ctx, value, refine)
    return last


@dataclass(frozen=True)
class CoordinateSearch:
    """The paper's optimiser, globalised: the context's candidate set in one batch (the
    seed first: it wins ties), then coordinate refinement of the best, each turn rate
    ±delta within ``±umax`` [rad/s], delta halving when no move helps, until ``budget``
    evaluations are spent or delta falls below ``1e-3 umax``."""

    budget: int
    umax: float

    def search(self, ctx: Candidates, value: Value, refine: bool) -> Iterator[SearchStep]:
        budget, umax = self.budget, self.umax
        cands = ctx.cands
        values = value(cands)
        used = len(cands)
        i = first_best(values)
        best, best_v = cands[i].copy(), float(values[i])
        yield SearchStep(best, best_v, i, cands, used)
        delta = 0.5 * umax
        steps = cands.shape[1]
        while refine and used + 2 <= budget and delta > 1e-3 * umax:
            moves = []
            for t in range(steps):
                for sgn in (-1.0, 1.0):
                    c = best.copy()
                    c[t] = np.clip(c[t] + sgn * delta, -umax, umax)
                    if c[t] != best[t]:
                        moves.append(c)
            moves = moves[:budget - used]
            if not moves:
                break
            moves = np.array(moves)
            vals = value(moves)
            used += len(moves)
            j = first_best(vals)
            if vals[j] < best_v - tie(best_v):
                best, best_v = moves[j].copy(), float(vals[j])
                yield SearchStep(best, best_v, j, moves, used)
            else:
                delta *= 0.5
                yield SearchStep(best, best_v, None, moves, used)
