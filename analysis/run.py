"""Run a team in one process: the world core and M agent cores over the in-memory transport.

Writes a run directory: ``config.toml`` (fully resolved scenario), ``steps.jsonl`` (one JSON
object per completed step, flushed as it completes, so a killed run stays readable up to its
last step), ``summary.json`` and ``run.png``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.core import AgentCore
from agents.strategies import make_strategy
from comms.memory import MemoryTransport
from world.core import WorldCore, make_sensor, sensor_spec
from world.scenario import Scenario, dump_scenario

__all__ = ["run_team", "summarize"]


def _deliver(bus: MemoryTransport, agents: list[AgentCore]) -> None:
    for agent in agents:
        for msg in bus.drain(agent.id):
            agent.receive(msg)


def run_team(scenario: Scenario, out: str | Path | None = None,
             progress: Callable[[dict], None] | None = None,
             predictions: bool = True) -> dict:
    """Run ``scenario`` for ``run.steps`` steps; returns the summary (and writes ``out``)."""
    t_start = time.perf_counter()
    m = scenario.team.agents
    world = WorldCore(scenario)
    poses = world.reset(scenario.seed)
    spec, sensor = sensor_spec(scenario), make_sensor(scenario)
    p = scenario.planner
    strategy = make_strategy(scenario.team.strategy, scenario.team.coupling, p.max_rounds,
                             p.change_tol)
    agents = [AgentCore(j, scenario, strategy, spec, sensor, world.seeds.agent(j),
                        predictions=predictions) for j in range(m)]
    bus = MemoryTransport(m)
    out_dir = Path(out) if out is not None else None
    log = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.toml").write_text(dump_scenario(scenario))
        log = (out_dir / "steps.jsonl").open("w")
    records = []
    try:
        for k in range(scenario.run.steps):
            for a in agents:
                a.begin_step(k, poses[a.id])
            rnd = 0
            while True:
                changed = False
                for a in agents:
                    msg = a.plan_round(k, rnd)
                    if strategy.plans_in_round(a.id, m, rnd):
                        changed |= a.moved_last_round()
                    if msg is not None:
                        bus.broadcast(a.id, msg)
                _deliver(bus, agents)
                if strategy.done(m, rnd, changed):
                    break
                rnd += 1
            controls = {a.id: a.control(k).u for a in agents}
            for a in agents:
                a.account(k)
            truth = world.truth()
            obs = world.step(controls)
            for a in agents:
                bus.broadcast(a.id, a.observe(obs[a.id]))
            _deliver(bus, agents)
            recs = [a.finish_step(k) for a in agents]
            poses = {j: obs[j].next_pose for j in obs}
            rec = {"step": k, "target": truth["target"].tolist(),
                   "poses": truth["poses"].tolist(), "rounds": rnd + 1, "agents": recs}
            records.append(rec)
            if log is not None:
                log.write(json.dumps(rec) + "\n")
                log.flush()
            if progress is not None:
                progress(rec)
    finally:
        if log is not None:
            log.close()
    summary = summarize(scenario, records, time.perf_counter() - t_start)
    summary["messages"] = bus.sent
    if out_dir is not None:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        from analysis.plots import plot_run

        plot_run(scenario, records, out_dir / "run.png")
    return summary


def summarize(scenario: Scenario, records: list[dict], wall_s: float) -> dict:
    """Headline figures of a run from its per-step records."""
    ent = np.array([[a["entropy"] for a in r["agents"]] for r in records])      # (K, M)
    err = np.array([[math.dist(a["mean"], r["target"]) for a in r["agents"]]
                    for r in records])
    plan_s = np.array([[a["plan_s"] for a in r["agents"]] for r in records])
    detected = [r["step"] for r in records if any(a["detected"] for a in r["agents"])]
    return {
        "steps": len(records), "agents": scenario.team.agents,
        "strategy": scenario.team.strategy, "coupling": scenario.team.coupling,
        "horizon": scenario.planner.horizon, "seed": scenario.seed,
        "wall_s": wall_s, "sim_s": len(records) * scenario.world.dt,
        "mean_entropy": float(ent.mean()) if ent.size else math.nan,
        "final_entropy": float(ent[-1].mean()) if ent.size else math.nan,
        "rmse": float(np.sqrt((err**2).mean())) if err.size else math.nan,
        "first_detection_step": detected[0] if detected else None,
        "detections": len(detected),
        "plan_ms_median": float(np.median(plan_s) * 1e3) if plan_s.size else math.nan,
    }
