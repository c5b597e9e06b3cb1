"""What a viewer shows of one step: the :class:`Frame` every output draws from, the live
Foxglove view, MCAP recordings and exports (:mod:`analysis.view.topics`) and ROS 2 bags
(:mod:`analysis.view.rosbag`), so that they all show the same thing.

A frame is built from what the run logs and what its telemetry adds: the world's step line
(``steps.jsonl``: truth, poses, controls, each agent's record) and its timing line
(``timings.jsonl``: plan times), each agent's belief (coarse, :mod:`world.telemetry`, at its
stated rate) and the team messages its links admitted or dropped (sender, receiver, kind,
simulated send and delivery times, outcome, positions). Live, the world and the agents
publish these on the telemetry channel; an export takes the log and re-runs what the log
does not hold (:mod:`analysis.export`).

Coordinates: the frame ``map``, metres, origin at the area's south-west corner (x east,
y north), headings in radians from east. Times are simulated: step k at ``k dt`` [s].
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from world.core import team_footprints, team_speeds
from world.kinematics import rollout
from world.scenario import Scenario
from world.telemetry import TelemetryRates, block_factor, coarse_belief

__all__ = ["FRAME_ID", "AgentView", "Belief", "Frame", "FrameBuilder", "Link", "in_flight",
           "uav_frame"]

FRAME_ID = "map"          # the fixed frame: the area's south-west corner, metres


def uav_frame(agent: int) -> str:
    """The frame of UAV ``agent`` (its pose in ``map``)."""
    return f"uav{agent}"


def in_flight(messages: list[dict], step: int, dt: float) -> tuple[list[dict], list[dict]]:
    """The team messages in flight at mid-step ``step`` (sent by then, delivered later), and
    those lost or out of range that were sent during the step."""
    t = (step + 0.5) * dt
    flying = [m for m in messages if m["outcome"] == "ok"
              and m["sent"] <= t + 1e-9 < m["delivered"]]
    lost = [m for m in messages if m["outcome"] != "ok" and step * dt - 1e-9 <= m["sent"]
            < (step + 1) * dt - 1e-9]
    return flying, lost


@dataclass(frozen=True)
class Belief:
    """An agent's belief as published: ``data`` (ny', nx') cell probabilities summing to 1
    over the area, cells of ``cell`` [m] (the grid's cell times ``factor``), row 0 along
    the south edge, column 0 along the west edge."""

    data: NDArray[np.float64]
    cell: float
    factor: int


@dataclass(frozen=True)
class Link:
    """A team message in flight at mid-step (or lost during the step): ``kind`` "plan",
    "intent", "likelihood" or "relayed", from ``src`` at ``start`` to ``dst`` at ``end``
    (map frame [m]; ``end`` None if the receiver's position was unknown), sent and
    delivered at simulated times [s] (``delivered`` None if lost)."""

    src: int
    dst: int
    kind: str
    start: tuple[float, float]
    end: tuple[float, float] | None
    sent: float
    delivered: float | None
    outcome: str


@dataclass(frozen=True)
class AgentView:
    """One UAV and its agent at a step.

    ``pose`` (3,) [m, m, rad]; ``track`` (T + 1, 3) its planned poses over the horizon,
    from ``pose`` on (the plan's turn rates flown, Eq. 24); ``footprint`` (4, 2) [m] the
    camera footprint at the step (the roll of the applied turn rate, Eq. 25); ``mean`` (2,)
    [m] and ``cov`` (2, 2) [m^2] the agent's estimate of the target; ``entropy`` [nats];
    ``error_m`` the distance of the estimate from the truth [m]; ``detected`` whether its
    own sensor detected the target; ``plan_ms`` the wall time of its plan [ms] (NaN if not
    known); ``step_bytes`` what it sent this step [bytes]; ``up`` False for a UAV whose
    agent is down (the world flies it: no estimate, no plan); ``rejoined`` True at its
    first step back; ``belief`` its belief if published this step."""

    agent: int
    pose: NDArray[np.float64]
    footprint: NDArray[np.float64]
    up: bool = True
    track: NDArray[np.float64] | None = None
    mean: NDArray[np.float64] | None = None
    cov: NDArray[np.float64] | None = None
    entropy: float = math.nan
    error_m: float = math.nan
    detected: bool = False
    plan_ms: float = math.nan
    step_bytes: int = 0
    rejoined: bool = False
    belief: Belief | None = None


@dataclass(frozen=True)
class Frame:
    """Everything a viewer shows of step ``step`` (simulated time ``time`` [s])."""

    step: int
    time: float
    target: NDArray[np.float64]
    agents: list[AgentView]
    flying: list[Link] = field(default_factory=list)
    lost: list[Link] = field(default_factory=list)
    events: list[str] = field(default_factory=list)

    @property
    def team_entropy(self) -> float:
        """The mean of the agents' entropies [nats] (the agents up)."""
        vals = [a.entropy for a in self.agents if a.up]
        return float(np.mean(vals)) if vals else math.nan

    @property
    def team_error_m(self) -> float:
        """The mean distance of the agents' estimates from the truth [m]."""
        vals = [a.error_m for a in self.agents if a.up]
        return float(np.mean(vals)) if vals else math.nan


class FrameBuilder:
    """Turns a run's step lines, in order, into frames (keeping what a frame needs of the
    steps before: each agent's bytes sent so far, the messages still in flight)."""

    def __init__(self, scenario: Scenario, rates: TelemetryRates | None = None) -> None:
        self.scenario = scenario
        self.rates = rates or TelemetryRates()
        g = scenario.grid
        self.origin = np.array([g.x0, g.y0])
        self.factor = block_factor((g.ny, g.nx), self.rates.grid_max)
        self.cell = g.cell * self.factor
        self.speeds = np.broadcast_to(np.asarray(team_speeds(scenario), dtype=float),
                                      (scenario.team.agents,))
        self._sent: dict[int, int] = {}          # agent -> its cumulative bytes sent
        self._down: set[int] = set()             # the agents down at the last frame
        self._messages: list[dict] = []          # not yet delivered by the last frame

    def belief(self, posterior: NDArray) -> Belief:
        """A full-resolution belief (ny, nx) as published (:mod:`world.telemetry`)."""
        return Belief(coarse_belief(posterior, self.factor), self.cell, self.factor)

    def belief_due(self, step: int, agent: int) -> bool:
        """Does ``agent``'s belief go out at ``step`` (the stated rate)?"""
        return self.rates.belief_due(step, agent, self.scenario.team.agents)

    def frame(self, line: dict, timing: dict | None = None,
              beliefs: dict[int, Belief] | None = None,
              messages: Iterable[dict] = ()) -> Frame:
        """The frame of step line ``line`` (its ``timings.jsonl`` line ``timing``, if known;
        ``beliefs`` agent -> its belief of the step; ``messages`` the link records that came
        since the last frame, world coordinates as the runtime reports them)."""
        sc, o = self.scenario, self.origin
        k, dt = int(line["step"]), sc.world.dt
        poses = np.asarray(line["poses"], dtype=float)
        controls = np.asarray(line["controls"], dtype=float)
        _, corners = team_footprints(sc, poses, controls)
        target = np.asarray(line["target"], dtype=float)
        plan_s = {t.get("agent"): t.get("plan_s") for t in (timing or {}).get("agents", [])}
        records = {r["agent"]: r for r in line["agents"]}
        beliefs = beliefs or {}
        events: list[str] = []
        views = []
        for j in range(poses.shape[0]):
            pose = poses[j] - np.array([o[0], o[1], 0.0])
            foot = corners[j] - o
            r = records.get(j)
            if r is None:
                views.append(AgentView(j, pose, foot, up=False))
                continue
            track = pose[None, :]
            if r.get("plan"):
                track = np.vstack([pose, rollout(pose, r["plan"], float(self.speeds[j]), dt,
                                                 sc.uav.max_turn_rate)])
            sent = int(r.get("comms", {}).get("sent_bytes", 0))
            before = 0 if r.get("rejoined") else self._sent.get(j, 0)
            self._sent[j] = sent
            mean = np.asarray(r["mean"], dtype=float)
            detected = j in r.get("detected", ())
            if detected:
                events.append(f"step {k}: UAV {j} detected the target")
            if r.get("rejoined"):
                events.append(f"step {k}: agent {j} rejoined")
            ms = plan_s.get(j)
            views.append(AgentView(
                j, pose, foot, track=track, mean=mean - o, cov=np.asarray(r["cov"], dtype=float),
                entropy=float(r["entropy"]), error_m=float(np.hypot(*(mean - target))),
                detected=detected, plan_ms=math.nan if ms is None else 1e3 * float(ms),
                step_bytes=max(0, sent - before), rejoined=bool(r.get("rejoined")),
                belief=beliefs.get(j)))
        down = set(line.get("down", ()))
        for j in sorted(down - self._down):
            events.append(f"step {k}: agent {j} is down")
        self._down = down
        self._messages.extend(messages)
        flying, lost = in_flight(self._messages, k, dt)
        # kept: what is still in flight after mid-step, and losses of later steps
        self._messages = [m for m in self._messages
                          if (m["outcome"] == "ok" and m["delivered"] > (k + 0.5) * dt)
                          or (m["outcome"] != "ok" and m["sent"] >= (k + 1) * dt - 1e-9)]
        return Frame(k, k * dt, target - o, views, [self._link(m) for m in flying],
                     [self._link(m) for m in lost], events)

    def _link(self, m: dict) -> Link:
        o = self.origin
        start = m.get("from")
        end = m.get("to")
        return Link(int(m["src"]), int(m["dst"]), str(m["msg"]),
                    (math.nan, math.nan) if start is None
                    else (float(start[0] - o[0]), float(start[1] - o[1])),
                    None if end is None else (float(end[0] - o[0]), float(end[1] - o[1])),
                    float(m["sent"]), None if m.get("delivered") is None
                    else float(m["delivered"]), str(m["outcome"]))
