"""The live view as a user meets it: ``searchtrack run --live`` (world, agents and the viewer
as real processes over Zenoh on loopback), a test client speaking the Foxglove WebSocket
protocol to the viewer's server (``websockets``: the advertise / subscribe handshake, binary
message frames), every message decoded with foxglove-schemas-protobuf or json and checked
against the run's steps.jsonl; the team's log byte for byte that of the run without a view;
the recording equal, message for message, to the export of the finished run; ``searchtrack
watch --connect`` joining a team started elsewhere."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict

import pytest
from foxglove_read import check_against_log, decode, read_mcap, steps_log

from analysis.launch.orchestrator import free_port
from world.scenario import load_scenario

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

pytestmark = [pytest.mark.processes, pytest.mark.slow]

CLI = [sys.executable, "-m", "analysis.launch.cli"]
# the target's start known and a Gaussian prior around it: detections within 40 steps
TRACKED = ["--steps", "40", "--set", "target.prior=gaussian", "--set", "target.start=fixed"]


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client (protocol ``foxglove.sdk.v1`` / ``foxglove.websocket.v1``):
    subscribes to every channel the server advertises and keeps every message, decoded,
    until the server closes the connection."""

    def __init__(self, port: int, limit: float = 120.0) -> None:
        super().__init__(daemon=True)
        self.port, self.limit = port, limit
        self.raw: list[tuple[dict, int, bytes]] = []   # (channel, log time, payload)
        self.server_info: dict | None = None
        self.connected = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        deadline = time.monotonic() + self.limit
        try:
            while True:
                try:
                    ws = connect(f"ws://127.0.0.1:{self.port}", open_timeout=2,
                                 subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                 max_size=None)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
            self.connected.set()
            subs: dict[int, dict] = {}
            with ws:
                for raw in ws:
                    if isinstance(raw, str):
                        doc = json.loads(raw)
                        if doc["op"] == "serverInfo":
                            self.server_info = doc
                        elif doc["op"] == "advertise":
                            new = [{"id": len(subs) + i + 1, "channelId": c["id"]}
                                   for i, c in enumerate(doc["channels"])]
                            for s, c in zip(new, doc["channels"], strict=True):
                                subs[s["id"]] = c
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    elif raw[0] == 1:      # message data: sub id u32, log time u64, payload
                        sub, t_ns = struct.unpack_from("<IQ", raw, 1)
                        self.raw.append((subs[sub], t_ns, raw[13:]))   # decoded later
        except websockets.exceptions.ConnectionClosed:
            pass
        except BaseException as exc:       # reported by the test
            self.error = exc

    @property
    def msgs(self) -> dict[str, list]:
        """topic -> [(log time [ns], decoded message)], in the order they came."""
        out = defaultdict(list)
        for c, t_ns, payload in self.raw:
            out[c["topic"]].append((t_ns, decode(c["schemaName"], c["encoding"], payload)))
        return out


