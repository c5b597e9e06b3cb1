"""The messages of a run: frozen, versioned types; their wire form (each field's key, type and
bounds) is declared in comms/schema.py, so a new field is an attribute here and a line there.

Arrays are numpy float64 with the shapes given; angles in rad, positions in m. An observation
``z`` is a float, NaN meaning z = ∅ (no detection).

Timing inside step k (docs/ARCHITECTURE.md): agents exchange :class:`Plan` messages in the
strategy's rounds, send :class:`Control` u_k to the world, the world answers each agent with
its :class:`Observation` z_k (taken at pose s_k with the roll set by u_k), each agent sends
its :class:`Likelihood` to the team, fuses all it holds for step k, and predicts to k + 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["SCHEMA_VERSION", "BeliefRequest", "BeliefState", "Control", "Down", "Hello",
           "Intent", "Likelihood", "Observation", "Plan", "Rejoin", "Relayed", "SensorSpec",
           "Shutdown", "Start", "StepRecord", "Telemetry"]

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class SensorSpec:
    """Everything a receiver needs to rebuild another agent's likelihood or footprint."""

    kind: str          # "bearing" | "range"
    p_miss: float
    sigma: float       # rad (bearing) or m (range)
    altitude: float    # m
    fov: float         # rad, full angle

    KIND = "sensor_spec"


@dataclass(frozen=True, eq=False)
class Observation:
    """World -> agent j: its own observation at step k and its pose before and after."""

    step: int
    agent: int
    pose: NDArray       # (3,) pose s_k at which z was taken
    roll: float         # rad, set by u_k (Eq. 25)
    z: float            # NaN = ∅
    next_pose: NDArray  # (3,) pose s_{k+1}

    KIND = "observation"


@dataclass(frozen=True)
class Control:
    """Agent j -> world: the turn rate u_k [rad/s] to apply at step k."""

    step: int
    agent: int
    u: float

    KIND = "control"


@dataclass(frozen=True, eq=False)
class Likelihood:
    """Agent j -> team: an observation and the sensor pose that defines it (Eq. 29)."""

    step: int
    agent: int
    pose: NDArray       # (3,)
    roll: float
    z: float            # NaN = ∅
    sensor: SensorSpec
    # what the sender announces about its plans of the next step, for the strategies that
    # choose them (None: it does not): the agents it will send them to, and the plan round
    # it will plan in
    coordinate: tuple[int, ...] | None = None
    plan_round: int | None = None

    KIND = "likelihood"


@dataclass(frozen=True, eq=False)
class Relayed:
    """Agent r -> team (``comms.relay``): the teammates' likelihoods r forwards at the end of
    step k, each as the exact signed wire bytes its author sent (so a receiver checks the
    author's own signature, and nobody can relay what a teammate did not say).

    copies: ((t, data), ...), t the simulated time [s] r received the copy (the relayed
    copy's send time: it goes through the link from r from then on), data the original
    message's bytes. Sent every step while relaying is on, empty or not: it is also the
    mark that r's relays of step k are all out (agents/runtime.py).
    """

    step: int
    agent: int
    copies: tuple[tuple[float, bytes], ...]

    KIND = "relayed"


@dataclass(frozen=True, eq=False)
class Plan:
    """Agent j -> team: its plan from step k on, in plan round ``round``.

    controls (T,) turn rates u_k .. u_{k+N} [rad/s]; poses (T, 3) the poses at which its
    T = N + 1 observations will be taken; corners (T, 4, 2) the footprints there [m];
    individual_cost the agent's own predicted J_j (Eq. 11) [nats].
    """

    step: int
    agent: int
    round: int
    controls: NDArray
    poses: NDArray
    corners: NDArray
    individual_cost: float
    sensor: SensorSpec
    moved: bool = True   # did the plan move in this round (full cooperation's stop rule)

    KIND = "plan"

    def aligned(self, step: int, steps: int) -> tuple[NDArray, NDArray] | None:
        """Poses (T, 3) and corners (T, 4, 2) for steps ``step .. step + steps - 1``, or None
        if this plan does not reach that far (a stale plan is shifted; its last view is held
        beyond its end)."""
        idx = self._window(step, steps)
        return None if idx is None else (self.poses[idx], self.corners[idx])

    def sequences(self, step: int, steps: int) -> list[tuple[NDArray, NDArray, float]]:
        """The sequences this message proposes, aligned as :meth:`aligned`, each with its
        probability: a plan's one, of probability 1 ([] if it does not reach ``step``)."""
        idx = self._window(step, steps)
        return [] if idx is None else [(self.poses[idx], self.corners[idx], 1.0)]

    def _window(self, step: int, steps: int) -> NDArray | None:
        """The indices (steps,) of this plan's views for ``step .. step + steps - 1`` (its last
        held beyond its end), or None if it does not reach ``step``."""
        offset = step - self.step
        if offset < 0 or offset >= len(self.controls):
            return None
        return np.minimum(np.arange(offset, offset + steps), len(self.controls) - 1)


