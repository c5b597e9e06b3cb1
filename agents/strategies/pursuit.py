"""Pursuit, a baseline: every agent flies the paper's seed alone, proportional heading-rate
control toward the most likely cell (Eq. 24), with no optimisation of the expected entropy."""

from __future__ import annotations

from numpy.typing import NDArray

from agents.strategies.base import Baseline

__all__ = ["Pursuit"]


class Pursuit(Baseline):
    """Fly toward the most likely cell of the agent's belief."""

    name = "pursuit"

    def policy(self, view) -> NDArray:
        """The proportional seed toward the most likely cell (T,) [rad/s]."""
        return view.planner.proportional_seed(view.pose, view.belief)
