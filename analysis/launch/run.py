"""Run a team: the world and M agents, over the in-memory transport (threads in this process)
or over Zenoh (one OS process each, :mod:`analysis.launch.orchestrator`). One code path: the same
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
from typing import TYPE_CHECKING

import numpy as np

from comms.codec import new_run
from comms.keys import make_keyrings
from comms.links import LinkLimits
from comms.memory import MemoryNetwork
from world.core import RunSeeds, WorldCore, make_sensor, sensor_spec
from world.faults import Outages
from world.runtime import RESUME_LOG, WorldAborted, WorldRuntime, read_complete_lines
from world.scenario import Scenario, dump_scenario

# the agents' modules are imported where a team is built: the world process, which writes
# summaries, needs none of them
if TYPE_CHECKING:
    from agents.core import AgentCore
    from agents.runtime import AgentRuntime

__all__ = ["build_agent", "link_limits", "run_team", "summarize", "write_outputs"]


def link_limits(scenario: Scenario) -> LinkLimits:
    """The scenario's agent-to-agent link limits."""
    c = scenario.comms
    return LinkLimits(latency=c.latency, jitter=c.jitter, bandwidth=c.bandwidth, loss=c.loss,
                      comm_range=c.comm_range)


def build_agent(scenario: Scenario, agent: int, predictions: bool = True,
                restart: int = 0) -> AgentCore:
    """Agent ``agent``'s core, with its own random stream of the run (``restart`` k: the
    agent restarted at step k after an outage, :meth:`world.core.RunSeeds.agent`)."""
    from agents.core import AgentCore
    from agents.strategies import make_strategy

    p = scenario.planner
    strategy = make_strategy(scenario.team.strategy, scenario.team.coupling, p.max_rounds,
                             p.change_tol)
    seeds = RunSeeds(scenario.seed, scenario.team.agents)
    return AgentCore(agent, scenario, strategy, sensor_spec(scenario, agent),
                     make_sensor(scenario, agent),
                     seeds.agent(agent, restart),
                     predictions=predictions and scenario.run.predictions)


def run_team(scenario: Scenario, out: str | Path | None = None,
             progress: Callable[[dict], None] | None = None, predictions: bool = True,
             wait_timeout: float = 120.0,
             belief_observer: Callable[[int, int, np.ndarray], None] | None = None,
             message_observer: Callable[[dict], None] | None = None,
             plot: bool = True, resume: bool = False,
             timeout: float | None = None) -> dict:
    """Run ``scenario`` in this process over the in-memory transport; returns the summary
    (and writes the run directory ``out`` if given, with ``run.png`` if ``plot``; ``resume``:
    ``out`` holds an interrupted run the re-run must equal, ``prepare_resume``; ``timeout``:
    a wall-clock limit [s], :class:`world.runtime.RunTimeout` past it, the log kept).
    ``belief_observer(agent, step, posterior)`` is called with every agent's fused belief of
    every step;
    ``message_observer(record)`` with every team message a link admits or drops (its
    source, destination, kind, simulated send and delivery times, outcome, positions, the
    message)."""
    from agents.runtime import AgentDown, AgentRuntime, RunAborted

    t_start = time.perf_counter()
    t_mono = time.monotonic()
    m = scenario.team.agents
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.toml").write_text(dump_scenario(scenario))
    run_id, key = new_run()
    net = MemoryNetwork(m, run_id, make_keyrings(m) if scenario.comms.auth == "ed25519"
                        else key)
    limits = link_limits(scenario)
    cores = [build_agent(scenario, j, predictions) for j in range(m)]
    for core in cores:
        core.belief_observer = belief_observer
    runtimes = [AgentRuntime(core, net.endpoint(core.id), limits, scenario.seed, wait_timeout,
                             message_observer=message_observer) for core in cores]
    errors: list[BaseException] = []
    outages = Outages.of(scenario)
    restarts: list[dict] = []

    def agent_main(rt: AgentRuntime) -> None:
        try:
            rt.run()
        except AgentDown:
            # the fault kills this agent here: a fresh one rejoins later (its own core,
            # random stream and links, the same endpoint), as a restarted process would
            back = outages.rejoins(rt.id)
            if back is None or back >= scenario.run.steps:
                return
            core = build_agent(scenario, rt.id, predictions, restart=back)
            core.belief_observer = belief_observer
            restarts.append({"agent": rt.id, "step": back})
            agent_main(AgentRuntime(core, rt.ep, limits, scenario.seed, wait_timeout,
                                    message_observer=message_observer, start_step=back))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=agent_main, args=(rt,), daemon=True,
                                name=f"agent-{rt.id}") for rt in runtimes]
    for t in threads:
        t.start()
    expected = read_complete_lines(out_dir / RESUME_LOG) if resume and out_dir else None
    world_rt = WorldRuntime(WorldCore(scenario), net.endpoint("world"), out_dir, progress,
                            wait_timeout, alive=lambda: not errors, expected=expected,
                            deadline=None if timeout is None else time.monotonic() + timeout)
    try:
        lines = world_rt.run()
    except BaseException as exc:
        world_rt.abort("the world stopped")
        # the root cause: an agent's own failure when the world stopped because a peer was
        # gone; the world's own failure otherwise (its agents then stop on its Shutdown)
        if isinstance(exc, WorldAborted) and errors:
            own = [e for e in errors if not isinstance(e, RunAborted)]
            raise (own or errors)[0] from None
        raise
    finally:
        for t in threads:
            t.join(timeout=10.0)
    if errors:
        raise errors[0]
    if expected is not None:
        (out_dir / RESUME_LOG).unlink(missing_ok=True)   # the new log holds all of it now
    summary = summarize(scenario, lines, time.perf_counter() - t_start)
    summary["startup_s"] = world_rt.start_time - t_mono
    summary["loop_s"] = world_rt.loop_s
    summary["delivered_by_kind"] = world_rt.delivered_by_kind()
    summary["restarts"] = restarts
    summary.update({"transport": "memory", "agent_pids": [],
                    "rejected": world_rt.ep.rejected + sum(rt.ep.rejected for rt in runtimes)})
    if out_dir is not None:
        write_outputs(scenario, lines, summary, out_dir, plot)
    return summary


