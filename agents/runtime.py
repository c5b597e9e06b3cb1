"""The agent's loop: an :class:`AgentCore` behind a transport endpoint, in simulated time.

The same loop runs in a thread over the in-memory transport and in its own OS process over
Zenoh. Wall-clock waiting only decides *when* the loop may go on; *what* it does depends on
simulated times alone (the timing model in docs/ARCHITECTURE.md):

- plan round r of step k happens at ``k dt + (dt / 2) r / R`` (R: the strategy's round cap);
- the control, the observation and the likelihood broadcast at ``k dt + dt / 2``;
- fusion at ``(k + 1) dt``: every team message whose simulated delivery time
  (:mod:`comms.links`) has come is handed to the core, the rest wait in a queue ordered by
  delivery time (late likelihoods are re-filtered by the core, within its window).

To keep that deterministic the loop waits, by the wall clock, until every message that is
*sent* at a simulated time it depends on has physically arrived (every agent sends its plan
each round it plans and its likelihood each step, whatever the link then does with them), and
the round bookkeeping of full cooperation (the plans' ``moved`` flags) is read from every
sent plan, lost or not: the step clock is the simulator's, not a limited link's.

Relaying (``comms.relay``, with a ``comms.comm_range``) keeps that property. The relay
decision is made at a defined simulated time, ``(k + 1) dt``, once the step's likelihoods are
delivered and before they are fused: every agent then sends one :class:`Relayed` message,
empty or not, holding the exact signed bytes of every teammate likelihood its core took since
its previous one (each once: a copy is kept for forwarding only if it is the first of its
bytes delivered here), each with the simulated time it took it, and then waits, as for the
likelihoods, until every teammate's Relayed of step k has physically arrived. So a receiver
knows every relayed copy that will ever be sent to it with a time up to ``(k + 1) dt``
before it fuses step k. Each copy goes through the link from the relay (``Link.admit``: its
send time the time the relay took it, its size, the relay's and the receiver's positions at
step k), so every hop pays latency and bandwidth; the author's signature is checked
(``decode`` of the copy, once per distinct bytes: a forged copy is rejected and counted);
and a copy is delivered no earlier than its batch's wait (its *gate*), then in delivery-time
order like any message. Duplicates (the same author, sequence number and bytes, however they
came) are dropped at delivery, the earliest copy kept: which one is a function of simulated
times alone. A copy that arrives after its step's fusion is fused late, within
``comms.oosm_window`` (older ones are not forwarded, and counted too old on arrival). With
ideal links a likelihood crosses two hops (author -> relay -> receiver) in its own step and
one more hop a step after that: what the relay took in the end-of-step delivery after its
Relayed had gone goes out in its next one.
"""

from __future__ import annotations

import heapq
import itertools
import os
import time
from collections import Counter
from collections.abc import Callable
from typing import ClassVar

import numpy as np

from agents.core import AgentCore
from agents.rounds import RoundProtocol, play_rounds
from comms.base import Endpoint, host_id, process_dead
from comms.codec import MessageError, decode
from comms.links import Link, LinkLimits
from comms.messages import (
    BeliefRequest,
    BeliefState,
    Down,
    Hello,
    Intent,
    Likelihood,
    Observation,
    Plan,
    Rejoin,
    Relayed,
    Shutdown,
    Start,
    StepRecord,
    Telemetry,
)
from world.faults import Outages, cut_window
from world.telemetry import TelemetryRates, block_factor, coarse_belief

__all__ = ["AgentDown", "AgentRuntime", "RunAborted", "RunComplete"]

_NO_BELIEF = np.zeros((0, 0))    # a telemetry message without a belief
VIEWER_WAIT = 5.0                # [s] at the start, how long to wait for an expected viewer


class RunAborted(RuntimeError):
    """The run was shut down, or a peer stayed silent past the wait limit."""


class RunComplete(RunAborted):
    """The world ended the run before its last step (``run.stop_after_detection``)."""


class AgentDown(RuntimeError):
    """This agent is down from this step by the scenario's ``[faults]`` (in one process: the
    thread ends here, as a killed process would, and a new runtime rejoins later)."""


