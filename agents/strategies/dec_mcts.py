"""Dec-MCTS (Best, Cliff, Patten, Mettu and Fitch, IJRR 2019): each agent grows its own
tree and tells its teammates a probability distribution over its best few sequences.

Each step holds ``planner.max_rounds`` communication rounds, every agent planning in every one
(docs/EQUATIONS.md, "Dec-MCTS"). In round r an agent

1. grows its tree (:class:`agents.mcts.MCTS`, ``planner.budget / planner.max_rounds``
   evaluations) against the teammates' distributions it holds: those of round r - 1 (round 0:
   those of the step before, shifted). With the bound coupling its objective is the
   expectation of the pairwise bound over each teammate's distribution, which is exact (the
   bound is a sum over pairs) rather than sampled as in the paper; with the joint coupling it
   plans against each teammate's most probable sequence;
2. takes the ``planner.dec_top_k`` best sequences of the tree, ``X^``, with their costs
   ``f(x)`` [nats] under that objective, and updates its distribution ``q`` over them by
   ``planner.dec_updates`` steps of the paper's descent on the free energy (Eq. D3,
   :func:`update_distribution`), at temperature ``beta_r = planner.dec_beta / 2^r``;
3. sends an :class:`comms.messages.Intent` (the K sequences of probability at least
   :data:`MIN_PROB`, renormalised, their footprints and ``q``) and flies, once the rounds are
   over, the most probable sequence's first turn rate.

With one round and K = 1 every agent best-responds to the others' plans of the step before,
which is what full cooperation with one round does (both plan simultaneously): that is the
sequential scheme Dec-MCTS reduces to here, and the tests check it byte for byte. It is not
greedy sequential planning, in which an agent sees the plans made before it in the same step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.strategies.full import FullCooperation
from agents.view import AgentView
from comms.messages import Intent, Plan

__all__ = ["MIN_PROB", "DecMCTS", "update_distribution"]

#: sequences less probable than this are not sent (renormalised without them): they would
#: move a teammate's expected coupling by less than 0.1 % of one pair's bound, and cost a
#: teammate a bound evaluation each, and bytes
MIN_PROB = 1e-3


def update_distribution(q: NDArray, costs: NDArray, beta: float, alpha: float,
                        updates: int) -> NDArray[np.float64]:
    """``updates`` steps of Dec-MCTS's distribution update (Best et al. 2019, Alg. 3; Eq. D3):

        q(x) <- q(x) - alpha q(x) [ (f(x) - E_q[f]) / beta + H(q) + ln q(x) ]

    for a cost ``f`` (K,) [nats] to minimise (the paper's reward with its sign turned) and
    temperature ``beta`` [nats]; its fixed point is the Boltzmann distribution
    ``q ∝ exp(-f / beta)``. ``q`` (K,) sums to 1; each step is clipped at 1e-12 and
    renormalised."""
    q = np.asarray(q, dtype=float).copy()
    f = np.asarray(costs, dtype=float)
    for _ in range(updates):
        mean = float(q @ f)
        entropy = -float(q @ np.log(q))
        q = q - alpha * q * ((f - mean) / beta + entropy + np.log(q))
        q = np.maximum(q, 1e-12)
        q /= q.sum()
    return q


class DecMCTS(FullCooperation):
    """Dec-MCTS: a fixed number of rounds, every agent in each, intents sent (module
    docstring)."""

    name = "dec_mcts"

    def __init__(self, coupling: str = "bound", max_rounds: int = 4,
                 change_tol: float = 1e-3) -> None:
        super().__init__(coupling, max_rounds, change_tol)
        self._q: dict[bytes, float] = {}      # this step's distribution, by sequence
        self._q_step = -1
        self._last: tuple[float, ...] = ()

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return rnd >= self.max_rounds - 1          # a fixed number of rounds

    def plans_ahead(self, view: AgentView) -> bool:
        return False

    def outgoing(self, view: AgentView, plan: Plan, context) -> Plan:
        """The Intent of this round: the distribution over the tree's best sequences after
        this round's update, its most probable sequence as the plan."""
        tree = None if context is None else context.tree
        p = view.scenario.planner
        top = [] if tree is None else tree.top(p.dec_top_k)
        if not top:        # no tree search (flying back into the area), or no finite cost
            return plan
        seqs = [np.asarray(c, dtype=float) for c, _ in top]
        costs = np.array([v for _, v in top])
        if self._q_step != view.step:
            self._q, self._q_step = {}, view.step
        k = len(seqs)
        q0 = np.array([self._q.get(c.tobytes(), 1.0 / k) for c in seqs])
        q = update_distribution(q0 / q0.sum(), costs, p.dec_beta * 0.5 ** plan.round,
                                p.dec_alpha, p.dec_updates)
        self._q = {c.tobytes(): float(v) for c, v in zip(seqs, q, strict=True)}
        order = np.argsort(-q, kind="stable")       # the most probable first (ties: cheaper)
        order = order[(q[order] >= MIN_PROB) | (np.arange(k) == 0)]
        seqs = [seqs[i] for i in order]
        probs = q[order] / q[order].sum()
        k = len(seqs)
        track = view.planner.track(view.pose, np.array(seqs))
        main = seqs[0]
        self._last = tuple(round(float(v), 6) for v in probs)
        return Intent(step=plan.step, agent=plan.agent, round=plan.round, controls=main,
                      poses=track.poses[0], corners=track.corners[0],
                      individual_cost=float(context.individual(main[None])[0].sum()),
                      sensor=plan.sensor,
                      moved=self.moved(view.previous if view.replanning else None, main),
                      alternatives=np.array(seqs[1:]).reshape(k - 1, len(main)),
                      alt_poses=np.ascontiguousarray(track.poses[1:]),
                      alt_corners=np.ascontiguousarray(track.corners[1:]),
                      probs=probs)

    def record(self, view: AgentView) -> dict:
        out = {"intent_probs": list(self._last)}
        self._last = ()
        return out

