"""``searchtrack export RUN --mcap FILE`` / ``--rosbag DIR``: a finished run in the tools
robotics people use (issue 24), the same topics the live view shows
(:mod:`analysis.view.topics`, :mod:`analysis.view.rosbag`).

The log holds the truth, the poses, the controls and every agent's record (estimate,
covariance, entropy, plan, detections) but not the beliefs nor each message's flight; a run
is a function of its config and seed, so those are recomputed:

- **the fast path** (:func:`team_beliefs`): when every agent fused every teammate's
  likelihood in its own step (ideal links, no relaying, nobody down: what the default run
  does), every agent holds the team belief, and the team belief needs no planner: the world
  core re-run on the logged controls gives every observation (the same random streams), and
  one grid filter fuses them step by step (Eq. 27-29). Each step's belief is checked against
  every agent's logged entropy and mean before it is used;
- **otherwise, the replay**: the whole run again in one process (``run_team``, as ``searchtrack
  replay`` does), checked step by step against the log, its beliefs and link records taken
  as it goes.

Either way an exported belief is the belief the agent held, and a mismatch is an error
(:class:`analysis.replay.ReplayMismatch`), never a silently different picture.
"""

from __future__ import annotations

import json
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from analysis.replay import ReplayMismatch
from analysis.view.frames import Belief, Frame, FrameBuilder
from world.scenario import Scenario, load_scenario
from world.telemetry import TelemetryRates

__all__ = ["ExportError", "export_run", "log_frames", "read_log", "team_beliefs"]

ENTROPY_TOL = 1e-9     # [nats] a recomputed belief's entropy against the logged one
MEAN_TOL = 1e-6        # [m] and its mean


class ExportError(ValueError):
    """A run directory that cannot be exported (its path and what is wrong)."""


def read_log(run_dir: str | Path) -> tuple[Scenario, list[dict], list[dict]]:
    """(scenario, step lines, timing lines) of a run directory; ExportError naming what is
    missing."""
    run_dir = Path(run_dir)
    for name in ("config.toml", "steps.jsonl"):
        if not (run_dir / name).is_file():
            raise ExportError(f"{run_dir}: no {name} (a run directory of `searchtrack run` "
                              f"holds config.toml and steps.jsonl)")
    scenario = load_scenario(run_dir / "config.toml")
    lines = _jsonl(run_dir / "steps.jsonl")
    if not lines:
        raise ExportError(f"{run_dir}/steps.jsonl: no complete step")
    timings = _jsonl(run_dir / "timings.jsonl") if (run_dir / "timings.jsonl").is_file() else []
    return scenario, lines, timings


def _jsonl(path: Path) -> list[dict]:
    """Every complete line of a JSONL file (a killed run's last line may be cut short)."""
    out = []
    for text in path.read_text().splitlines():
        try:
            out.append(json.loads(text))
        except json.JSONDecodeError:
            break
    return out


def _fast_path_applies(scenario: Scenario, lines: list[dict]) -> bool:
    """Did every agent fuse every likelihood of every step in that step?"""
    c = scenario.comms
    if c.latency or c.jitter or c.loss or c.bandwidth or c.comm_range or c.relay:
        return False
    m = scenario.team.agents
    for line in lines:
        if line.get("down") or len(line["agents"]) != m:
            return False
        for r in line["agents"]:
            if r.get("fused") != list(range(m)) or r.get("late_fused") or r.get("too_old"):
                return False
    return True


def team_beliefs(scenario: Scenario, lines: list[dict]):
    """Yield (step, the team belief (ny, nx) after fusing the step) from the world core re-run
    on the logged controls and one grid filter (the module's fast path); raises
    :class:`analysis.replay.ReplayMismatch` where the truth, or a belief's entropy or mean,
    differs from the log."""
    from agents.filter import GridFilter, filter_motion
    from agents.fusion import MessageMeasurements
    from agents.grid import Grid
    from comms.messages import Likelihood
    from world.core import WorldCore, sensor_spec
    from world.target import initial_belief

    world = WorldCore(scenario)
    world.reset(scenario.seed)
    grid = Grid.from_params(scenario.grid)
    filt = GridFilter(grid, filter_motion(scenario), initial_belief(scenario.target, grid.xs,
                                                                    grid.ys))
    measure = MessageMeasurements()
    specs = [sensor_spec(scenario, j) for j in range(scenario.team.agents)]
    for line in lines:
        k = line["step"]
        if not (np.allclose(world.target, line["target"], rtol=0, atol=1e-9)
                and np.allclose(world.poses, line["poses"], rtol=0, atol=1e-9)):
            raise ReplayMismatch(f"step {k}: the world re-run on the logged controls differs "
                                 f"from the log (different code or a corrupted log)")
        obs = world.step({j: u for j, u in enumerate(line["controls"])})
        filt.fuse([measure(Likelihood(step=k, agent=j, pose=o.pose, roll=o.roll, z=o.z,
                                      sensor=specs[j])) for j, o in sorted(obs.items())])
        ent, mean = float(filt.entropy()), filt.mean()
        for r in line["agents"]:
            if (abs(ent - r["entropy"]) > ENTROPY_TOL
                    or math.dist(mean, r["mean"]) > MEAN_TOL):
                raise ReplayMismatch(f"step {k}: the team belief (entropy {ent:.12g} nats) is "
                                     f"not agent {r['agent']}'s ({r['entropy']:.12g})")
        yield k, filt.belief
        filt.predict()