@dataclass(frozen=True, eq=False)
class Intent(Plan):
    """Agent j -> team, Dec-MCTS (agents/strategies/dec_mcts.py): a distribution over the
    sequences of its tree, in plan round ``round``. The plan's own fields hold the most
    probable sequence (the one the agent flies if planning ended now); ``alternatives``
    (K - 1, T) [rad/s] the next K - 1, with their poses (K - 1, T, 3) and footprints
    (K - 1, T, 4, 2) [m]; ``probs`` (K,) the probabilities of all K, the most probable first.
    """

    alternatives: NDArray = None
    alt_poses: NDArray = None
    alt_corners: NDArray = None
    probs: NDArray = None

    KIND = "intent"

    def sequences(self, step: int, steps: int) -> list[tuple[NDArray, NDArray, float]]:
        """Every sequence's poses (T, 3) and corners (T, 4, 2) aligned to ``step .. step +
        steps - 1`` (as :meth:`Plan.aligned`), with its probability; [] if they do not reach
        that far."""
        idx = self._window(step, steps)
        if idx is None:
            return []
        out = [(self.poses[idx], self.corners[idx], float(self.probs[0]))]
        for i in range(len(self.alternatives)):
            out.append((self.alt_poses[i][idx], self.alt_corners[i][idx],
                        float(self.probs[i + 1])))
        return out


@dataclass(frozen=True, eq=False)
class Start:
    """World -> agents: the run begins; every agent's start pose (M, 3)."""

    poses: NDArray

    KIND = "start"


@dataclass(frozen=True)
class Hello:
    """Agent -> world: agent j (OS process ``pid``) is up and subscribed."""

    agent: int
    pid: int

    KIND = "hello"


@dataclass(frozen=True, eq=False)
class StepRecord:
    """Agent -> world: agent j's log record of step k (deterministic content) and its
    wall-clock timings (kept apart, so that logs of equal runs compare byte for byte)."""

    step: int
    agent: int
    record: dict
    timing: dict

    KIND = "step_record"


@dataclass(frozen=True)
class Shutdown:
    """World -> agents: stop now (the run ended, or it is being torn down)."""

    reason: str

    KIND = "shutdown"


@dataclass(frozen=True)
class Down:
    """World -> each agent: agent ``agent`` crashed (its liveliness token is gone and its
    process is dead or silent); it is down from step ``step``: nobody waits for it, and what
    it sent for that step or later is dropped unless already used (world/faults.py)."""

    step: int
    agent: int

    KIND = "down"


@dataclass(frozen=True, eq=False)
class Rejoin:
    """World -> team: agent ``agent``, restarted after an outage (``[faults]`` or a crash),
    plans again from step ``step``, its UAV at ``pose`` (3,); ``donor`` (-1: none) hands it
    its belief, and ``down`` lists the teammates still down then. The restarted agent starts
    from it; its teammates wait for it before they plan that step (world/faults.py)."""

    step: int
    agent: int
    pose: NDArray
    donor: int = -1
    down: tuple = ()

    KIND = "rejoin"


@dataclass(frozen=True)
class BeliefRequest:
    """A restarted agent -> its donor: send me your belief predicted to ``step``."""

    step: int
    agent: int

    KIND = "belief_request"


@dataclass(frozen=True, eq=False)
class BeliefState:
    """Donor -> restarted agent: the donor ``agent``'s fused belief P(x_step | z_{1:step-1})
    (ny, nx), from which the restarted agent goes on."""

    step: int
    agent: int
    belief: NDArray

    KIND = "belief_state"


@dataclass(frozen=True, eq=False)
class Telemetry:
    """A member -> viewers (the telemetry channel, outside the link limits; issue 24): what a
    live view shows of step ``step`` that the member knows. The world's ``record`` holds its
    step line and timing line (``{"line", "timing"}``); an agent's, the team messages its
    links admitted or dropped since its last telemetry (``{"messages": [...]}``: sender,
    receiver, kind, simulated send and delivery times [s], outcome, positions [m]) and
    ``belief``, its fused belief summed over blocks of ``factor`` cells (:mod:`world.telemetry`;
    shape (0, 0) at the steps it publishes none)."""

    step: int
    record: dict
    belief: NDArray
    factor: int = 1

    KIND = "telemetry"

