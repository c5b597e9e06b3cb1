"""``searchtrack bench relay``: how far the agents' beliefs differ under a communication
range, with likelihood relaying off and on (analysis/divergence.py: the largest pairwise KL
divergence D_k of the fused beliefs at every step), in one process."""

from __future__ import annotations

from analysis.divergence import format_relay_table, relay_comparison
from world.scenario import Scenario, with_overrides

__all__ = ["bench_relay", "format_relay_table"]


def bench_relay(agents: int = 8, size: float = 2800.0, cell: float = 10.0,
                comm_range: float = 800.0, steps: int = 120, seed: int = 0,
                formation: str = "grid") -> dict:
    """The comparison for ``agents`` UAVs on a ``size`` x ``size`` m area at ``cell`` m cells,
    ``comm_range`` [m], the ``formation`` start, ``steps`` steps of seed ``seed``; the rest of
    the scenario is the default."""
    sc = with_overrides(Scenario(), {
        "team.agents": agents, "grid.width": size, "grid.height": size, "grid.cell": cell,
        "comms.comm_range": comm_range, "team.formation": formation, "run.steps": steps,
        "seed": seed})
    result = relay_comparison(sc)
    for name in ("off", "on"):      # the per-step figures too, for plotting
        for key in ("max_kl", "pair_kl", "team_kl"):
            result[name][key] = [round(d, 6) for d in result[name][key]]
    return result
