"""The names a scenario chooses from: the sensor kinds, the couplings and the cooperation
strategies.

Pure data, standard library only, so that the scenario (``team.strategy``,
``team.coupling``) can be validated without importing any agent code. The strategy table
names each class by its import path; :mod:`agents.strategies.registry` builds strategies on
top of it (:func:`~agents.strategies.registry.make_strategy`) and adds strategies registered
at run time, by class, to this same table, so a scenario made afterwards accepts them.

To add a strategy to the repository: write ``agents/strategies/<name>.py`` (a subclass of
:class:`agents.strategies.base.CooperationStrategy`) and add one :func:`register` line at the
end of the list below (the couplings it accepts, its default first).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["COUPLINGS", "SENSOR_KINDS", "StrategyEntry", "coupling_for", "entry", "register",
           "strategy_names"]

#: The sensor kinds: the name a scenario (``sensor.kind``, ``[[team.members]] kind``) and the
#: wire (``SensorSpec.kind``) use -> the integer code the compiled kernels dispatch on. One
#: class of :mod:`world.sensors` carries each (its ``kind`` and ``code``).
SENSOR_KINDS: dict[str, int] = {"bearing": 0, "range": 1}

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


_STRATEGIES: dict[str, StrategyEntry] = {}


def register(name: str, target: str, couplings: tuple[str, ...], summary: str = "",
             replace: bool = False) -> StrategyEntry:
    """Register strategy ``name``, its class at ``target`` (``"module:Class"``), accepting
    ``couplings`` (its default first); ValueError for a coupling that is not one of
    :data:`COUPLINGS`, or a name registered already unless ``replace``."""
    if not couplings or any(c not in COUPLINGS for c in couplings):
        raise ValueError(f"strategy {name!r}: couplings {couplings!r} must be a non-empty "
                         f"selection of {COUPLINGS}")
    if name in _STRATEGIES and not replace:
        raise ValueError(f"strategy {name!r} is registered already "
                         f"({_STRATEGIES[name].target})")
    _STRATEGIES[name] = e = StrategyEntry(name, target, tuple(couplings), summary)
    return e


def strategy_names() -> tuple[str, ...]:
    """The registered strategies' names, in registration order."""
    return tuple(_STRATEGIES)


def entry(name: str) -> StrategyEntry:
    """The entry of strategy ``name``; ValueError naming the registered ones."""
    e = _STRATEGIES.get(name)
    if e is None:
        raise ValueError(f"strategy must be one of {', '.join(map(repr, _STRATEGIES))}, "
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


register("independent", "agents.strategies.independent:Independent", ("individual",),
         "each agent optimises its own cost alone; estimates are still fused")
register("greedy", "agents.strategies.greedy:GreedySequential", ("bound", "joint"),
         "agents plan in rounds of the interaction graph's colours, each against its "
         "neighbours' plans of earlier rounds")
register("full", "agents.strategies.full:FullCooperation", ("bound", "joint"),
         "rounds in which every agent re-plans against the others' latest plans")
register("adaptive", "agents.strategies.adaptive:AdaptiveCooperation", ("bound", "joint"),
         "greedy order, plans sent only to the teammates the sender can be coupled with")
register("pursuit", "agents.strategies.pursuit:Pursuit", ("individual",),
         "baseline: fly toward the most likely cell, no optimisation")
register("lawnmower", "agents.strategies.lawnmower:Lawnmower", ("individual",),
         "baseline: sweep the agent's own strip of the area")
register("rsp", "agents.strategies.rsp:RandomPartitions", ("bound", "joint"),
         "randomized sequential partitions: agents drawn into planner.partitions groups "
         "each step, the groups plan in turn against their neighbours' plans")
register("dec_mcts", "agents.strategies.dec_mcts:DecMCTS", ("bound", "joint"),
         "Dec-MCTS: every agent grows its own tree (the MCTS optimiser) over planner.max_rounds "
         "rounds a step and sends the others a distribution over its best planner.dec_top_k "
         "sequences, scoring its own against theirs")