def _replayed(scenario: Scenario, lines: list[dict]):
    """(beliefs {(agent, step): belief}, link records by step) of the full re-run, checked
    against the log."""
    from analysis.launch.run import run_team

    beliefs: dict[tuple[int, int], np.ndarray] = {}
    messages: dict[int, list[dict]] = defaultdict(list)
    rerun: list[dict] = []
    dt = scenario.world.dt

    def on_message(m: dict) -> None:
        m = {k: v for k, v in m.items() if k != "message"}
        messages[int((m["sent"] + 1e-9) // dt)].append(m)

    run_team(scenario, None, progress=rerun.append, plot=False, message_observer=on_message,
             belief_observer=lambda a, k, b: beliefs.__setitem__((a, k), b.copy()))
    for a, b in zip(rerun, lines, strict=False):
        if any(a[key] != b.get(key) for key in ("target", "poses", "controls", "agents")):
            raise ReplayMismatch(f"step {a['step']}: the re-run differs from the log")
    if len(rerun) < len(lines):
        raise ReplayMismatch(f"the re-run has {len(rerun)} steps, the log {len(lines)}")
    return beliefs, messages


def log_frames(scenario: Scenario, lines: list[dict], timings: list[dict],
               rates: TelemetryRates | None = None, replay: str = "auto") -> list[Frame]:
    """The frames of a logged run (beliefs at the telemetry's stated rates, as the live view
    publishes them). ``replay``: "auto" (the fast path where it applies; where its check
    fails, the full replay decides), "fast" or "full"."""
    if replay not in ("auto", "fast", "full"):
        raise ValueError(f"replay = {replay!r}: 'auto', 'fast' or 'full' is allowed")
    builder = FrameBuilder(scenario, rates)
    by_step = {t["step"]: t for t in timings}
    fast = replay == "fast" or (replay == "auto" and _fast_path_applies(scenario, lines))
    if fast:
        try:
            return _fast_frames(scenario, lines, by_step, builder)
        except ReplayMismatch:
            if replay == "fast":
                raise
            builder = FrameBuilder(scenario, rates)   # the full replay is the judge
    frames = []
    beliefs, messages = _replayed(scenario, lines)
    for line in lines:
        k = line["step"]
        due = {r["agent"]: builder.belief(beliefs[(r["agent"], k)]) for r in line["agents"]
               if builder.belief_due(k, r["agent"]) and (r["agent"], k) in beliefs}
        frames.append(builder.frame(line, by_step.get(k), due, messages.get(k, ())))
    return frames


def _fast_frames(scenario: Scenario, lines: list[dict], by_step: dict,
                 builder: FrameBuilder) -> list[Frame]:
    """The frames by the fast path (every agent holds the team belief)."""
    frames = []
    m = scenario.team.agents
    for line, (k, belief) in zip(lines, team_beliefs(scenario, lines), strict=True):
        coarse: Belief | None = None
        due = {}
        for j in range(m):
            if builder.belief_due(k, j):
                coarse = coarse or builder.belief(belief)
                due[j] = coarse
        frames.append(builder.frame(line, by_step.get(k), due))
    return frames


def export_run(run_dir: str | Path, mcap: str | Path | None = None,
               rosbag: str | Path | None = None, rates: TelemetryRates | None = None,
               replay: str = "auto") -> dict:
    """Export ``run_dir`` to an MCAP file and/or a ROS 2 bag directory (neither may exist);
    returns what was written: ``{"steps", "frames_s", "mcap": {"path", "messages", "s"},
    "rosbag": {...}}``."""
    if mcap is None and rosbag is None:
        raise ExportError("nothing to export to: give --mcap FILE and/or --rosbag DIR")
    for p in (mcap, rosbag):
        if p is not None and Path(p).exists():
            raise ExportError(f"{p} exists: an export does not overwrite (choose a new path)")
    t0 = time.perf_counter()
    scenario, lines, timings = read_log(run_dir)
    frames = log_frames(scenario, lines, timings, rates, replay)
    out: dict = {"steps": len(frames), "frames_s": time.perf_counter() - t0}
    meta = {"run": str(Path(run_dir).resolve()), "seed": str(scenario.seed),
            "agents": str(scenario.team.agents), "strategy": scenario.team.strategy}
    if mcap is not None:
        from analysis.view.topics import write_mcap

        t1 = time.perf_counter()
        n = write_mcap(frames, mcap, scenario.team.agents, metadata=meta)
        out["mcap"] = {"path": str(mcap), "messages": n, "s": time.perf_counter() - t1}
    if rosbag is not None:
        from analysis.view.rosbag import write_rosbag

        t1 = time.perf_counter()
        res = write_rosbag(frames, rosbag, scenario.team.agents)
        out["rosbag"] = {"path": str(rosbag), "messages": res["messages"],
                         "s": time.perf_counter() - t1}
    return out
