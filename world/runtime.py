"""The world's loop: the :class:`WorldCore` behind a transport endpoint, and the run's log.

Each step: wait for every agent's control (a wall-clock deadline; a missing control keeps
that agent's previous one and is logged), step the world, send each agent its observation,
collect every agent's step record, and append one line to ``steps.jsonl`` (deterministic
content) and one to ``timings.jsonl`` (wall-clock figures), flushed at once: a run killed
at any moment leaves its log readable up to its last completed step. An agent down by the
scenario's ``[faults]`` (world/faults.py) is neither waited for nor sent anything: its UAV
flies its last plan, then a loiter turn, and the step's line lists it under ``down``.

A crash nobody planned is found by liveliness (:meth:`Endpoint.presence`): when an agent's
token goes and its process is dead on this host (or its token stays gone for
``comms.partition_wait`` seconds: another host, or a cut link), the world declares it down
from the first step it has no record of and tells the team (:class:`Down`). When its
restarted process says hello, the world names the next step as its rejoin step and tells
everyone, before the observation that lets them reach that step (:class:`Rejoin`).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from comms.base import Endpoint, host_id, process_dead
from comms.messages import (
    Control,
    Down,
    Hello,
    Rejoin,
    Shutdown,
    Start,
    StepRecord,
    Telemetry,
)
from world.core import WorldCore
from world.faults import Outages, loiter_control

__all__ = ["RESUME_LOG", "RunTimeout", "WorldRuntime", "read_complete_lines"]

RESUME_LOG = "steps.interrupted.jsonl"   # a run's log as it was when it stopped (--resume)


def read_complete_lines(path: Path) -> list[bytes]:
    """The complete lines of a JSONL log (a cut last line, as a killed run leaves it, is not
    one), without their newlines; [] if there is no file."""
    if not path.exists():
        return []
    data = path.read_bytes()
    return data[:data.rfind(b"\n") + 1].splitlines()


class WorldAborted(RuntimeError):
    """An agent stayed silent past the wait limit."""


class RunTimeout(WorldAborted):
    """The run's wall-clock limit (``deadline``) passed before its last step."""