def write_outputs(scenario: Scenario, lines: list[dict], summary: dict, out_dir: Path,
                  plot: bool = True) -> None:
    """``summary.json`` and, if ``plot``, ``run.png`` (about 0.7 s: studies skip it
    unless asked, and ``searchtrack plot RUN`` draws it later from the log)."""
    from analysis.launch.provenance import versions

    summary.setdefault("versions", versions())
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if plot:
        from analysis.plots import plot_run

        plot_run(scenario, lines, out_dir / "run.png")


def _totals(records: list[dict]) -> dict[str, float]:
    """Each agent's cumulative message figures summed over the team at the run's end; an
    agent restarted after an outage counts from zero again, so its earlier life's last
    figures are added (the record before its ``rejoined`` one)."""
    keys = ("sent_bytes", "sent_msgs", "delivered", "lost", "out_of_range", "too_old")
    out = dict.fromkeys(keys, 0.0)
    last: dict[int, dict] = {}
    for r in records:
        for a in r["agents"]:
            j = a.get("agent")
            if a.get("rejoined") and j in last:
                for key in keys:
                    out[key] += last[j].get(key, 0)
            last[j] = {**a.get("comms", {}), "too_old": a.get("too_old", 0)}
    for fig in last.values():
        for key in keys:
            out[key] += fig.get(key, 0)
    return out


def outages(records: list[dict]) -> list[dict]:
    """The outages a run's log shows: per agent and stretch of steps it was down,
    ``{"agent", "from", "to"}`` (``to`` the first step it was back, or the run's end)."""
    out: list[dict] = []
    open_: dict[int, dict] = {}
    for r in records:
        down = set(r.get("down", []))
        for j in sorted(down - set(open_)):
            open_[j] = {"agent": j, "from": r["step"], "to": None}
            out.append(open_[j])
        for j in sorted(set(open_) - down):
            open_.pop(j)["to"] = r["step"]
    for o in open_.values():
        o["to"] = records[-1]["step"] + 1
    return out


def summarize(scenario: Scenario, records: list[dict], wall_s: float) -> dict:
    """Headline figures of a run from its per-step lines (the agents up at each step)."""
    ent = [np.mean([a["entropy"] for a in r["agents"]]) for r in records if r["agents"]]
    err = [[math.dist(a["mean"], r["target"]) for a in r["agents"]] for r in records]
    detected = [r["step"] for r in records if any(a["detected"] for a in r["agents"])]
    first = detected[0] if detected else None
    sq = [x * x for e in err for x in e]
    after = [x * x for e in (err[first:] if first is not None else []) for x in e]
    tot = _totals(records)
    return {
        "steps": len(records), "agents": scenario.team.agents,
        "strategy": scenario.team.strategy, "coupling": scenario.team.coupling,
        "horizon": scenario.planner.horizon, "seed": scenario.seed,
        "wall_s": wall_s, "sim_s": len(records) * scenario.world.dt,
        "mean_entropy": float(np.mean(ent)) if ent else math.nan,
        "final_entropy": float(ent[-1]) if ent else math.nan,
        "rmse": float(np.sqrt(np.mean(sq))) if sq else math.nan,
        "first_detection_step": first,
        "detect_time_s": None if first is None else (first + 1) * scenario.world.dt,
        "detected_by": (None if first is None else
                        sorted({j for a in records[first]["agents"] for j in a["detected"]})),
        "rmse_after_detection": float(np.sqrt(np.mean(after))) if after else None,
        "detections": len(detected),
        "bytes_sent": int(tot["sent_bytes"]),
        "messages_sent": int(tot["sent_msgs"]),
        "messages_delivered": int(tot["delivered"]),
        "messages_dropped": int(tot["lost"] + tot["out_of_range"] + tot["too_old"]),
        "outages": outages(records),
        "missing_controls": int(sum(len(r.get("missing_controls", [])) for r in records)),
    }

