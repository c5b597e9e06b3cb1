"""The one list of cooperation strategies and couplings.

Scenario validation (``team.strategy``, ``team.coupling``), the command line's choices and
:func:`make_strategy` all read this registry, so a strategy exists everywhere once it is
registered here. An entry names the class by its import path and is imported only when a
strategy is built: validating a scenario or printing ``--help`` loads no strategy code.

To add a strategy: write ``agents/strategies/<name>.py`` with a subclass of
:class:`agents.strategies.base.CooperationStrategy` and add one :func:`register` line below
(the couplings it accepts, its default first). A strategy registered at run time, from a
notebook, runs in that process (``run_team``); processes launched by ``searchtrack run``
know the lines below only.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["COUPLINGS", "StrategyEntry", "coupling_for", "entry", "make_strategy", "register",
           "strategy_class", "strategy_names"]

#: How an agent accounts for its teammates in its cost (Eq. 5-9): not at all (``individual``,
#: J_q only), by the footprint bound on the coupling (``bound``, Eq. 21-23), or by the team's
#: expected entropy with every sensor simulated (``joint``, Eq. 3).
COUPLINGS: tuple[str, ...] = ("individual", "bound", "joint")


@dataclass(frozen=True)
class StrategyEntry:
    """A registered strategy: its name, where its class is, the couplings it accepts (its
    default first) and a line for ``--help``."""

    name: str
    target: str                    # "module:Class"
    couplings: tuple[str, ...]
    summary: str

    @property
    def default_coupling(self) -> str:
        return self.couplings[0]


_REGISTRY: dict[str, StrategyEntry] = {}
_CLASSES: dict[str, type] = {}              # name -> class, once imported (or registered)


def register(name: str, target: str | type, couplings: tuple[str, ...], summary: str = "",
             replace: bool = False) -> StrategyEntry:
    """Register strategy ``name``: ``target`` is its class or ``"module:Class"``;
    ``couplings`` the ones it accepts, its default first."""
    if not couplings or any(c not in COUPLINGS for c in couplings):
        raise ValueError(f"strategy {name!r}: couplings {couplings!r} must be a non-empty "
                         f"selection of {COUPLINGS}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"strategy {name!r} is registered already ({_REGISTRY[name].target})")
    if isinstance(target, type):
        _CLASSES[name] = target
        target = f"{target.__module__}:{target.__qualname__}"
    _REGISTRY[name] = e = StrategyEntry(name, target, tuple(couplings), summary)
    return e


register("independent", "agents.strategies.independent:Independent", ("individual",),
         "each agent optimises its own cost alone; estimates are still fused")
register("greedy", "agents.strategies.greedy:GreedySequential", ("bound", "joint"),
         "agents plan in index order, each against its predecessors' plans")
register("full", "agents.strategies.full:FullCooperation", ("bound", "joint"),
         "rounds in which every agent re-plans against the others' latest plans")
register("adaptive", "agents.strategies.adaptive:AdaptiveCooperation", ("bound", "joint"),
         "greedy order, plans sent only to the teammates the sender can be coupled with")
register("pursuit", "agents.strategies.pursuit:Pursuit", ("individual",),
         "baseline: fly toward the most likely cell, no optimisation")
register("lawnmower", "agents.strategies.lawnmower:Lawnmower", ("individual",),
         "baseline: sweep the agent's own strip of the area")


def strategy_names() -> tuple[str, ...]:
    """The registered strategies' names, in registration order."""
    return tuple(_REGISTRY)


def entry(name: str) -> StrategyEntry:
    """The entry of strategy ``name``; ValueError naming the registered ones."""
    e = _REGISTRY.get(name)
    if e is None:
        raise ValueError(f"strategy must be one of {', '.join(map(repr, _REGISTRY))}, "
                         f"got {name!r}")
    return e


def coupling_for(strategy: str, coupling: str | None) -> str:
    """The coupling a run of ``strategy`` uses: ``coupling`` if the strategy accepts it, its
    default if ``coupling`` is None; ValueError naming both otherwise (e.g. ``independent``
    with ``bound``: its agents plan against nobody, so a coupling means nothing)."""
    e = entry(strategy)
    if coupling is None:
        return e.default_coupling
    if coupling not in e.couplings:
        raise ValueError(f"team.coupling = {coupling!r} means nothing with team.strategy = "
                         f"{strategy!r}: it accepts {', '.join(map(repr, e.couplings))} "
                         f"(leave team.coupling out for {e.default_coupling!r})")
    return coupling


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
