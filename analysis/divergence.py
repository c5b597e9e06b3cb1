"""How far the agents' beliefs differ across the team, step by step (issue 22: relayed
likelihoods under a communication range).

Every agent fuses the likelihoods that reach it; under ``comms.comm_range`` a far teammate's
never do unless they are relayed (``comms.relay``), and the agents' beliefs drift apart. The
measure: at each step k, the largest Kullback-Leibler divergence between two agents' fused
beliefs P_a = P(x_k | what a has fused by k) over all ordered pairs,

    D_k = max_{a != b} KL(P_a || P_b),   KL(P || Q) = sum_c P(c) log(P(c) / Q(c))   [nats],

on the grid's cells c, each belief first mixed with the uniform distribution,
``(1 - eps) P + eps / n`` (eps = 1e-6, n cells), so that a cell one agent has ruled out
(a detection elsewhere makes its likelihood 0) gives a large finite divergence, at most
``log(n / eps)``, instead of an infinite one. D_k = 0 exactly when every agent holds the
same belief. :func:`max_pairwise_kl` is the measure; :func:`belief_divergence` re-runs a
scenario in one process and takes it at every step (``run_team``'s ``belief_observer``);
:func:`relay_comparison` does so with relaying off and on.

The pairwise divergence can grow when an agent learns more: two agents sharing nothing stay
near the prior and near each other, while a cluster that shares its likelihoods sharpens
away from an isolated teammate. So the same run also measures each agent against the *team
belief* P_T, the belief of one filter fusing every likelihood any agent sent, each in its own
step (what every agent would hold over ideal links): at each step the mean over the agents
of KL(P_T || P_a), what an agent's belief misses of what the team knows (0 when it has fused
all of it).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from agents.filter import GridFilter, filter_motion
from agents.fusion import MessageMeasurements
from agents.grid import Grid
from analysis.launch.run import run_team
from comms.messages import Likelihood
from world.scenario import ConfigError, Scenario, with_overrides
from world.target import initial_belief

__all__ = ["EPS", "DivergenceObserver", "belief_divergence", "format_relay_table",
           "max_pairwise_kl", "pairwise_kl", "relay_comparison"]

EPS = 1e-6   # the uniform share mixed into each belief (module docstring)


def pairwise_kl(beliefs: Sequence[NDArray], eps: float = EPS) -> NDArray:
    """(M, M) KL(P_a || P_b) [nats] of M beliefs (ny, nx) on one grid, each mixed with eps
    of the uniform distribution (module docstring); 0 on the diagonal."""
    p = np.stack([np.asarray(b, dtype=float).ravel() for b in beliefs])   # (M, n)
    p = p / p.sum(axis=1, keepdims=True)
    n = p.shape[1]
    q = (1.0 - eps) * p + eps / n
    logq = np.log(q)
    # KL(a || b) = sum q_a log q_a - sum q_a log q_b: the cross terms as one product
    cross = q @ logq.T                                            # (M, M)
    kl = np.maximum(np.diag(cross)[:, None] - cross, 0.0)         # (>= 0 up to round-off)
    np.fill_diagonal(kl, 0.0)
    return kl


def max_pairwise_kl(beliefs: Sequence[NDArray], eps: float = EPS) -> float:
    """D = max over ordered pairs a != b of KL(P_a || P_b) [nats] (:func:`pairwise_kl`); 0
    for fewer than two beliefs."""
    return float(pairwise_kl(beliefs, eps).max()) if len(beliefs) >= 2 else 0.0


def _measures(beliefs: Sequence[NDArray]) -> tuple[float, float]:
    """(the largest, the mean) KL over the ordered pairs of distinct agents."""
    if len(beliefs) < 2:
        return 0.0, 0.0
    kl = pairwise_kl(beliefs)
    m = len(beliefs)
    return float(kl.max()), float(kl.sum() / (m * (m - 1)))


class DivergenceObserver:
    """A ``belief_observer(agent, step, posterior)`` for ``run_team`` (and, as
    :meth:`message`, its ``message_observer``): keeps each step's beliefs until the whole
    team's are in, then only D_k, the mean over the pairs and the mean KL from the team
    belief (module docstring; thread-safe: every agent's thread calls it). Without
    ``scenario`` there is no team belief."""

    def __init__(self, agents: int, scenario: Scenario | None = None) -> None:
        self.agents = agents
        self._lock = threading.Lock()
        self._beliefs: dict[int, dict[int, NDArray]] = {}
        self._liks: dict[int, dict[int, Likelihood]] = {}
        self.by_step: dict[int, tuple[float, float, float]] = {}
        self._team = None
        if scenario is not None:
            grid = Grid.from_params(scenario.grid)
            self._team = GridFilter(grid, filter_motion(scenario),
                                    initial_belief(scenario.target, grid.xs, grid.ys))
            self._measure = MessageMeasurements()
        self._next = 0             # the team belief's next step

    def __call__(self, agent: int, step: int, posterior: NDArray) -> None:
        with self._lock:
            self._beliefs.setdefault(step, {})[agent] = np.array(posterior, dtype=float)
            self._advance()

    def message(self, record: dict) -> None:
        """A team message a link admitted or dropped: every likelihood sent passes here."""
        msg = record.get("message")
        if isinstance(msg, Likelihood):
            with self._lock:
                self._liks.setdefault(msg.step, {})[msg.agent] = msg
                self._advance()

    def _advance(self) -> None:
        """Measure every step whose beliefs (and, with a team belief, likelihoods) are in."""
        while len(self._beliefs.get(self._next, ())) == self.agents:
            k = self._next
            liks = self._liks.get(k, {})
            if self._team is not None and len(liks) < self.agents:
                return
            held = self._beliefs.pop(k)
            beliefs = [held[a] for a in sorted(held)]
            team = math.nan
            if self._team is not None:
                self._team.fuse([self._measure(liks[a]) for a in sorted(liks)])
                p_t = self._team.belief
                team = float(np.mean([pairwise_kl([p_t, b])[0, 1] for b in beliefs]))
                self._team.predict()
                self._liks.pop(k)
            self.by_step[k] = (*_measures(beliefs), team)
            self._next += 1

    def finish(self) -> tuple[list[float], list[float], list[float]]:
        """(D_k, the mean pairwise KL, the mean KL from the team belief) for every step, in
        order (a step some agent was down in: the pairs of those up, no team belief)."""
        with self._lock:
            for step, held in self._beliefs.items():
                self.by_step[step] = (*_measures([held[a] for a in sorted(held)]), math.nan)
            self._beliefs.clear()
            steps = sorted(self.by_step)
            return tuple([self.by_step[k][i] for k in steps] for i in range(3))


def _mean_before(values: list[float], step: int | None) -> float:
    """The mean of ``values`` over the steps before ``step`` (None: all; NaN: none)."""
    kept = values[:step] if step else values
    return float(np.nanmean(kept)) if kept else math.nan


def belief_divergence(scenario: Scenario, wait_timeout: float = 600.0) -> dict:
    """Run ``scenario`` in one process and measure D_k at every step: ``{"max_kl": [D_0,
    ...] [nats], "pair_kl": [the mean over the pairs, per step], "team_kl": [the mean over
    the agents of KL(P_T || P_a), per step], "mean_team_kl", "final_team_kl",
    "mean_kl" (of D_k over the
    steps), "mean_kl_searching" and "mean_team_kl_searching" (over the steps before the
    first detection, or all),
    "first_detection_step", "mean_pair_kl", "final_kl", "peak_kl", "fused_share" (the share of the
    teammates' likelihoods an agent fused, in time or late), "late_fused", "too_old",
    "delivered_by_kind", "messages_sent", "bytes_sent", "wall_s"}``."""
    observer = DivergenceObserver(scenario.team.agents, scenario)
    lines: list[dict] = []
    summary = run_team(scenario, progress=lines.append, belief_observer=observer,
                       message_observer=observer.message, wait_timeout=wait_timeout,
                       plot=False)
    d, pairs, team = observer.finish()
    last = {a["agent"]: a for line in lines for a in line["agents"]}
    m, k = scenario.team.agents, len(lines)
    return {"max_kl": d, "pair_kl": pairs, "team_kl": team,
            "mean_kl": float(np.mean(d)) if d else math.nan,
            "mean_pair_kl": float(np.mean(pairs)) if pairs else math.nan,
            "mean_team_kl": float(np.nanmean(team)) if team else math.nan,
            "final_team_kl": team[-1] if team else math.nan,
            "final_kl": d[-1] if d else math.nan, "peak_kl": max(d, default=math.nan),
            # the teammates' likelihoods fused, of all M (M - 1) K there were
            "fused_share": (sum(len(a["fused"]) - 1 for line in lines for a in line["agents"])
                            + sum(a.get("late_fused", 0) for a in last.values()))
            / max(1, m * (m - 1) * k),
            "first_detection_step": summary["first_detection_step"],
            # a detection one agent fused and another not yet is worth up to log(n / eps):
            # the mean of D_k up to the first detection says how far the searching drifted
            "mean_kl_searching": _mean_before(d, summary["first_detection_step"]),
            "mean_team_kl_searching": _mean_before(team, summary["first_detection_step"]),
            "late_fused": sum(a.get("late_fused", 0) for a in last.values()),
            "too_old": sum(a.get("too_old", 0) for a in last.values()),
            "delivered_by_kind": summary["delivered_by_kind"],
            "messages_sent": summary["messages_sent"], "bytes_sent": summary["bytes_sent"],
            "wall_s": summary["wall_s"]}


def relay_comparison(scenario: Scenario, wait_timeout: float = 600.0) -> dict:
    """:func:`belief_divergence` of ``scenario`` (which must set ``comms.comm_range``) with
    ``comms.relay`` off and on: ``{"off": ..., "on": ..., "scenario": what was run}``."""
    if scenario.comms.comm_range <= 0:
        raise ConfigError(f"comms.comm_range = {scenario.comms.comm_range!r}: the comparison "
                          f"needs a communication range > 0 [m] (relaying needs one)")
    out = {"scenario": {"agents": scenario.team.agents, "width": scenario.grid.width,
                        "height": scenario.grid.height, "cell": scenario.grid.cell,
                        "comm_range": scenario.comms.comm_range,
                        "formation": scenario.team.formation, "steps": scenario.run.steps,
                        "seed": scenario.seed, "oosm_window": scenario.comms.oosm_window}}
    for name, relay in (("off", False), ("on", True)):
        out[name] = belief_divergence(with_overrides(scenario, {"comms.relay": relay}),
                                      wait_timeout)
    return out


def format_relay_table(result: dict) -> str:
    """The comparison as a text table: D_k's mean, peak and last value, what was fused late
    or too old, and the messages and bytes it took."""
    sc = result["scenario"]
    head = (f"{sc['agents']} UAVs, {sc['width']:g} m x {sc['height']:g} m at {sc['cell']:g} m "
            f"cells, comm_range {sc['comm_range']:g} m, formation {sc['formation']}, "
            f"{sc['steps']} steps, seed {sc['seed']}, oosm_window {sc['oosm_window']}")
    rows = [("relay", "mean D_k [nats]", "peak D_k", "final D_k", "first det.",
             "mean D_k before it", "mean pair KL", "mean KL(team || agent)", "before det.",
             "final",
             "teammates' lik. fused", "late fused", "too old", "likelihoods delivered",
             "messages sent", "kB sent", "wall [s]")]
    for name in ("off", "on"):
        r = result[name]
        det = r["first_detection_step"]
        rows.append((name, f"{r['mean_kl']:.3f}", f"{r['peak_kl']:.3f}", f"{r['final_kl']:.3f}",
                     "-" if det is None else str(det), f"{r['mean_kl_searching']:.3f}",
                     f"{r['mean_pair_kl']:.3f}", f"{r['mean_team_kl']:.3f}",
                     f"{r['mean_team_kl_searching']:.3f}",
                     f"{r['final_team_kl']:.3f}", f"{100 * r['fused_share']:.1f} %",
                     str(r["late_fused"]), str(r["too_old"]),
                     str(r["delivered_by_kind"].get("likelihood", 0)),
                     str(r["messages_sent"]), f"{r['bytes_sent'] / 1e3:.1f}",
                     f"{r['wall_s']:.1f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = [head] + ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
                      for row in rows]
    return "\n".join(lines)
