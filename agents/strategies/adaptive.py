"""Adaptive cooperation (the paper's outlook): coordinate with a teammate only while the two
can be coupled at all.

Agents plan in index order as in greedy sequential cooperation, but agent j sends its plan
to a later agent i only when the bound on their coupling over the horizon exceeds
``planner.coordination_threshold``; otherwise i plans as if j were not there, and j's plan
costs no bytes. The bound is the most informative one (Eq. 21-23) with i taken as the
perfect sensor on *everything it could see* over the horizon: the square around i's freshest
known position that holds every footprint i can reach by then. A perfect sensor on a larger
region is more informative (its report on the smaller region is a function of its report on
the larger), so this bounds the coupling whatever i plans; below the threshold, ignoring it
costs the pair at most the threshold (for two agents the loss of ignoring the coupling
cannot exceed the coupling). :meth:`agents.core.AgentCore.coordination_set` computes it.

Which plans go where must be known to the receiver before the round (so that it waits for
exactly the plans sent to it): agent j decides the recipients of its step k + 1 plans when it
observes at step k and announces them in its step-k Likelihood (``coordinate``).
"""

from __future__ import annotations

from agents.strategies.greedy import GreedySequential
from comms.messages import Plan


class AdaptiveCooperation(GreedySequential):
    """Greedy order; plans go only to the later agents the sender is coupled with."""

    name = "adaptive"
    adaptive = True

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        # only this step's plans: an old plan from a teammate that has since stopped
        # coordinating is not a prediction of what it will do
        return [plans[a] for a in sorted(plans) if a < agent and plans[a].step == step]
