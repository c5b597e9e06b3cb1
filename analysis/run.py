"""Run a team: the world and M agents, over the in-memory transport (threads in this process)
or over Zenoh (one OS process each, :mod:`analysis.orchestrator`). One code path: the same
runtimes (:class:`world.runtime.WorldRuntime`, :class:`agents.runtime.AgentRuntime`) and the
same bytes on the wire, so equal seeds give byte-identical ``steps.jsonl`` on both.

A run directory holds ``config.toml`` (fully resolved scenario), ``steps.jsonl`` (one JSON
object per completed step, flushed as it completes), ``timings.jsonl`` (wall-clock
figures), ``summary.json`` and ``run.png``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.core import AgentCore
from agents.runtime import AgentRuntime
from agents.strategies import make_strategy
from comms.codec import new_run
from comms.links import LinkLimits
from comms.memory import MemoryNetwork
from world.core import RunSeeds, WorldCore, make_sensor, sensor_spec
from world.runtime import WorldRuntime
from world.scenario import Scenario, dump_scenario

__all__ = ["build_agent", "link_limits", "run_team", "summarize", "write_outputs"]


def link_limits(scenario: Scenario) -> LinkLimits:
    """The scenario's agent-to-agent link limits."""
    c = scenario.comms
    return LinkLimits(latency=c.latency, jitter=c.jitter, bandwidth=c.bandwidth, loss=c.loss,
                      comm_range=c.comm_range)


def build_agent(scenario: Scenario, agent: int, predictions: bool = True) -> AgentCore:
    """Agent ``agent``'s core, with its own random stream of the run."""
    p = scenario.planner
    strategy = make_strategy(scenario.team.strategy, scenario.team.coupling, p.max_rounds,
                             p.change_tol)
    seeds = RunSeeds(scenario.seed, scenario.team.agents)
    return AgentCore(agent, scenario, strategy, sensor_spec(scenario), make_sensor(scenario),
                     seeds.agent(agent), predictions=predictions and scenario.run.predictions)


def run_team(scenario: Scenario, out: str | Path | None = None,
             progress: Callable[[dict], None] | None = None, predictions: bool = True,
             wait_timeout: float = 120.0,
             belief_observer: Callable[[int, int, np.ndarray], None] | None = None,
             message_observer: Callable[[dict], None] | None = None,
             plot: bool = True) -> dict:
    """Run ``scenario`` in this process over the in-memory transport; returns the summary
    (and writes the run directory ``out`` if given, with ``run.png`` if ``plot``).
    ``belief_observer(agent, step, posterior)`` is called with every agent's fused belief of
    every step;
    ``message_observer(record)`` with every team message a link admits or drops (its
    source, destination, kind, simulated send and delivery times, outcome, positions)."""
    t_start = time.perf_counter()
    t_mono = time.monotonic()
    m = scenario.team.agents
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.toml").write_text(dump_scenario(scenario))
    net = MemoryNetwork(m, *new_run())
    limits = link_limits(scenario)
    cores = [build_agent(scenario, j, predictions) for j in range(m)]
    for core in cores:
        core.belief_observer = belief_observer
    runtimes = [AgentRuntime(core, net.endpoint(core.id), limits, scenario.seed, wait_timeout,
                             message_observer=message_observer) for core in cores]
    errors: list[BaseException] = []

    def agent_main(rt: AgentRuntime) -> None:
        try:
            rt.run()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=agent_main, args=(rt,), daemon=True,
                                name=f"agent-{rt.id}") for rt in runtimes]
    for t in threads:
        t.start()
    world_rt = WorldRuntime(WorldCore(scenario), net.endpoint("world"), out_dir, progress,
                            wait_timeout, alive=lambda: not errors)
    try:
        lines = world_rt.run()
    except BaseException:
        world_rt.abort("the world stopped")
        if errors:
            raise errors[0] from None
        raise
    finally:
        for t in threads:
            t.join(timeout=10.0)
    if errors:
        raise errors[0]
    summary = summarize(scenario, lines, time.perf_counter() - t_start)
    summary["startup_s"] = world_rt.start_time - t_mono
    summary["loop_s"] = world_rt.loop_s
    summary.update({"transport": "memory", "agent_pids": [],
                    "rejected": world_rt.ep.rejected + sum(rt.ep.rejected for rt in runtimes)})
    if out_dir is not None:
        write_outputs(scenario, lines, summary, out_dir, plot)
    return summary


def write_outputs(scenario: Scenario, lines: list[dict], summary: dict, out_dir: Path,
                  plot: bool = True) -> None:
    """``summary.json`` and, if ``plot``, ``run.png`` (about 0.7 s: studies skip it
    unless asked, and ``searchtrack plot RUN`` draws it later from the log)."""
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if plot:
        from analysis.plots import plot_run

        plot_run(scenario, lines, out_dir / "run.png")


def summarize(scenario: Scenario, records: list[dict], wall_s: float) -> dict:
    """Headline figures of a run from its per-step lines."""
    ent = np.array([[a["entropy"] for a in r["agents"]] for r in records])      # (K, M)
    err = np.array([[math.dist(a["mean"], r["target"]) for a in r["agents"]]
                    for r in records])
    detected = [r["step"] for r in records if any(a["detected"] for a in r["agents"])]
    first = detected[0] if detected else None
    after = err[first:] if first is not None else err[:0]
    last = [a.get("comms", {}) for a in records[-1]["agents"]] if records else []
    sent = sum(c.get("sent_bytes", 0) for c in last)
    dropped = sum(c.get("lost", 0) + c.get("out_of_range", 0) for c in last) + sum(
        a.get("too_old", 0) for a in (records[-1]["agents"] if records else []))
    delivered = sum(c.get("delivered", 0) for c in last)
    return {
        "steps": len(records), "agents": scenario.team.agents,
        "strategy": scenario.team.strategy, "coupling": scenario.team.coupling,
        "horizon": scenario.planner.horizon, "seed": scenario.seed,
        "wall_s": wall_s, "sim_s": len(records) * scenario.world.dt,
        "mean_entropy": float(ent.mean()) if ent.size else math.nan,
        "final_entropy": float(ent[-1].mean()) if ent.size else math.nan,
        "rmse": float(np.sqrt((err**2).mean())) if err.size else math.nan,
        "first_detection_step": first,
        "detect_time_s": None if first is None else (first + 1) * scenario.world.dt,
        "detected_by": (None if first is None else
                        sorted({j for a in records[first]["agents"] for j in a["detected"]})),
        "rmse_after_detection": float(np.sqrt((after**2).mean())) if after.size else None,
        "detections": len(detected),
        "bytes_sent": int(sent),
        "messages_sent": int(sum(c.get("sent_msgs", 0) for c in last)),
        "messages_delivered": int(delivered),
        "messages_dropped": int(dropped),
        "missing_controls": int(sum(len(r.get("missing_controls", [])) for r in records)),
    }

