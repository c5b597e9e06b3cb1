"""``searchtrack watch``: the viewer process of a live view (issue 24).

It joins a run's Zenoh network as one more client, takes the telemetry every member
publishes (the world's step and timing lines, each agent's link records and, at its rate,
its belief in blocks; :mod:`world.telemetry`), checks it like any message, assembles one
:class:`analysis.view.frames.Frame` per step and logs its topics
(:mod:`analysis.view.topics`) to a Foxglove WebSocket server (``--listen HOST:PORT``; open
Foxglove or Lichtblick, "Open connection", ``ws://HOST:PORT``) and/or an MCAP file
(``--record FILE``). ``searchtrack run --live`` / ``--record`` starts it beside the world
and the agents; ``searchtrack watch --connect ENDPOINT`` joins a team started elsewhere.

Why a process of its own: the view's work (protobuf encoding, the WebSocket clients) then
runs beside the team rather than in the world's loop, and the team needs no viewer's
library. The team cannot tell it is there, except that its members' telemetry publishers
now have a subscriber (they publish only then), and nothing it does reaches the run: it
sends nothing, and a member never waits for it (its telemetry is dropped rather than
queued if the viewer falls behind).

A step's frame goes out once its line and every agent's telemetry of the step are in, or
once the line two steps later is (an agent's telemetry lost: the frame goes without it,
counted in ``incomplete``). The viewer ends when the world's telemetry says the run ended,
or when the world's liveliness token goes.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import tomllib
from pathlib import Path

__all__ = ["DEFAULT_LIVE", "parse_listen", "watch_main"]

DEFAULT_LIVE = "127.0.0.1:8765"
# messages a WebSocket client may fall behind by before the server drops its oldest for it
# (about 20 s of a 2-UAV team at its pace; the team never waits for a client)
CLIENT_BACKLOG = 8192
END_GRACE = 2.0     # [s] after the run's end, how long the last steps' telemetry may trail
SERVER_LINGER = 0.5  # [s] the WebSocket server stays up after the last frame, for clients
# (in `run --live` behind the world's drawing of run.png, which takes longer)
NICE = 19           # the viewer's scheduling niceness (the lowest priority; 0: the team's own)


def parse_listen(text: str, what: str = "--live") -> tuple[str, int]:
    """(host, port) of ``HOST:PORT``; ValueError naming the option, the value and what is
    allowed."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{what} = {text!r}: HOST:PORT is allowed (e.g. {DEFAULT_LIVE}; port "
                         f"0..65535, 0 for any free port)")
    return host, int(port)


class _Assembler:
    """Telemetry in, frames out, in step order (module docstring)."""

    def __init__(self, scenario, rates) -> None:
        from analysis.view.frames import Belief, FrameBuilder

        self.Belief = Belief
        self.builder = FrameBuilder(scenario, rates)
        self.lines: dict[int, tuple[dict, dict]] = {}
        self.parts: dict[int, dict[int, tuple]] = {}
        self.next: int | None = None    # the next step to show (None: none seen yet; a
        # viewer that joins a running team starts at the first step line it gets)
        self.end: str | None = None
        self.steps_total: int | None = None
        self.incomplete = 0
        self.late = 0
        self.cell = scenario.grid.cell

    def take(self, env) -> None:
        msg = env.msg
        rec = msg.record
        if env.src == "world":
            if "line" in rec:
                line = rec["line"]
                if isinstance(line, dict) and line.get("step") == msg.step and (
                        self.next is None or msg.step >= self.next):
                    self.lines[msg.step] = (line, rec.get("timing") or {})
                    if self.next is None:
                        self.next = msg.step
            elif "end" in rec:
                self.end = str(rec["end"])
                self.steps_total = rec.get("steps")
        elif isinstance(env.src, int) and self.next is not None and msg.step < self.next:
            self.late += 1           # its step went out without it
        elif isinstance(env.src, int):
            belief = None
            if msg.belief.size:
                belief = self.Belief(msg.belief, self.cell * msg.factor, msg.factor)
            msgs = rec.get("messages") if isinstance(rec.get("messages"), list) else []
            self.parts.setdefault(msg.step, {})[env.src] = (belief, msgs)

    def ready(self, force: bool = False):
        """The frames that can go out now, in order (``force``: every step whose line is in,
        with whatever telemetry came)."""
        out = []
        if self.next is not None and self.next not in self.lines and self.lines and (
                min(self.lines) > self.next and force):
            self.next = min(self.lines)       # a step whose line never came (force)
        while self.next is not None and self.next in self.lines:
            k = self.next
            line, timing = self.lines[k]
            have = self.parts.get(k, {})
            want = {r["agent"] for r in line["agents"]}
            if not want <= set(have) and k + 2 not in self.lines and not force:
                break
            if not want <= set(have):
                self.incomplete += 1
            beliefs = {j: b for j, (b, _) in have.items() if b is not None}
            msgs = [m for _, ms in sorted(have.items()) for m in ms if isinstance(m, dict)]
            out.append(self.builder.frame(line, timing, beliefs, msgs))
            del self.lines[k]
            self.parts.pop(k, None)
            self.next += 1
        return out


