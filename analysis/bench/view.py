"""``searchtrack bench view``: what the live view costs the team, and how fast a run exports
(issue 24).

- *The live view's cost*: the same run over Zenoh without and with ``--live`` (the viewer
  process beside the team, a Foxglove WebSocket client connected and subscribed to every
  topic; with ``record``, also ``--record`` writing every message to an MCAP file, which
  makes the world wait for the viewer before its first step), in turn, ``pairs`` times per
  team size; the wall time of each (the whole command, start-up included), the ratio pair by
  pair and its median, and whether every live run's ``steps.jsonl`` is byte for byte the plain
  run's.
- *Exports*: a finished run of ``export_steps`` steps of the default scenario exported to MCAP
  and to a ROS 2 bag (the time of each, the frames included), then every message read back.

The client is a minimal one of the Foxglove WebSocket protocol (``websockets``, in the dev
extra): it subscribes to every channel advertised and counts what it gets.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["bench_view", "format_view_table"]


class _Client(threading.Thread):
    """Subscribes to every channel of the server on ``port`` and counts the messages."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.messages = 0
        self.bytes = 0

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        # the client stands for the user's Foxglove app: like the viewer (watch.NICE), at
        # the lowest priority, so that what is measured is the view's cost to the team
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        deadline = time.monotonic() + 120
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", open_timeout=2, max_size=None,
                             subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.05)
        n = 0
        try:
            with ws:
                for raw in ws:
                    if isinstance(raw, str):
                        doc = json.loads(raw)
                        if doc["op"] == "advertise":
                            subs = [{"id": n + i + 1, "channelId": c["id"]}
                                    for i, c in enumerate(doc["channels"])]
                            n += len(subs)
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    else:
                        self.messages += 1
                        self.bytes += len(raw)
        except ConnectionClosed:
            pass


def _one(sc, out: Path, live: bool, record: bool = False) -> tuple[float, dict]:
    from analysis.launch.orchestrator import free_port, run_distributed

    client = None
    kwargs = {}
    if live:
        port = free_port()
        client = _Client(port)
        client.start()
        kwargs = {"live": f"127.0.0.1:{port}"}
        if record:
            kwargs["record"] = out.with_suffix(".mcap")
    t0 = time.perf_counter()
    code, summary = run_distributed(sc, out, printer=lambda s: None, **kwargs)
    wall = time.perf_counter() - t0
    if code != 0:
        raise RuntimeError(f"the run in {out} failed with exit code {code}")
    info = {"wall_s": wall, "loop_s": summary["loop_s"]}
    if client is not None:
        client.join(30)
        mcap = out.with_suffix(".mcap")
        info |= {"client_messages": client.messages, "client_mb": client.bytes / 1e6,
                 "mcap_mb": mcap.stat().st_size / 1e6 if mcap.exists() else 0.0}
    return wall, info