class WorldRuntime:
    """Runs the world for a whole run over ``endpoint``; writes the logs into ``out``."""

    def __init__(self, world: WorldCore, endpoint: Endpoint, out: str | Path | None,
                 progress: Callable[[dict], None] | None = None, wait_timeout: float = 120.0,
                 alive: Callable[[], bool] | None = None,
                 expected: list[bytes] | None = None,
                 hello_timeout: float | None = None,
                 deadline: float | None = None, viewer_wait: float = 0.0) -> None:
        self.world = world
        self.sc = world.scenario
        self.ep = endpoint
        self.m = world.n_agents
        self.out = Path(out) if out is not None else None
        self.progress = progress
        self.wait_timeout = wait_timeout
        self.hello_timeout = wait_timeout if hello_timeout is None else hello_timeout
        self.deadline = deadline               # time.monotonic() by which the run must end
        self.alive = alive or (lambda: True)
        self.pids: dict[int, int] = {}
        self.controls: dict[tuple[int, int], float] = {}
        self.records: dict[tuple[int, int], StepRecord] = {}
        self.records_out: list[dict] = []
        self._delivered_bank: Counter = Counter()      # see delivered_by_kind
        self._delivered_last: dict[int, dict] = {}
        self.previous = {j: 0.0 for j in range(self.m)}
        self.missing_controls = 0
        self.started: Start | None = None
        self.outages = Outages.of(self.sc)
        self.last_plan: dict[int, tuple[int, list | None]] = {j: (0, None) for j in range(self.m)}
        self.rejoin_hello: set[int] = set()    # restarted agents that said hello
        # unplanned crashes: agent -> (since, host, pid) of a token that went; agents whose
        # restarted process said hello; the last step each agent sent its record of
        self.host = host_id()
        self.gone: dict[int, tuple[float, str, int]] = {}
        self.pending: set[int] = set()
        self.resynced: set[int] = set()   # agents whose process crashed and came back
        self.last_record: dict[int, int] = {}
        self.crashes: list[dict] = []
        self.planned: dict[int, int] = {}     # agent -> the pid [faults] kills (not a crash)
        self.step_now = -1
        self.start_time: float | None = None   # time.monotonic() when the run started
        self.loop_s: float | None = None       # wall time of the steps [s]
        # a resumed run: the interrupted log's lines, which the re-run must equal
        self.expected = expected or []
        # > 0: before its Start the world waits this long [s] for a viewer to listen to its
        # telemetry (``run --live`` / ``--record``: the view starts at step 0)
        self.viewer_wait = viewer_wait

    def _telemetry(self, step: int, record: dict, t: float) -> None:
        """Publish ``record`` for viewers if any listens (read-only: the run is unchanged)."""
        self.ep.publish_telemetry(Telemetry(step=max(step, 0), record=record,
                                            belief=np.zeros((0, 0))), t)

    def _watch(self) -> None:
        """Liveliness: note which agents' tokens went or came back, and declare down those
        whose process is dead here or whose token has been gone too long."""
        now = time.monotonic()
        for p in self.ep.presence():
            if not isinstance(p.node, int) or not 0 <= p.node < self.m:
                continue
            if p.alive:
                if p.pid == self.pids.get(p.node):
                    self.gone.pop(p.node, None)      # back after a cut link
            elif p.pid == self.pids.get(p.node) and p.pid != self.planned.get(p.node):
                self.gone.setdefault(p.node, (now, p.host, p.pid))
        if self.started is None:
            return                  # before the start a restarted process just says hello
        for j, (since, host, pid) in list(self.gone.items()):
            dead = host == self.host and process_dead(pid)
            if dead or now - since > self.sc.comms.partition_wait:
                del self.gone[j]
                self._crash(j, "its process died" if dead else
                            f"its token was gone for {now - since:.0f} s")

    def _crash(self, j: int, why: str) -> None:
        """Agent j crashed: down from the first step the world has no record of (it may have
        sent its control and likelihood of that step; the team keeps what it got)."""
        d = max(self.step_now, self.last_record.get(j, -1) + 1)
        if self.outages.crash(j, d):
            self.crashes.append({"agent": j, "from": d, "why": why,
                                 "wall_s": time.monotonic() - (self.start_time or 0.0)})
            self.ep.send("team", Down(step=d, agent=j), d * self.sc.world.dt, side=True)

    def _crash_entry(self, j: int) -> dict:
        """The latest crash of agent j (what the summary lists under ``crashes``)."""
        return next((c for c in reversed(self.crashes) if c["agent"] == j), {})

    def _pump(self, timeout: float) -> bool:
        self._watch()
        env = self.ep.recv(timeout)
        if env is None:
            return False
        msg, src = env.msg, env.src
        if not isinstance(src, int) or not 0 <= src < self.m:
            self.ep.rejected += 1
            self.ep.reasons["message to the world from a non-agent"] += 1
            return True
        if isinstance(msg, Hello) and msg.agent == src:
            restarted = self.pids.get(src, msg.pid) != msg.pid
            self.pids[src] = msg.pid
            back = self.outages.rejoins(src)
            if (back is not None and self.started is not None and self.step_now <= back
                    and (restarted or self.step_now >= self.outages.kill_at)):
                # the restarted process (a new pid; in one process, a hello once the outage
                # has begun: the first agent's hellos stop at the start): it rejoins at back
                self.rejoin_hello.add(src)
            elif self.started is not None and restarted:
                # a process that crashed (unplanned) is back: it rejoins at the next step
                self.gone.pop(src, None)
                if not self.outages.crashed(src):
                    self._crash(src, "a new process said hello")
                self.resynced.add(src)
                if src not in self.pending:
                    self.pending.add(src)
                    self._crash_entry(src)["hello_step"] = self.step_now
            elif self.started is not None and src not in self.resynced:
                # a repeated hello: the start may be lost (not to a crashed agent's new
                # process, which waits for its rejoin: a start would send it to step 0)
                self.ep.send(src, self.started, 0.0, side=True)
        elif isinstance(msg, Control | StepRecord) and self.outages.down(src, msg.step):
            # sent by a process about to be killed, or one declared down that is still there
            self.ep.reasons["control or record of a down agent's step"] += 1
            if self.outages.crashed(src):
                self.ep.send(src, Down(step=msg.step, agent=src), msg.step * self.sc.world.dt,
                             side=True)
        elif isinstance(msg, Control) and msg.agent == src:
            self.controls[(msg.step, src)] = msg.u
        elif isinstance(msg, StepRecord) and msg.agent == src:
            self.records[(msg.step, src)] = msg
            self.last_record[src] = max(msg.step, self.last_record.get(src, -1))
        else:
            self.ep.rejected += 1
            self.ep.reasons[f"unexpected {type(msg).__name__} from agent {src}"] += 1
        return True

    def _wait(self, ready: Callable[[], bool], what: str, limit: float) -> bool:
        deadline = time.monotonic() + limit
        while not ready():
            if time.monotonic() > deadline:
                return False
            if not self._pump(0.05) and not self.alive():
                raise WorldAborted(f"a peer is gone while waiting for {what}")
        return True

    def run(self) -> list[dict]:
        """The whole run; returns the per-step lines."""
        sc, m = self.sc, self.m
        poses = self.world.reset(sc.seed)
        if not self._wait(lambda: len(self.pids) == m, "hello", self.hello_timeout):
            raise WorldAborted(f"only agents {sorted(self.pids)} of {m} said hello within "
                               f"{self.hello_timeout:.0f} s")
        steps_f = timings_f = None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            steps_f = (self.out / "steps.jsonl").open("w")
            timings_f = (self.out / "timings.jsonl").open("w")
        if self.viewer_wait > 0 and not self._wait(self.ep.telemetry_wanted, "viewer",
                                                   self.viewer_wait):
            raise WorldAborted(f"no viewer listened to the telemetry within "
                               f"{self.viewer_wait:.0f} s (run --live / --record)")
        start_wall = time.perf_counter()
        self.start_time = time.monotonic()
        try:
            if self.outages.agent >= 0:
                self.planned[self.outages.agent] = self.pids[self.outages.agent]
            self.started = Start(poses=np.stack([poses[j] for j in range(m)]))
            self.ep.send("team", self.started, 0.0)
            first = None          # the step of the first detection
            live = self.outages.live   # re-read each time: an agent may crash mid-step
            k = -1
            for k in range(sc.run.steps):
                if self.deadline is not None and time.monotonic() > self.deadline:
                    raise RunTimeout(f"timeout at step {k}/{sc.run.steps}")
                wall0 = time.perf_counter()
                self.step_now = k
                for j in self.outages.live(k):
                    if self.outages.rejoins(j) == k:
                        self._rejoin(j, k)
                # restarted after a crash: back at the next step (no agent can be past the
                # start of this step, so everyone hears of it before it plans step k + 1)
                back = [j for j in sorted(self.pending) if k + 1 < sc.run.steps]
                for j in back:
                    self.pending.discard(j)
                    self.outages.back_at(j, k + 1)
                    self._crash_entry(j)["back"] = k + 1
                self._wait(lambda k=k: all((k, j) in self.controls for j in live(k)),
                           "controls", sc.comms.control_deadline)
                missing = [j for j in live(k) if (k, j) not in self.controls]
                self.missing_controls += len(missing)
                u = {j: self.controls.pop((k, j), self.previous[j]) for j in live(k)}
                for j in range(m):   # a down agent's UAV: its last plan, then a loiter turn
                    if j not in u:
                        u[j] = loiter_control(self.last_plan[j][1], self.last_plan[j][0], k,
                                              sc.uav.max_turn_rate)
                self.previous = dict(u)
                truth = self.world.truth()
                obs = self.world.step(u)
                t_obs = (k + 0.5) * sc.world.dt
                for j in back:
                    self._announce_rejoin(j, k + 1)
                for j in live(k):
                    self.ep.send(j, obs[j], t_obs)
                if not self._wait(lambda k=k: all((k, j) in self.records for j in live(k)),
                                  "step records", self.wait_timeout):
                    late = [j for j in live(k) if (k, j) not in self.records]
                    raise WorldAborted(f"no step record of step {k} from agents {late} within "
                                       f"{self.wait_timeout:.0f} s")
                recs = [self.records.pop((k, j)) for j in live(k)]
                self._count_deliveries(recs)
                down = [j for j in range(m) if j not in live(k)]
                for r in recs:
                    self.last_plan[r.agent] = (k, r.record.get("plan"))
                line = {"step": k, "target": truth["target"].tolist(),
                        "poses": truth["poses"].tolist(), "controls": [u[j] for j in range(m)],
                        "missing_controls": missing,
                        "rounds": max((r.record.get("rounds", 0) for r in recs), default=0),
                        "plan_rounds": max((r.record.get("plan_rounds", 0) for r in recs),
                                           default=0),
                        "agents": [r.record for r in recs]}
                if down:
                    line["down"] = down
                timing = {"step": k, "wall_s": time.perf_counter() - wall0,
                          "elapsed_s": time.perf_counter() - start_wall,
                          "world_rejected": self.ep.rejected,
                          "agents": [r.timing for r in recs]}
                self.records_out.append(line)
                text = json.dumps(line)
                if k < len(self.expected) and text.encode() != self.expected[k]:
                    raise WorldAborted(
                        f"resume: step {k} differs from the interrupted log, so the code or "
                        f"the run's config changed since it was written (the interrupted log "
                        f"is kept as {RESUME_LOG})")
                if steps_f is not None:
                    steps_f.write(text + "\n")
                    steps_f.flush()
                    timings_f.write(json.dumps(timing) + "\n")
                    timings_f.flush()
                if self.progress is not None:
                    self.progress(line | {"_timing": timing})
                self._telemetry(k, {"line": line, "timing": timing}, (k + 1) * sc.world.dt)
                if first is None and any(not np.isnan(obs[j].z) for j in live(k)):
                    first = k
                if (sc.run.stop_after_detection >= 0 and first is not None
                        and k >= first + sc.run.stop_after_detection):
                    break          # the run's job is done (run.stop_after_detection)
            self.ep.send("team", Shutdown(reason="done"), (k + 1) * sc.world.dt)
            self._telemetry(k, {"end": "done", "steps": len(self.records_out)},
                            (k + 1) * sc.world.dt)
            self.loop_s = time.perf_counter() - start_wall
        finally:
            if steps_f is not None:
                steps_f.close()
                timings_f.close()
        return self.records_out

    def _count_deliveries(self, recs: list) -> None:
        """Keep each agent's latest count of the team messages delivered to it, by kind (its
        step record's timing part: that count is not in the log); a restarted agent counts
        from zero again, so its earlier life's last count is banked."""
        for r in recs:
            counts = r.timing.get("delivered_by_kind", {})
            if r.record.get("rejoined") and r.agent in self._delivered_last:
                self._delivered_bank.update(self._delivered_last[r.agent])
            self._delivered_last[r.agent] = counts

    def delivered_by_kind(self) -> dict[str, int]:
        """Team messages delivered agent-to-agent over the run so far, by kind (relayed
        copies counted), summed over the agents and their lives (``summary.json``)."""
        total = Counter(self._delivered_bank)
        for counts in self._delivered_last.values():
            total.update(counts)
        return {kind: int(total[kind]) for kind in sorted(total)}

    def _rejoin(self, j: int, k: int) -> None:
        """Agent j is back at step k: wait for its restarted process's hello, then tell the
        team (the restarted agent's start, its teammates' barrier)."""
        if not self._wait(lambda: j in self.rejoin_hello, f"agent {j}'s restart",
                          self.wait_timeout):
            raise WorldAborted(f"agent {j} was not back for step {k} within "
                               f"{self.wait_timeout:.0f} s of its restart")
        self.ep.send("team", self._rejoin_message(j, k), k * self.sc.world.dt, side=True)

    def _rejoin_message(self, j: int, k: int) -> Rejoin:
        """Agent j plans again from step k: its pose at k, the donor the world names (the
        one every agent then uses) and the teammates still down then."""
        donor = self.outages.donor(j, k)
        self.outages.donors[(j, k)] = -1 if donor is None else donor
        return Rejoin(step=k, agent=j, pose=self.world.poses[j].copy(),
                      donor=self.outages.donors[(j, k)],
                      down=tuple(a for a in range(self.m)
                                 if a != j and self.outages.down(a, k)))

    def _announce_rejoin(self, j: int, k: int) -> None:
        """Agent j, restarted after a crash, plans again from step k: tell it and every agent
        up, each on its own key ahead of the observation that lets it reach step k."""
        msg = self._rejoin_message(j, k)
        for a in range(self.m):
            if a == j or not self.outages.down(a, k):
                self.ep.send(a, msg, k * self.sc.world.dt, side=True)

    def abort(self, reason: str) -> None:
        """Tell every agent to stop."""
        try:
            self.ep.send("team", Shutdown(reason=reason), 0.0)
            self._telemetry(self.step_now, {"end": reason}, 0.0)
        except Exception:
            pass