class AgentRuntime:
    """Runs one agent for a whole run over ``endpoint``."""

    def __init__(self, core: AgentCore, endpoint: Endpoint, limits: LinkLimits, seed: int,
                 wait_timeout: float = 120.0,
                 alive: Callable[[], bool] | None = None,
                 message_observer: Callable[[dict], None] | None = None,
                 start_step: int = 0, stop_when_down: bool = True,
                 rebuild: Callable[[int], AgentCore] | None = None,
                 telemetry: TelemetryRates | None = None, viewer: bool = False,
                 start_timeout: float | None = None) -> None:
        sc = core.scenario
        self.core = core
        self.ep = endpoint
        self.id = core.id
        self.m = sc.team.agents
        self.dt = sc.world.dt
        self.steps = sc.run.steps
        self.strategy = core.strategy
        self.links = {a: Link(limits, seed, a, self.id, cut=cut_window(sc, a, self.id))
                      for a in range(self.m) if a != self.id}
        self.has_cut = any(link.cut is not None for link in self.links.values())
        self.wait_timeout = wait_timeout
        # the wait for the world's start (default: wait_timeout): as long as the world waits
        # for the hellos when agents come from other hosts (run --local-agents: 10 min)
        self.start_timeout = wait_timeout if start_timeout is None else start_timeout
        self.alive = alive or (lambda: True)
        # heap of (deliver_at, src, seq, via, n, msg, gate, raw): via the relay (-1: sent
        # directly), n the order of arrival (a tie-break only), gate the step of the relay's
        # batch (deliverable once this agent has waited for that step's batches; -1: now)
        self.held: list = []
        self._arrivals = itertools.count()
        self.plans_sent: dict[tuple[int, int, int], bool] = {}   # (step, round, src) -> moved
        self.liks_sent: set[tuple[int, int]] = set()             # (step, src)
        self.observations: dict[int, Observation] = {}
        self.start: Start | None = None
        self.pose = None
        self.stats = {"sent_msgs": 0, "sent_bytes": 0, "delivered": 0}
        self.delivered_by_kind: Counter = Counter()   # what ``delivered`` counts, by kind
        # relaying (comms.relay; module docstring of the relay below)
        self.relay = sc.comms.relay
        self.relay_window = sc.comms.oosm_window
        self.relay_stats = {"relayed": 0, "relayed_in": 0, "relay_duplicates": 0}
        self.relay_s = 0.0                   # CPU time (this thread's) spent relaying
        self.relays_sent: set[tuple[int, int]] = set()   # (step, relay): its batch is here
        self.relay_open = -1                 # the last step whose batches have all come
        self.to_forward: list[tuple[float, int, int, bytes, int]] = []  # (t, src, seq, raw, step)
        self.taken: dict[tuple[int, int, int], int] = {}   # (src, seq, hash) -> its step
        self.copies: dict[bytes, tuple[int, object]] = {}  # raw -> (step, Envelope | reason)
        self.relay_tallies: list[tuple[int, int, dict]] = []   # (step, relay, link outcomes)
        self.relay_counted = dict.fromkeys(("team_msgs", "team_bytes", "lost", "out_of_range",
                                            "cut", "ok"), 0) | {"delay": 0.0}
        # link outcomes, filed by the simulated send time of the message: a step's record
        # counts what was sent before its end, however early a later message got here
        self.admissions: list[tuple[float, int, str, float]] = []
        self.pose_at: dict[int, np.ndarray] = {}
        self.last_seq: dict[int, int] = {}
        # step -> src -> what src announced for its plans of that step with its likelihood
        # of the step before, (recipients, plan round) (read from every one, lost or not)
        self.announced: dict[int, dict[int, tuple[tuple[int, ...] | None, int | None]]] = {}
        # optional: told of every team message this agent's links admit or drop (replays)
        self.message_observer = message_observer
        # telemetry for viewers (world/telemetry.py): published only while one listens
        self.telemetry = telemetry or TelemetryRates()
        self.telemetry_on = False
        self.viewer = viewer       # a recording viewer is on its way (run --record): wait
        # for it at Start
        self.telemetry_msgs: list[dict] = []
        self.telemetry_factor = block_factor(core.filter.belief.shape, self.telemetry.grid_max)
        self.complete = False                # the world ended the run (Shutdown "done")
        self.ahead = False                   # the core has work it can do while waiting
        self.ahead_s = 0.0
        # faults (world/faults.py): who is down when; a restarted agent starts at
        # ``start_step`` and drops every team message of an earlier step
        self.outages = Outages.of(sc)
        self.start_step = start_step
        self.stop_when_down = stop_when_down  # False over Zenoh: the orchestrator kills it
        self.rejoined: dict[int, int] = {}   # agent -> the step it rejoined at (Rejoin)
        self.rejoin: Rejoin | None = None    # this agent's own, when it is the restarted one
        self.belief_state: BeliefState | None = None
        self.snapshots: dict[int, np.ndarray] = {}    # step -> belief predicted to it
        self.requests: set[tuple[int, int]] = set()   # (agent, step) waiting for a snapshot
        # restarted after a crash (``rebuild``: its core for a rejoin step): the world names
        # the rejoin step; meanwhile it waits for its Rejoin
        self.rebuild = rebuild
        self.resync = rebuild is not None
        # the world's liveliness: (since, host, pid) when its token went (None: it is there)
        self.world_gone: tuple[float, str, int] | None = None
        self.world_tokens: set[tuple[str, int]] = set()
        self.host = host_id()
        self.partition_wait = sc.comms.partition_wait

    # --- messages ---------------------------------------------------------------------------
    def _send(self, dest, msg, t: float, count: bool = True) -> None:
        """Send ``msg``; count it in the log's figures unless it is bookkeeping whose size
        depends on the wall clock (the step record carries the rejected-message count)."""
        pos = None if self.pose is None else (float(self.pose[0]), float(self.pose[1]))
        size = self.ep.send(dest, msg, t, pos, side=not count)
        if count:
            self.stats["sent_msgs"] += 1
            self.stats["sent_bytes"] += size

    def _watch(self) -> None:
        """Liveliness: the world's process dead on this host (or gone from the network for
        ``comms.partition_wait`` seconds) ends this agent at once with a clear message."""
        for p in self.ep.presence():
            if p.node == "world":     # gone once no token of a world is left
                (self.world_tokens.add if p.alive else self.world_tokens.discard)(
                    (p.host, p.pid))
                self.world_gone = (None if self.world_tokens else
                                   (time.monotonic(), p.host, p.pid))
        if self.world_gone is not None:
            since, host, pid = self.world_gone
            if host == self.host and process_dead(pid):
                raise RunAborted(f"agent {self.id}: the world process ({pid}) died")
            if time.monotonic() - since > self.partition_wait:
                raise RunAborted(f"agent {self.id}: the world has been unreachable for "
                                 f"{self.partition_wait:.0f} s")

    def _pump(self, timeout: float) -> bool:
        """Receive one message and hand it to the handler of its kind; False if none came
        within ``timeout``. (Malformed or unauthenticated bytes never get here: the endpoint
        drops and counts them.)"""
        self._watch()
        env = self.ep.recv(timeout)
        if env is None:
            return False
        handler = self._HANDLERS.get(type(env.msg))
        if handler is not None:
            handler(self, env)
        return True

    def _drop(self, reason: str) -> None:
        self.ep.reasons[reason] += 1

    def _on_team(self, env) -> None:
        """A teammate's Plan or Likelihood: checked (a real agent, not down, not from before
        this agent's restart), noted as sent (the step clock reads every sent message,
        lost or not), then through the link model (:mod:`comms.links`) into the queue of
        messages held until their simulated delivery time."""
        msg, src = env.msg, env.src
        if not isinstance(src, int) or src not in self.links or msg.agent != src:
            self.ep.rejected += 1
            return self._drop("team message from a non-agent or a forged agent id")
        if self.outages.down(src, msg.step) or msg.step < self.start_step:
            # sent by a process about to be killed, or before this agent's restart
            return self._drop("team message of a down agent's step or before the restart")
        if isinstance(msg, Plan):
            self.plans_sent[(msg.step, msg.round, src)] = msg.moved
        else:
            self.liks_sent.add((msg.step, src))
            if msg.coordinate is not None or msg.plan_round is not None:
                self.announced.setdefault(msg.step + 1, {})[src] = (msg.coordinate,
                                                                    msg.plan_round)
        if env.seq <= self.last_seq.get(src, -1):
            self._drop("team message out of order")
        self.last_seq[src] = env.seq
        if self.relay and isinstance(msg, Likelihood) and env.raw is not None:
            self.copies[env.raw] = (msg.step, env)   # a relayed copy of it needs no check
        self._admit(env)

    def _admit(self, env) -> None:
        """The link from the sender decides the message's fate: delivered at a simulated
        time (queued), or lost, out of range or cut (counted, filed by its send time)."""
        src = env.src
        # the receiver's position when the message was sent (not when it got here)
        here = self.pose_at.get(int(env.time // self.dt), self.pose)
        mine = None if here is None else (float(here[0]), float(here[1]))
        link = self.links[src]
        lost, far, cut = link.lost, link.out_of_range, link.cut_count
        at = link.admit(env.time, env.size, env.pos, mine)
        if at is not None:
            heapq.heappush(self.held, (at, src, env.seq, -1, next(self._arrivals), env.msg,
                                       -1, env.raw))
            self.admissions.append((env.time, env.size, "ok", at - env.time))
            kind = "ok"
        else:
            kind = ("lost" if link.lost > lost else "out_of_range"
                    if link.out_of_range > far else "cut" if link.cut_count > cut
                    else "dropped")
            self.admissions.append((env.time, env.size, kind, 0.0))
        if self.message_observer is not None or self.telemetry_on:
            record = {"src": src, "dst": self.id, "msg": env.msg.KIND, "sent": env.time,
                      "delivered": at, "outcome": kind, "from": env.pos, "to": mine}
            if self.telemetry_on:
                self.telemetry_msgs.append(record)
            if self.message_observer is not None:
                self.message_observer(record | {"message": env.msg})

    # --- relaying (comms.relay) ------------------------------------------------------------
    #
    # Deterministic by construction: at the end of step k (once the step's likelihoods are
    # delivered, before it fuses them) every agent sends one Relayed message, empty or not,
    # holding each teammate likelihood its core took since its last one (the exact signed
    # bytes, with the simulated time it took it), and then waits, like for the likelihoods,
    # until every teammate's Relayed of step k is here. A copy goes through the link from
    # the relay with its own send time and size, and is delivered no earlier than this wait
    # (the gate), so what a copy does never depends on when its bytes physically came.

    def _on_relayed(self, env) -> None:
        """A teammate's relayed copies of step k: checked like any team message, noted as
        sent, then each copy through the link from the relay (the relay's and this agent's
        positions at step k) and, if the link delivers it, the author's own signature and
        message checked (once per distinct bytes) before it is queued."""
        t0 = time.thread_time()
        try:
            self._take_relayed(env)
        finally:
            self.relay_s += time.thread_time() - t0

    def _take_relayed(self, env) -> None:
        msg, src = env.msg, env.src
        if not self.relay:
            self.ep.rejected += 1
            return self._drop("relayed copies while comms.relay is off")
        if not isinstance(src, int) or src not in self.links or msg.agent != src:
            self.ep.rejected += 1
            return self._drop("team message from a non-agent or a forged agent id")
        if self.outages.down(src, msg.step) or msg.step < self.start_step:
            return self._drop("team message of a down agent's step or before the restart")
        if (msg.step, src) in self.relays_sent:
            self.ep.rejected += 1
            return self._drop("a second relay message of a step")
        self.relays_sent.add((msg.step, src))
        here = self.pose_at.get(msg.step, self.pose)
        mine = None if here is None else (float(here[0]), float(here[1]))
        link = self.links[src]
        # the copies' link outcomes, one tally per batch: step k + 1's record counts the
        # batches of steps up to k (all here by then), in (step, relay) order
        tally = dict.fromkeys(("team_msgs", "team_bytes", "lost", "out_of_range", "cut",
                               "ok"), 0) | {"delay": 0.0}
        self.relay_tallies.append((msg.step, src, tally))
        lost, far, cut = link.lost, link.out_of_range, link.cut_count
        times = link.admit_many([(t, len(data)) for t, data in msg.copies], env.pos, mine)
        tally.update(team_msgs=len(times), team_bytes=sum(len(d) for _, d in msg.copies),
                     lost=link.lost - lost, out_of_range=link.out_of_range - far,
                     cut=link.cut_count - cut)
        for (t, data), at in zip(msg.copies, times, strict=True):
            if at is None:
                continue
            tally["ok"] += 1
            tally["delay"] += at - t
            inner = self._relayed_copy(data, msg.step)
            if inner is None:
                continue
            heapq.heappush(self.held, (at, inner.src, inner.seq, src, next(self._arrivals),
                                       inner.msg, msg.step, data))
            if self.message_observer is not None or self.telemetry_on:
                record = {"src": src, "dst": self.id, "msg": "relayed", "author": inner.src,
                          "sent": t, "delivered": at, "outcome": "ok", "from": env.pos,
                          "to": mine}
                if self.telemetry_on:
                    self.telemetry_msgs.append(record)
                if self.message_observer is not None:
                    self.message_observer(record)

    def _relayed_copy(self, data: bytes, step: int):
        """The author's envelope of a relayed copy if it is a teammate's signed likelihood
        this agent may take, else None (a forgery or a malformed copy rejected and counted)."""
        hit = self.copies.get(data)
        if hit is None:
            try:
                env = decode(data, self.ep.key, self.ep.run)
            except MessageError as exc:
                env = f"relayed copy: {exc}"
            else:
                m = env.msg
                if not (isinstance(m, Likelihood) and isinstance(env.src, int)
                        and env.src == m.agent and 0 <= env.src < self.m):
                    env = "relayed copy that is not a teammate's likelihood"
            hit = self.copies[data] = (step, env)
        env = hit[1]
        if isinstance(env, str):
            self.ep.rejected += 1
            self._drop(env)
            return None
        if (env.src == self.id or self.outages.down(env.src, env.msg.step)
                or env.msg.step < self.start_step):
            self._drop("relayed copy of this agent's own, a down agent's or an earlier life's")
            return None
        return env

    def _take(self, src: int, seq: int, raw: bytes | None, msg, at: float) -> bool:
        """Relaying: is this likelihood the first copy of its bytes delivered here? (Then it
        is kept to be forwarded, once.) Copies are delivered in order of delivery time, so
        which copy counts is a function of simulated times alone."""
        key = (src, seq, hash(raw))
        if key in self.taken or src == self.id:
            self.relay_stats["relay_duplicates"] += 1
            return False
        self.taken[key] = msg.step
        if raw is not None:
            self.to_forward.append((at, src, seq, raw, msg.step))
        return True

    def _relay(self, k: int) -> None:
        """The end of step k, relaying: send this step's Relayed (what the core took since the
        last one and has not forwarded, oldest first; not what is too old for anyone's next
        fusion), wait for every teammate's, and hand the core what is due by then."""
        t0 = time.thread_time()
        t_end = (k + 1) * self.dt
        oldest = k - self.relay_window
        copies = sorted(c for c in self.to_forward if c[4] >= oldest)
        self.to_forward.clear()
        self._send("team", Relayed(step=k, agent=self.id,
                                   copies=tuple((t, raw) for t, _, _, raw, _ in copies)), t_end)
        self.relay_stats["relayed"] += len(copies)
        down = self.outages.down
        self.relay_s += time.thread_time() - t0
        self._wait(lambda: all((k, a) in self.relays_sent or down(a, k) for a in self.links),
                   f"the relays of step {k}")
        t0 = time.thread_time()
        self.relay_open = k
        self._deliver_until(t_end, before=(k + 1, 0))
        forget = oldest - 2          # nothing this old is forwarded or fused any more
        self.taken = {key: s for key, s in self.taken.items() if s >= forget}
        self.copies = {raw: hit for raw, hit in self.copies.items() if hit[0] >= forget}
        self.relay_s += time.thread_time() - t0

    def _on_observation(self, env) -> None:
        if env.msg.agent == self.id and env.src == "world":
            self.observations[env.msg.step] = env.msg

    def _on_start(self, env) -> None:
        if env.src == "world":
            self.start = env.msg

    def _on_rejoin(self, env) -> None:
        """The world says an agent plans again from a step (its pose, its donor)."""
        msg = env.msg
        if env.src != "world":
            return
        self.rejoined[msg.agent] = msg.step
        self.outages.back_at(msg.agent, msg.step)
        self.outages.donors[(msg.agent, msg.step)] = msg.donor   # the world's choice
        self.last_seq.pop(msg.agent, None)     # a new process counts from 0
        if msg.agent == self.id and (msg.step == self.start_step
                                     or (self.resync and self.rejoin is None)):
            self.rejoin = msg

    def _on_down(self, env) -> None:
        msg = env.msg
        if env.src != "world":
            return
        if msg.agent == self.id:
            raise RunAborted(f"agent {self.id}: declared down by the world from step "
                             f"{msg.step}")
        self.outages.crash(msg.agent, msg.step)

    def _on_belief_request(self, env) -> None:
        """A restarted teammate asks this agent, its donor, for its belief."""
        msg = env.msg
        if (isinstance(env.src, int) and env.src == msg.agent
                and (msg.agent, msg.step) in self.outages.donates_to(self.id)):
            self.requests.add((msg.agent, msg.step))
            self._serve_requests()

    def _on_belief_state(self, env) -> None:
        msg = env.msg
        if (msg.step == self.start_step and self.start_step > 0
                and env.src == self.outages.donor(self.id, msg.step) == msg.agent
                and msg.belief.shape == self.core.filter.belief.shape):
            self.belief_state = msg

    def _on_shutdown(self, env) -> None:
        """Only the world ends a run: a Shutdown from anyone else is dropped and counted."""
        if env.src != "world":
            return self._drop("shutdown from a sender that is not the world")
        if env.msg.reason == "done":
            raise RunComplete(f"agent {self.id}: the world ended the run")
        raise RunAborted(f"agent {self.id}: shut down by the world ({env.msg.reason})")

    #: the handler of each message kind an agent takes
    _HANDLERS: ClassVar[dict[type, Callable]] = {
        Plan: _on_team, Intent: _on_team, Likelihood: _on_team, Relayed: _on_relayed,
        Observation: _on_observation, Start: _on_start,
        Rejoin: _on_rejoin, Down: _on_down, BeliefRequest: _on_belief_request,
        BeliefState: _on_belief_state, Shutdown: _on_shutdown}

    def _serve_requests(self) -> None:
        """Send each restarted teammate that asked for it the belief kept for its rejoin
        (bookkeeping, not counted: how often it asks is a wall-clock matter)."""
        for agent, step in sorted(self.requests):
            if step in self.snapshots:
                self._send(agent, BeliefState(step=step, agent=self.id,
                                              belief=self.snapshots[step]),
                           step * self.dt, count=False)
                self.requests.discard((agent, step))

    def _wait(self, ready: Callable[[], bool], what: str) -> None:
        """Pump messages until ``ready()``; RunAborted after the wait limit. While nothing has
        arrived, the core's work that can be done ahead (:meth:`AgentCore.idle`) is done a
        batch at a time: it changes when the agent computes, never what."""
        deadline = time.monotonic() + self.wait_timeout
        while not ready():
            if time.monotonic() > deadline:
                raise RunAborted(f"agent {self.id}: waited {self.wait_timeout:.0f} s for {what}")
            if self.ahead:
                if self._pump(0.0):
                    continue
                t0 = time.perf_counter()
                self.ahead = self.core.idle()
                self.ahead_s += time.perf_counter() - t0
                continue
            if not self._pump(0.05) and not self.alive():
                raise RunAborted(f"agent {self.id}: the orchestrator is gone")

    def _comms_stats(self, until: float) -> dict:
        """Cumulative message figures of everything sent before simulated time ``until``."""
        sent = [a for a in self.admissions if a[0] < until - 1e-9]
        ok = [a for a in sent if a[2] == "ok"]
        stats = {**self.stats, "team_msgs": len(sent), "team_bytes": sum(a[1] for a in sent),
                 "lost": sum(a[2] == "lost" for a in sent),
                 "out_of_range": sum(a[2] == "out_of_range" for a in sent),
                 "delay_mean": round(sum(a[3] for a in ok) / len(ok), 9) if ok else 0.0}
        if self.has_cut:       # only where the scenario cuts a link: other logs stay as they were
            stats["cut"] = sum(a[2] == "cut" for a in sent)
        if self.relay:         # likewise, only where the scenario relays
            stats.update(self.relay_stats)
            self._count_relays(until)
            tot = self.relay_counted
            for key in ("team_msgs", "team_bytes", "lost", "out_of_range"):
                stats[key] += tot[key]
            if self.has_cut:
                stats["cut"] += tot["cut"]
            n_ok = len(ok) + tot["ok"]
            stats["delay_mean"] = (round((sum(a[3] for a in ok) + tot["delay"]) / n_ok, 9)
                                   if n_ok else 0.0)
        return stats

    def _count_relays(self, until: float) -> None:
        """Add the tallies of the batches decided before ``until`` to the running totals, in
        (step, relay) order (a batch of step s is decided at (s + 1) dt)."""
        due = sorted((s, a, i) for i, (s, a, _) in enumerate(self.relay_tallies)
                     if (s + 1) * self.dt < until - 1e-9)
        for _, _, i in due:
            for key, v in self.relay_tallies[i][2].items():
                self.relay_counted[key] += v
        done = {i for _, _, i in due}
        self.relay_tallies = [x for i, x in enumerate(self.relay_tallies) if i not in done]

    def _deliver_until(self, t: float, before: tuple[int, int] | None = None) -> None:
        """Hand the core every held message due by simulated time ``t``; with ``before`` =
        (step, round), not the plans of that round or a later one: a plan sent in round r
        is due at the round's own time over an ideal link, but cannot have been seen by
        anyone planning in round r (whether it has physically arrived yet is a wall-clock
        matter, so delivering it would make the run depend on the wall clock)."""
        later = []
        while self.held and self.held[0][0] <= t + 1e-9:
            item = heapq.heappop(self.held)
            at, src, seq, via, _, msg, gate, raw = item
            if ((before is not None and isinstance(msg, Plan)
                    and (msg.step, msg.round) >= before) or gate > self.relay_open):
                later.append(item)     # (a relayed copy: not before its batch's wait)
                continue
            if self.relay and isinstance(msg, Likelihood):
                if not self._take(src, seq, raw, msg, at):
                    continue
                self.relay_stats["relayed_in"] += via >= 0
            self.stats["delivered"] += 1
            self.delivered_by_kind[msg.KIND] += 1
            self.core.receive(msg)
        for item in later:
            heapq.heappush(self.held, item)

    def _send_plan(self, plan: Plan, t: float) -> None:
        """Send a plan to the strategy's recipients: to the team in one message when they
        are all the teammates, to each otherwise (none: the plan stays here)."""
        to = self.strategy.recipients(self.core.view())
        if not to:
            return
        if set(to) == set(self.links):
            self._send("team", plan, t)
        else:
            for a in to:
                self._send(a, plan, t)

    def _sends_to_me(self, k: int, src: int) -> bool:
        """Will ``src`` send its plans of step k to this agent?"""
        said = self.announced.get(k, {}).get(src)
        return self.strategy.sends_to(src, self.id, self.m, None if said is None else said[0],
                                      fresh=k == 0 or self.outages.rejoins_at(src, k))

    # --- the run ----------------------------------------------------------------------------
    def run(self) -> None:
        """Hello, wait for Start (or, restarted, for the Rejoin and the donor's belief), then
        every step; raises RunAborted on a shutdown, AgentDown where the faults say so."""
        try:
            if self.resync:
                # restarted after a crash: a Start (the run had not begun) or its Rejoin
                self._hello_until(lambda: self.start is not None or self.rejoin is not None,
                                  "no start or rejoin from the world", self.start_timeout)
                if self.rejoin is not None:
                    self.start_step = self.rejoin.step
                    self.core = self.rebuild(self.start_step)
                    self.strategy = self.core.strategy
                    for a in self.rejoin.down:
                        self.outages.crash(a, self.start_step)
            if self.start_step == 0:
                self._hello_until(lambda: self.start is not None, "no start from the world",
                                  self.start_timeout)
                if self.viewer:
                    # the world started once the viewer listened to it; this agent's own
                    # telemetry key learns of it a moment later (a wall-clock wait only)
                    until = time.monotonic() + VIEWER_WAIT
                    while not self.ep.telemetry_wanted() and time.monotonic() < until:
                        time.sleep(0.005)
                self.pose = np.asarray(self.start.poses[self.id], dtype=float)
                self.core.know_start(self.start.poses)
            if self.start_step > 0:
                # the run may end (run.stop_after_detection) before this agent is back
                self.ep.renumber(self.start_step)
                self._rejoin_start()
            for k in range(self.start_step, self.steps):
                if self.outages.down(self.id, k):
                    if self.stop_when_down:
                        raise AgentDown(f"agent {self.id}: down from step {k} ([faults])")
                    # over Zenoh the orchestrator kills this process now: wait for it
                    self._wait(lambda: False, "the orchestrator's kill ([faults])")
                self.step(k)
        except RunComplete:
            self.complete = True      # ended by the world after its last step: a normal end

    def _hello_until(self, ready: Callable[[], bool], what: str,
                     limit: float | None = None,
                     also: Callable[[], None] | None = None) -> None:
        """Say hello to the world (and do ``also``) every half second until ``ready()``: a
        hello sent before the world's subscription was up is lost, so it is repeated (the
        world ignores repeats); RunAborted after ``limit`` seconds (default: the wait limit)."""
        limit = self.wait_timeout if limit is None else limit
        deadline = time.monotonic() + limit
        while not ready():
            if time.monotonic() > deadline:
                raise RunAborted(f"agent {self.id}: {what} within {limit:.0f} s")
            # bookkeeping, not counted: how many hellos it takes is a wall-clock matter
            self.ep.send("world", Hello(agent=self.id, pid=os.getpid()), 0.0, side=True)
            if also is not None:
                also()
            until = time.monotonic() + 0.5
            while not ready() and time.monotonic() < until:
                if not self._pump(0.05) and not self.alive():
                    raise RunAborted(f"agent {self.id}: the orchestrator is gone")

    def _rejoin_start(self) -> None:
        """A restarted agent: wait for the world's Rejoin (its pose), ask the donor for its
        belief predicted to the rejoin step, and go on from there (world/faults.py)."""
        k = self.start_step
        self._hello_until(lambda: self.rejoin is not None,
                          f"no rejoin from the world for step {k}")
        self.pose = np.asarray(self.rejoin.pose, dtype=float)
        donor = self.outages.donor(self.id, k)
        if donor is not None:
            def ask() -> None:
                self.ep.send(donor, BeliefRequest(step=k, agent=self.id), k * self.dt,
                             side=True)
            self._hello_until(lambda: self.belief_state is not None,
                              f"no belief from agent {donor} for step {k}", also=ask)
            self.core.restore(self.belief_state.belief)

    def step(self, k: int) -> None:
        """One step of the timing model."""
        core, dt, m = self.core, self.dt, self.m
        t0 = k * dt
        wall0 = time.perf_counter()
        down = self.outages.down      # re-read in every wait: a teammate may crash
        for j in self.links:
            if self.outages.rejoins_at(j, k) and not down(j, k):   # nobody plans before it
                self._wait(lambda j=j: self.rejoined.get(j) == k or down(j, k),
                           f"agent {j}'s rejoin")
        self.strategy.hear(k, self.announced.get(k, {}))
        self.telemetry_on = self.ep.telemetry_wanted()
        if not self.telemetry_on:
            self.telemetry_msgs.clear()
        core.begin_step(k, self.pose)
        self.ahead = core.prepare(k)
        self.ahead_s = 0.0
        self.pose_at[k] = self.pose
        self.announced.pop(k - 1, None)
        protocol = RoundProtocol(self.strategy, m)

        def play(rnd: int) -> bool:
            """Round ``rnd``: deliver what is due, plan if named, send, wait for the plans
            sent to this agent; did any plan move?"""
            t_r = protocol.time(t0, dt, rnd)
            self._deliver_until(t_r, before=(k, rnd))
            planners = protocol.planners(rnd, lambda a: down(a, k))
            if self.id in planners:
                self._send_plan(core.plan_round(k, rnd), t_r)
            changed = self.id in planners and core.moved_last_round()
            others = protocol.waits_for(self.id, planners, lambda a: self._sends_to_me(k, a))
            if others:
                self._wait(lambda: all((k, rnd, a) in self.plans_sent or down(a, k)
                                       for a in others),
                           f"the plans of round {rnd} of step {k}")
                changed |= any(self.plans_sent.get((k, rnd, a), False) for a in others)
            return changed

        played = play_rounds(protocol, play)
        t_obs = t0 + 0.5 * dt
        self._send("world", core.control(k), t_obs)
        core.account(k)
        self._wait(lambda: k in self.observations, f"the observation of step {k}")
        obs = self.observations.pop(k)
        self._send("team", core.observe(obs), t_obs)
        self._wait(lambda: all((k, a) in self.liks_sent or down(a, k) for a in self.links),
                   f"the likelihoods of step {k}")
        self._deliver_until(t0 + dt, before=(k + 1, 0))
        if self.relay:
            self._relay(k)
        core.keep_posterior = self.telemetry_on and self.telemetry.belief_due(k, self.id, m)
        rec = core.finish_step(k)
        rec["comms"] = self._comms_stats(t0 + dt)
        rec["plan_rounds"] = played
        if k == self.start_step and k > 0:
            rec["rejoined"] = True            # this agent's first step after its restart
        # the belief predicted to k + 1, kept a few steps for a teammate that rejoins then
        self.snapshots[k + 1] = core.filter.belief.copy()
        self.snapshots.pop(k - 2, None)
        if self.requests:
            self._serve_requests()
        timing = dict(core.timing)
        timing["step_wall_s"] = time.perf_counter() - wall0
        timing["ahead_s"] = self.ahead_s
        timing["rejected"] = self.ep.rejected
        timing["delivered_by_kind"] = dict(self.delivered_by_kind)
        if self.relay:
            timing["relay_s"], self.relay_s = self.relay_s, 0.0
        self._send("world", StepRecord(step=k, agent=self.id, record=rec, timing=timing),
                   t0 + dt, count=False)
        if self.telemetry_on:
            self._publish_telemetry(k, t0 + dt)
        self.pose = np.asarray(obs.next_pose, dtype=float)

    def _publish_telemetry(self, k: int, t: float) -> None:
        """What a viewer shows of this agent's step k: the link records since the last one
        and, at its rate, its fused belief in blocks (world/telemetry.py). Read-only: it
        changes nothing the agent does."""
        post = self.core.posterior
        belief = (_NO_BELIEF if post is None
                  else coarse_belief(post, self.telemetry_factor))
        msgs, self.telemetry_msgs = self.telemetry_msgs, []
        self.ep.publish_telemetry(Telemetry(step=k, record={"agent": self.id, "messages": msgs},
                                            belief=belief, factor=self.telemetry_factor), t)
        self.core.posterior = None
