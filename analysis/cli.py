"""The ``searchtrack`` command line. All user-facing text lives here.

Subcommands:
  figures coupling --out DIR   the paper's Fig. 4 and 5 (I and Î for two scalar sensors)
  bench filter [--json FILE]   speed of the grid filter step
  config [--scenario FILE]     print the fully resolved scenario as TOML
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from world.scenario import ConfigError, Scenario, dump_scenario, load_scenario


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer >= 1")
    return value


def _cmd_figures_coupling(args: argparse.Namespace) -> int:
    from analysis.coupling_figures import CouplingSetup, write_coupling_figures

    setup = CouplingSetup(cells=args.cells, sigma=args.sigma, p_miss=args.p_miss)
    for path in write_coupling_figures(args.out, setup):
        print(f"wrote {path}")
    return 0


def _cmd_bench_filter(args: argparse.Namespace) -> int:
    from analysis.bench import bench_filter, format_filter_table, write_json

    result = bench_filter(sizes=tuple(args.sizes), batch=args.batch, repeats=args.repeats)
    print(format_filter_table(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    sys.stdout.write(dump_scenario(scenario))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``searchtrack``."""
    parser = argparse.ArgumentParser(
        prog="searchtrack",
        description="Cooperative search and tracking by a team of UAVs with bearing-only "
                    "cameras, minimising expected entropy over a receding horizon.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    figures = sub.add_parser("figures", help="reproduce the paper's figures")
    fsub = figures.add_subparsers(dest="figure", required=True, metavar="FIGURE")
    coupling = fsub.add_parser("coupling", help="Fig. 4 and 5: I(z1; z2) and its upper bound")
    coupling.add_argument("--out", type=Path, default=Path("results/coupling"),
                          help="output directory (default: results/coupling)")
    coupling.add_argument("--cells", type=_positive_int, default=400,
                          help="cells discretising x (default: 400)")
    coupling.add_argument("--sigma", type=float, default=0.5,
                          help="sensor noise std, units of x (default: 0.5)")
    coupling.add_argument("--p-miss", type=float, default=0.0,
                          help="probability of a missed detection (default: 0, as the paper)")
    coupling.set_defaults(func=_cmd_figures_coupling)

    bench = sub.add_parser("bench", help="benchmarks (print a table, optionally write JSON)")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    bfilter = bsub.add_parser("filter", help="grid filter predict + update + entropy step")
    bfilter.add_argument("--sizes", type=_positive_int, nargs="+", default=[128, 200, 256],
                         help="grid sides to time (default: 128 200 256)")
    bfilter.add_argument("--batch", type=_positive_int, default=64,
                         help="beliefs in the batched step (default: 64)")
    bfilter.add_argument("--repeats", type=_positive_int, default=7,
                         help="timed rounds per figure; the median is reported (default: 7)")
    bfilter.add_argument("--json", type=Path, help="also write the result as JSON here")
    bfilter.set_defaults(func=_cmd_bench_filter)

    config = sub.add_parser("config", help="print the fully resolved scenario as TOML")
    config.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    config.set_defaults(func=_cmd_config)
    return parser


def _check_ranges(args: argparse.Namespace) -> None:
    """Value checks argparse cannot express; raise ConfigError naming the option."""
    if getattr(args, "figure", None) == "coupling":
        if not (args.sigma > 0 and args.sigma < 1e3):
            raise ConfigError(f"--sigma = {args.sigma!r}: must be in (0, 1000)")
        if not 0.0 <= args.p_miss < 1.0:
            raise ConfigError(f"--p-miss = {args.p_miss!r}: must be in [0, 1)")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``searchtrack``; returns the exit code (2 for bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_ranges(args)
        return args.func(args)
    except ConfigError as exc:
        print(f"searchtrack: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
