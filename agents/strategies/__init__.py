"""Cooperation strategies: who plans when, and which teammates' plans each one may use."""

from agents.strategies.adaptive import AdaptiveCooperation
from agents.strategies.base import CooperationStrategy, make_strategy
from agents.strategies.full import FullCooperation
from agents.strategies.greedy import GreedySequential
from agents.strategies.independent import Independent, Pursuit
from agents.strategies.lawnmower import Lawnmower

__all__ = ["AdaptiveCooperation", "CooperationStrategy", "FullCooperation", "GreedySequential",
           "Independent", "Lawnmower", "Pursuit", "make_strategy"]