def watch_main(connect: str, run_id: str | None = None, listen: str | None = DEFAULT_LIVE,
               record: str | Path | None = None, key_file: str | Path | None = None,
               zenoh_config: str | None = None, rates: str | None = None,
               wait: float = 30.0, printer=print, nice: int = NICE) -> int:
    """The viewer (module docstring): serve a Foxglove WebSocket on ``listen`` (None: no
    server) and/or record to ``record``; returns an exit code (0 the run ended and every
    frame went out, 2 bad input, 3 no run or no config found); ``nice``: the process lowers
    its priority by that much (:data:`NICE`)."""
    from analysis.launch.orchestrator import run_key
    from comms.zenoh_transport import TelemetryListener, make_config
    from world.scenario import ConfigError, scenario_from_dict
    from world.telemetry import TelemetryRates

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    if nice:
        # the team comes first: this process takes what CPU the team leaves (and catches up
        # from its queue), so that the view does not slow the run
        os.nice(nice)
    try:
        telemetry = TelemetryRates.parse(rates) if rates else TelemetryRates()
        host_port = parse_listen(listen, "--listen") if listen else None
    except ValueError as exc:
        printer(f"error: {exc}")
        return 2
    if host_port is None and record is None:
        printer("error: nothing to do: give --listen HOST:PORT and/or --record FILE.mcap")
        return 2
    if record is not None and Path(record).exists():
        printer(f"error: --record {record}: the file exists (a recording never overwrites)")
        return 2
    try:
        import foxglove
    except ImportError:
        printer("error: the live view needs the viz extra: pip install -e '.[viz]' "
                "(foxglove-sdk, mcap, rosbags)")
        return 2
    key = run_key(key_file)
    ctx = foxglove.Context()
    server = writer = None
    try:
        conf = make_config("client", connect=[connect], config_file=zenoh_config)
        listener = TelemetryListener(conf, key, run_id, discover=wait, subscribe=False)
    except ValueError as exc:
        printer(f"error: --connect {connect}: {exc}")
        return 3
    try:
        env = None
        deadline = time.monotonic() + wait
        while env is None and time.monotonic() < deadline:
            env = listener.query("config", timeout=2.0)
            if env is None or env.src != "world" or "config" not in env.msg.record:
                env = None
                time.sleep(0.2)
        if env is None:
            printer(f"error: run {listener.run}: the world served no config within {wait:.0f} s")
            return 3
        try:
            scenario = scenario_from_dict(tomllib.loads(env.msg.record["config"]))
        except (ConfigError, tomllib.TOMLDecodeError) as exc:
            printer(f"error: run {listener.run}: its config does not load here: {exc}")
            return 3
        from analysis.view.topics import FoxgloveTopics

        if record is not None:
            writer = foxglove.open_mcap(record, context=ctx)
            writer.write_metadata("searchtrack", {"run": listener.run,
                                                  "seed": str(scenario.seed),
                                                  "agents": str(scenario.team.agents),
                                                  "strategy": scenario.team.strategy})
        topics = FoxgloveTopics(scenario.team.agents, ctx)
        if host_port is not None:
            # after the channels: a client then gets them all at once (one it is told of while
            # they are being made may be refused its subscription); and before the telemetry,
            # so a port in use fails before the run hears of this viewer
            try:
                server = foxglove.start_server(name="searchtrack", host=host_port[0],
                                               port=host_port[1], context=ctx,
                                               message_backlog_size=CLIENT_BACKLOG)
            except Exception as exc:
                printer(f"error: --listen {listen}: the WebSocket server cannot start there: "
                        f"{exc}")
                return 2
            printer(f"live view of run {listener.run}: ws://{host_port[0]}:{server.port} "
                    f"(Foxglove or Lichtblick: Open connection; layout "
                    f"docs/foxglove/searchtrack.json)")
        if record is not None:
            printer(f"recording run {listener.run} to {record}")
        sys.stdout.flush()
        asm = _Assembler(scenario, telemetry)
        # only now that every channel is there: the run (waiting for a viewer) starts when
        # this subscription reaches it, and a client connected by then sees step 0
        listener.subscribe()
        frames = 0
        ended = None         # when the world said the run ended (the last telemetry may trail)
        while True:
            env = listener.recv(0.05 if ended else 0.2)
            if env is not None:
                asm.take(env)
            if asm.end is not None and ended is None:
                ended = time.monotonic()
            force = ended is not None and time.monotonic() > ended + END_GRACE
            for frame in asm.ready(force):
                topics.publish(frame)
                frames += 1
            if asm.end is not None and not asm.lines:
                break
            if env is None and listener.world_seen and not listener.world_up:
                asm.end = asm.end or "the world is gone"
                for frame in asm.ready(force=True):    # what came of the last steps
                    topics.publish(frame)
                    frames += 1
                break
        import resource

        use = resource.getrusage(resource.RUSAGE_SELF)
        printer(f"viewer: {use.ru_utime + use.ru_stime:.1f} CPU-s; "
                f"{frames} steps shown ({asm.incomplete} without some agent's "
                f"telemetry, {asm.late} came later), {listener.rejected} messages rejected; "
                f"the run ended: {asm.end}")
        return 0
    finally:
        if writer is not None:
            writer.close()
        if server is not None:
            # the server sends from its own threads: stopping it at once could cut off the
            # last step's messages to a client still reading them
            time.sleep(SERVER_LINGER)
            server.stop()
        listener.close()


