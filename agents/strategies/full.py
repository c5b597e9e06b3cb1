"""Full cooperation: rounds in which every agent re-optimises given the others' latest plans,
until no plan moves by more than the tolerance or the round limit is reached."""

from __future__ import annotations

from agents.strategies.base import CooperationStrategy
from comms.messages import Plan


class FullCooperation(CooperationStrategy):
    """Round 0: plan against the others' plans of the previous step (shifted); round r > 0:
    against their round r - 1 plans of this step (simultaneous, Jacobi-style)."""

    name = "full"

    def round_cap(self, n_agents: int) -> int:
        return self.max_rounds

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        return True

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        out = []
        for a in sorted(plans):
            if a == agent:
                continue
            p = plans[a]
            if rnd == 0 and p.step < step:
                out.append(p)
            elif rnd > 0 and (p.step < step or (p.step == step and p.round < rnd)):
                out.append(p)
        return out

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return (rnd > 0 and not changed) or rnd >= self.max_rounds - 1
