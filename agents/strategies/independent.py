"""Independent agents: each optimises its own cost J_q (Eq. 11); estimates are still fused."""

from __future__ import annotations

from agents.strategies.base import CooperationStrategy
from comms.messages import Plan


class Independent(CooperationStrategy):
    """One round; nobody plans against anybody; no plans are sent."""

    name = "independent"
    shares_plans = False

    def __init__(self, coupling: str = "individual", max_rounds: int = 1,
                 change_tol: float = 1e-3) -> None:
        super().__init__("individual", 1, change_tol)

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        return rnd == 0

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        return []

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return True


class Pursuit(Independent):
    """Baseline: every agent flies the paper's seed alone, proportional heading-rate control
    toward the most likely cell (no optimisation of the expected entropy)."""

    name = "pursuit"
    optimise = False

    def policy(self, core):
        """The proportional seed toward the most likely cell (T,)."""
        return core.planner.proportional_seed(core.pose, core.filter.belief)