def _run(args, timeout=240.0):
    res = subprocess.run([*CLI, "run", "--no-plot", *args], capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, res.stdout + res.stderr
    return res


def test_a_live_view_over_websocket_shows_the_logged_run(tmp_path):
    """`run --live` on a free port: a Foxglove client connects and subscribes to every
    topic; every message it gets (poses, footprints, target, estimates, plans, beliefs
    summing to 1, detections at their steps, scalars) is what steps.jsonl logs; the log is
    byte for byte the one of the same run without a view; the recording made meanwhile is
    the export of the finished run, message for message."""
    port = free_port()
    client = FoxgloveClient(port)
    client.start()
    live, plain = tmp_path / "live", tmp_path / "plain"
    res = _run([*TRACKED, "--out", str(live), "--live", f"127.0.0.1:{port}",
                "--record", str(tmp_path / "live.mcap")])
    assert f"live view: ws://127.0.0.1:{port}" in res.stdout
    client.join(30)
    assert client.error is None, client.error
    assert client.server_info is not None and client.server_info["name"] == "searchtrack"
    sc = load_scenario(live / "config.toml")
    lines = steps_log(live)
    msgs = client.msgs
    checked = check_against_log(msgs, lines, sc)
    # the client was connected before the run began (the world waits for the viewer, which
    # starts its server first and takes the telemetry once its channels are there); a
    # subscription can still reach the server a moment after the first step's message:
    # every topic is seen from step 0 or 1 on, every step after that
    assert len(lines) == 40
    for topic in ("/tf", "/team/stats", "/scene/detections", "/scene/uavs", "/a0/stats",
                  "/a1/stats"):
        steps = [round(t * 1e-9) for t, _ in msgs[topic]]
        assert steps == list(range(steps[0], 40)) and steps[0] <= 1, topic
    for j in range(2):        # one belief a step, the agents in turn
        steps = [round(t * 1e-9) for t, _ in msgs[f"/a{j}/belief"]]
        assert steps == list(range(steps[0], 40, 2)) and steps[0] <= 3 and steps[0] % 2 == j
    assert checked["/events"] >= 1
    assert any(a["detected"] for line in lines for a in line["agents"])
    # the view changed nothing the team did
    _run([*TRACKED, "--out", str(plain)])
    assert (live / "steps.jsonl").read_bytes() == (plain / "steps.jsonl").read_bytes()
    # the recording is the export of the finished run, message for message
    ex = subprocess.run([*CLI, "export", str(live), "--mcap", str(tmp_path / "export.mcap")],
                        capture_output=True, text=True)
    assert ex.returncode == 0, ex.stderr
    rec, exp = _raw(tmp_path / "live.mcap"), _raw(tmp_path / "export.mcap")
    assert rec.keys() == exp.keys() and rec == exp


def _raw(path):
    from mcap.reader import make_reader

    out = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out[channel.topic].append((message.log_time, bytes(message.data)))
    return dict(out)


def test_watch_joins_a_team_started_elsewhere(tmp_path):
    """A team started with --listen (as for agents on other hosts); `searchtrack watch
    --connect` with the run's viewer.key joins it part-way, discovers the run, fetches its
    config from the world and records from the step it joined at; what it recorded is the
    logged run."""
    port = free_port()
    run_dir = tmp_path / "run"
    team = subprocess.Popen([*CLI, "run", "--no-plot", *TRACKED, "--steps", "150", "--out",
                             str(run_dir),
                             "--listen", f"tcp/127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (run_dir / "steps.jsonl").exists() or not (
                run_dir / "steps.jsonl").read_text().count("\n") >= 5:
            assert time.monotonic() < deadline and team.poll() is None
            time.sleep(0.05)
        watcher = subprocess.run(
            [*CLI, "watch", "--connect", f"tcp/127.0.0.1:{port}", "--no-server", "--record",
             str(tmp_path / "w.mcap"), "--key-file", str(run_dir / "viewer.key")],
            capture_output=True, text=True, timeout=180)
        assert watcher.returncode == 0, watcher.stdout + watcher.stderr
        assert "the run ended: done" in watcher.stdout
        assert team.wait(60) == 0
    finally:
        if team.poll() is None:
            team.kill()
    msgs = read_mcap(tmp_path / "w.mcap")
    lines = steps_log(run_dir)
    checked = check_against_log(msgs, lines, load_scenario(run_dir / "config.toml"))
    steps = sorted(round(t * 1e-9) for t, _ in msgs["/tf"])
    assert 5 <= steps[0] and steps[-1] == 149 and steps == list(range(steps[0], 150))
    assert checked["/team/stats"] == len(steps)


def test_a_viewer_that_cannot_serve_is_named(tmp_path):
    """The live view's port is taken: the viewer says so and exits; the run goes on without
    a view (exit 0) but stops at once when it was to record (exit 3), naming the viewer's
    log; no process is left behind."""
    import socket

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        res = _run(["--steps", "5", "--out", str(tmp_path / "a"), "--live",
                    f"127.0.0.1:{port}"])
        assert "the run goes on without a live view" in res.stdout
        assert "cannot start there" in (tmp_path / "a" / "logs" / "viewer.log").read_text()
        assert len(steps_log(tmp_path / "a")) == 5
        res = subprocess.run([*CLI, "run", "--no-plot", "--steps", "5", "--out",
                              str(tmp_path / "b"),
                              "--live", f"127.0.0.1:{port}", "--record",
                              str(tmp_path / "b.mcap")], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 3 and "nothing to record" in res.stdout, res.stdout
        # stopped by the orchestrator, not by the world's own wait for a viewer running out
        assert "no viewer listened" not in (tmp_path / "b" / "logs" / "world.log").read_text()
    finally:
        taken.close()


def test_bad_live_options_are_named_before_anything_starts(tmp_path):
    """--live with no port, --record over an existing file or not .mcap, --live in one
    process: exit 2, the option and what is allowed named; no run directory written."""
    (tmp_path / "old.mcap").write_bytes(b"x")
    cases = {("--live", "localhost"): "HOST:PORT",
             ("--record", str(tmp_path / "old.mcap")): "it exists",
             ("--record", str(tmp_path / "x.bag")): "ending in .mcap",
             ("--live", "127.0.0.1:8765", "--transport", "memory"): "--transport memory"}
    for args, text in cases.items():
        res = subprocess.run([*CLI, "run", "--steps", "2", "--out", str(tmp_path / "r"),
                              *args], capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and text in res.stderr, (args, res.stderr)
        assert not (tmp_path / "r" / "steps.jsonl").exists()
