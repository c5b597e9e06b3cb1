"""Cooperation strategies: who plans when, against which plans, and what each agent tells
its teammates. One strategy is one module here, registered in :mod:`.registry`; the contract
is :class:`.base.CooperationStrategy`. The classes load on first use."""

from __future__ import annotations

import importlib

from agents.strategies.registry import make_strategy, register, strategy_names

__all__ = ["AdaptiveCooperation", "Baseline", "CooperationStrategy", "FullCooperation",
           "GreedySequential", "Independent", "Lawnmower", "Pursuit", "RandomPartitions", "Solo",
           "make_strategy", "register", "run_rounds", "strategy_names"]

_WHERE = {"AdaptiveCooperation": "adaptive", "Baseline": "base", "CooperationStrategy": "base",
          "FullCooperation": "full", "GreedySequential": "greedy",
          "Independent": "independent", "Lawnmower": "lawnmower", "Pursuit": "pursuit",
          "Solo": "base", "RandomPartitions": "rsp"}


def __getattr__(name: str):
    if name == "run_rounds":
        return importlib.import_module("agents.rounds").run_rounds
    if name in _WHERE:
        return getattr(importlib.import_module(f"agents.strategies.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'agents.strategies' has no attribute {name!r}")