def bench_view(teams: tuple[int, ...] = (2, 16), steps: tuple[int, ...] = (300, 40),
               pairs: int = 3, seed: int = 0, export_steps: int = 300,
               record: bool = False) -> dict:
    """The table's figures (module docstring): for each team size M (with its run length),
    ``pairs`` runs without and with the live view in turn; then the exports of one run."""
    from world.scenario import Scenario, with_overrides

    if len(steps) != len(teams):
        raise ValueError(f"steps = {steps!r}: one run length per team size {teams!r}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for m, k in zip(teams, steps, strict=True):
            sc = with_overrides(Scenario(), {"team.agents": m, "run.steps": k, "seed": seed})
            plain, live, ratios, same, infos = [], [], [], True, []
            _one(sc, tmp / f"warm{m}", False)                      # warm-up (kernels, cache)
            for i in range(pairs):
                a, _ = _one(sc, tmp / f"p{m}_{i}", False)
                b, info = _one(sc, tmp / f"l{m}_{i}", True, record)
                plain.append(a)
                live.append(b)
                ratios.append(b / a)
                infos.append(info)
                same &= ((tmp / f"p{m}_{i}" / "steps.jsonl").read_bytes()
                         == (tmp / f"l{m}_{i}" / "steps.jsonl").read_bytes())
            rows.append({"agents": m, "steps": k, "pairs": pairs, "record": record,
                         "plain_s": plain, "live_s": live, "ratio": ratios,
                         "plain_median_s": statistics.median(plain),
                         "live_median_s": statistics.median(live),
                         "ratio_median": statistics.median(ratios),
                         "ratio_min": min(ratios), "ratio_max": max(ratios),
                         "identical_logs": same,
                         "client_messages": statistics.median(i["client_messages"]
                                                              for i in infos),
                         "client_mb": statistics.median(i["client_mb"] for i in infos),
                         "mcap_mb": statistics.median(i["mcap_mb"] for i in infos)})
        export = _bench_export(tmp, export_steps, seed)
    return {"benchmark": "view", "rows": rows, "export": export, "cores": os.cpu_count()}


def _bench_export(tmp: Path, steps: int, seed: int) -> dict:
    """Export one default run of ``steps`` steps to MCAP and to a ROS 2 bag; read both back."""
    from analysis.export import export_run
    from analysis.launch.run import run_team
    from world.scenario import Scenario, with_overrides

    sc = with_overrides(Scenario(), {"run.steps": steps, "seed": seed})
    run_team(sc, tmp / "export", plot=False)
    t0 = time.perf_counter()
    mc = export_run(tmp / "export", mcap=tmp / "export.mcap")
    t_mcap = time.perf_counter() - t0
    t0 = time.perf_counter()
    rb = export_run(tmp / "export", rosbag=tmp / "export_rosbag")
    t_bag = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_mcap = _read_mcap(tmp / "export.mcap")
    t_read_mcap = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_bag = _read_bag(tmp / "export_rosbag")
    t_read_bag = time.perf_counter() - t0
    return {"steps": steps, "mcap_s": t_mcap, "rosbag_s": t_bag,
            "frames_s": mc["frames_s"], "mcap_messages": mc["mcap"]["messages"],
            "rosbag_messages": rb["rosbag"]["messages"], "mcap_read_messages": n_mcap,
            "rosbag_read_messages": n_bag, "mcap_read_s": t_read_mcap,
            "rosbag_read_s": t_read_bag,
            "mcap_mb": (tmp / "export.mcap").stat().st_size / 1e6}


def _read_mcap(path: Path) -> int:
    """Every message of an MCAP file decoded (protobuf or JSON); their number."""
    import importlib

    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data)
            else:
                name = schema.name.split(".", 1)[1]
                cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"),
                              name)
                cls().ParseFromString(message.data)
            n += 1
    return n


def _read_bag(path: Path) -> int:
    """Every message of a ROS 2 bag deserialised; their number."""
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def format_view_table(r: dict) -> str:
    """The benchmark's table."""
    rec = any(row.get("record") for row in r["rows"])
    lines = [f"the live view's cost ({r['cores']} cores): the whole command, without and with "
             f"--live (a client subscribed to every topic)" + (" and --record" if rec else "")
             + ", in turn",
             f"{'M':>3} {'steps':>6} {'plain [s]':>10} {'live [s]':>9} {'ratio':>6} "
             f"{'(min-max)':>12} {'same log':>9} {'client msgs':>12} {'MB':>6} {'MCAP MB':>8}"]
    for row in r["rows"]:
        lines.append(f"{row['agents']:>3} {row['steps']:>6} {row['plain_median_s']:>10.1f} "
                     f"{row['live_median_s']:>9.1f} {row['ratio_median']:>6.3f} "
                     f"{row['ratio_min']:>5.3f}-{row['ratio_max']:.3f} "
                     f"{row['identical_logs']!s:>9} {row['client_messages']:>12.0f} "
                     f"{row['client_mb']:>6.1f} {row['mcap_mb']:>8.1f}")
    e = r["export"]
    lines += ["", f"export of a {e['steps']}-step default run (frames included: "
                  f"{e['frames_s']:.2f} s)",
              f"  MCAP      {e['mcap_s']:.2f} s, {e['mcap_messages']} messages "
              f"({e['mcap_mb']:.1f} MB); read back and decoded: {e['mcap_read_messages']} in "
              f"{e['mcap_read_s']:.2f} s",
              f"  ROS 2 bag {e['rosbag_s']:.2f} s, {e['rosbag_messages']} messages; read back "
              f"and deserialised: {e['rosbag_read_messages']} in {e['rosbag_read_s']:.2f} s"]
    return "\n".join(lines)
