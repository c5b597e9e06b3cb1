"""Randomized sequential partitions (RSP): a constant number of plan rounds, whatever M.

Each step every agent is drawn into one of ``planner.partitions`` partitions (n_d), uniformly
and independently, from a generator of the run's seed and the step alone, so every agent draws
the same partitions without a message. Partition p plans in round p against the plans its
neighbours in partitions before it sent it; the agents of one partition plan in parallel,
whether they interact or not, so a step takes at most n_d rounds (an empty partition takes
none). This is the literature's
constant-rounds baseline for greedy sequential planning (Corah and Michael's randomized
sequential partitions); here, as for greedy (:mod:`agents.strategies.greedy`, whose schedule,
announcements and recipients it shares), an agent plans against its neighbours' plans only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.strategies.greedy import Scheduled
from agents.view import AgentView

__all__ = ["RandomPartitions", "partitions"]

_TAG = 0x525350          # "RSP": this strategy's stream of the run's seed


def partitions(seed: int, step: int, n_agents: int, n_parts: int) -> NDArray[np.int64]:
    """The partition (M,) of every agent at ``step``, in 0 .. n_parts - 1: a function of the
    run's seed and the step only."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG, step]))
    return rng.integers(0, n_parts, size=n_agents)


class RandomPartitions(Scheduled):
    """RSP: round p holds the agents drawn into partition p this step (module docstring)."""

    name = "rsp"

    def __init__(self, coupling: str = "bound", max_rounds: int = 4,
                 change_tol: float = 1e-3) -> None:
        super().__init__(coupling, max_rounds, change_tol)
        self.n_parts: int | None = None           # planner.partitions, from the scenario

    def _parts(self, view: AgentView) -> int:
        if self.n_parts is None:
            self.n_parts = view.scenario.planner.partitions
        return self.n_parts

    def begin_step(self, view: AgentView) -> dict:
        self._parts(view)
        return super().begin_step(view)

    def team_schedule(self, view: AgentView, step: int):
        self._parts(view)
        return super().team_schedule(view, step)

    def assign(self, adj: NDArray, step: int, seed: int) -> NDArray[np.int64]:
        # the partitions in sequence, an empty one taking no round
        parts = partitions(seed, step, adj.shape[0], self.n_parts or 1)
        return np.unique(parts, return_inverse=True)[1].astype(np.int64)

    def round_cap(self, n_agents: int) -> int:
        return self.n_parts or 1
