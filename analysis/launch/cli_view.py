"""The ``searchtrack`` commands of the live view and the exports (issue 24): ``watch``,
``export`` and the checks of ``run --live`` / ``--record``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from world.scenario import ConfigError

__all__ = ["add_view", "check_view"]


def check_view(live: str | None, record: Path | None, transport: str) -> None:
    """``run --live`` / ``--record``: ConfigError naming what is wrong, before the run."""
    from analysis.launch.watch import parse_listen

    if transport != "zenoh":
        raise ConfigError(f"--live / --record: the live view reads the team's telemetry over "
                          f"Zenoh; --transport {transport} has none (export the run "
                          f"afterwards: searchtrack export RUN --mcap FILE)")
    if live is not None:
        try:
            parse_listen(live)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if record is not None and (record.exists() or record.suffix != ".mcap"):
        raise ConfigError(f"--record = {str(record)!r}: a new file ending in .mcap is "
                          f"allowed (" + ("it exists" if record.exists() else
                                          "another suffix") + ")")
    import importlib.util

    if importlib.util.find_spec("foxglove") is None:
        raise ConfigError("--live / --record need the viz extra: pip install -e '.[viz]' "
                          "(foxglove-sdk, mcap, rosbags), or make live")


def _cmd_watch(args: argparse.Namespace) -> int:
    from analysis.launch.watch import watch_main

    return watch_main(args.connect, args.run, None if args.no_server else args.listen,
                      args.record, args.key_file, args.zenoh_config, args.telemetry,
                      wait=args.wait, printer=lambda s: print(s, flush=True))


def _cmd_export(args: argparse.Namespace) -> int:
    from analysis.export import ExportError, export_run
    from analysis.replay import ReplayMismatch
    from world.telemetry import TelemetryRates

    try:
        rates = TelemetryRates.parse(args.telemetry)
        out = export_run(args.run, args.mcap, args.rosbag, rates, args.replay)
    except (ExportError, ValueError) as exc:
        raise ConfigError(str(exc)) from None
    except ReplayMismatch as exc:
        print(f"error: {args.run}: {exc}", file=sys.stderr)
        return 3
    except ImportError as exc:
        print(f"error: export needs the viz extra (pip install -e '.[viz]'): {exc}",
              file=sys.stderr)
        return 2
    for kind in ("mcap", "rosbag"):
        if kind in out:
            w = out[kind]
            print(f"wrote {w['path']}: {w['messages']} messages of {out['steps']} steps "
                  f"({w['s']:.1f} s; the frames took {out['frames_s']:.1f} s)")
    return 0


def add_view(sub) -> None:
    """``watch`` and ``export``: a run in Foxglove, MCAP files and ROS 2 bags (issue 24)."""
    watch = sub.add_parser("watch", help="a live view of a running team (a Foxglove WebSocket "
                           "server and/or an MCAP recording); `run --live` starts one itself")
    watch.add_argument("--connect", required=True, metavar="ENDPOINT",
                       help="the world's Zenoh endpoint, e.g. tcp/HOST:PORT (what `run "
                       "--listen` printed)")
    watch.add_argument("--run", metavar="ID", help="the run id (default: the one run whose "
                       "world is up there)")
    watch.add_argument("--listen", default="127.0.0.1:8765", metavar="HOST:PORT",
                       help="where the Foxglove WebSocket server listens (default "
                       "127.0.0.1:8765; 0.0.0.0:8765 for other hosts)")
    watch.add_argument("--no-server", action="store_true",
                       help="no WebSocket server (with --record: only record)")
    watch.add_argument("--record", type=Path, metavar="FILE.mcap",
                       help="also record the topics to this new MCAP file")
    watch.add_argument("--key-file", type=Path, metavar="FILE",
                       help="the run's viewer.key (written in the run directory), instead of "
                       "the SEARCHTRACK_KEY environment variable")
    watch.add_argument("--zenoh-config", help="a Zenoh JSON5 config for the session")
    watch.add_argument("--telemetry", metavar="GRID:EVERY",
                       help="the agents' telemetry rates (what their --telemetry says; "
                       "default 128:0)")
    watch.add_argument("--wait", type=float, default=30.0, metavar="S",
                       help="how long to wait for the run and its config (default 30 s)")
    watch.set_defaults(func=_cmd_watch)

    export = sub.add_parser("export", help="a finished run as an MCAP file (Foxglove) and/or "
                            "a ROS 2 bag (RViz 2, ros2 bag play): the live view's topics")
    export.add_argument("run", type=Path, help="a run directory")
    export.add_argument("--mcap", type=Path, metavar="FILE", help="the MCAP file to write")
    export.add_argument("--rosbag", type=Path, metavar="DIR",
                        help="the ROS 2 bag directory to write (MCAP storage)")
    export.add_argument("--telemetry", default="128:0", metavar="GRID:EVERY",
                        help="beliefs in blocks of at most GRID cells a side, every EVERY "
                        "steps per agent (0: every M steps, one agent's belief a step); "
                        "default 128:0, the live view's")
    export.add_argument("--replay", choices=("auto", "fast", "full"), default="auto",
                        help="how the beliefs the log does not hold are recomputed: fast "
                        "(one team filter, where every agent fused every likelihood in its "
                        "step), full (the run again), auto (fast where it applies)")
    export.set_defaults(func=_cmd_export)
