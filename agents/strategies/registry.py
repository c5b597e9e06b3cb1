"""Building cooperation strategies by name, on top of the one list of them.

The list itself (the couplings, each strategy's name, the couplings it accepts and where
its class is) is :mod:`world.catalogue`: pure data that scenario validation
(``team.strategy``, ``team.coupling``), the command line's choices and :func:`make_strategy`
all read, so a strategy exists everywhere once it is registered there. An entry names the
class by its import path and is imported only when a strategy is built: validating a
scenario or printing ``--help`` loads no strategy code.

To add a strategy: write ``agents/strategies/<name>.py`` with a subclass of
:class:`agents.strategies.base.CooperationStrategy` and add one ``register`` line at the end
of the list in ``world/catalogue.py`` (the couplings it accepts, its default first). A
strategy registered at run time with :func:`register`, from a notebook, runs in that
process (``run_team``); processes launched by ``searchtrack run`` know the catalogue's lines
only.
"""

from __future__ import annotations

import importlib

from world import catalogue
from world.catalogue import COUPLINGS, StrategyEntry, coupling_for, entry, strategy_names

__all__ = ["COUPLINGS", "StrategyEntry", "coupling_for", "entry", "make_strategy", "register",
           "strategy_class", "strategy_names"]

_CLASSES: dict[str, type] = {}              # name -> class, once imported (or registered)


def register(name: str, target: str | type, couplings: tuple[str, ...], summary: str = "",
             replace: bool = False) -> StrategyEntry:
    """Register strategy ``name`` in the catalogue (:func:`world.catalogue.register`):
    ``target`` is its class or ``"module:Class"``; ``couplings`` the ones it accepts, its
    default first."""
    cls = target if isinstance(target, type) else None
    if cls is not None:
        target = f"{cls.__module__}:{cls.__qualname__}"
    e = catalogue.register(name, target, couplings, summary, replace=replace)
    if cls is not None:
        _CLASSES[name] = cls
    else:
        _CLASSES.pop(name, None)            # a replaced entry's class is imported anew
    return e


def strategy_class(name: str) -> type:
    """The class of strategy ``name`` (imported on first use)."""
    cls = _CLASSES.get(name)
    if cls is None:
        module, _, attr = entry(name).target.partition(":")
        cls = _CLASSES[name] = getattr(importlib.import_module(module), attr)
    return cls


def make_strategy(name: str, coupling: str | None = None, max_rounds: int = 4,
                  change_tol: float = 1e-3):
    """Build strategy ``name`` with ``coupling`` (None: its default), the round limit and the
    tolerance under which a plan has not moved [rad/s]; ValueError for an unknown name or a
    coupling it does not accept."""
    return strategy_class(name)(coupling=coupling_for(name, coupling), max_rounds=max_rounds,
                                change_tol=change_tol)
