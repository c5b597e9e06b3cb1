"""The ``searchtrack`` command line. All user-facing text lives here.

Subcommands:
  run [options] --out DIR      run a team: a world process and one process per agent (Zenoh)
  sim [options] --out DIR      alias of `run --transport memory` (one process, threads)
  world / agent                the process shells that `run` starts
  figures coupling --out DIR   the paper's Fig. 4 and 5 (I and Î for two scalar sensors)
  figures planner --out DIR    Fig. 1, 3, 6-8 and the prediction-accuracy table
  figures streets --out DIR    a belief spreading along the streets vs the true vehicles
  bench filter [--json FILE]   speed of the grid filter step
  bench planner [--json FILE]  time per plan decision by horizon, speed-up, memory
  bench comms | run | study    comms layer vs raw Zenoh; whole runs; study throughput
  bench relay                  belief divergence under a comm range, relaying off and on
  study FILE / report DIR      many runs over factors, in parallel; their REPORT.md
  replay RUN / bound-check RUN animate a run; check the coupling bound step by step
  config [--scenario FILE]     print the fully resolved scenario as TOML
  watch / export RUN           the live Foxglove view; a run as MCAP or a ROS 2 bag
                               (their commands: cli_view.py; every command's examples and
                               the help's format: cli_help.py)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from agents.strategies.registry import COUPLINGS, entry, strategy_names
from analysis.launch.cli_help import format_all
from analysis.launch.cli_view import add_view, check_view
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


def _set_pairs(items: list[str]) -> dict:
    """``--set section.field=value`` items as overrides; the value is read as TOML (a number,
    true/false, a quoted or bare string)."""
    import tomllib

    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: must be section.field=value, e.g. "
                              f"--set planner.terminal=reach")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()          # a bare word: a string
        out[key.strip()] = value
    return out


def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario file (or the defaults) with the command-line overrides applied."""
    from world.scenario import with_overrides

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    pairs = {"team.agents": args.agents, "team.strategy": args.strategy,
             "team.coupling": args.coupling, "planner.horizon": args.horizon,
             "run.steps": args.steps, "seed": args.seed, "planner.budget": args.budget,
             "planner.samples": args.samples, "comms.latency": args.latency,
             "comms.jitter": args.jitter, "comms.bandwidth": args.bandwidth,
             "comms.loss": args.loss, "comms.comm_range": args.comm_range}
    overrides = {k: v for k, v in pairs.items() if v is not None}
    overrides.update(_set_pairs(getattr(args, "set", None) or []))
    names = {"team.agents": "--agents", "team.strategy": "--strategy",
             "team.coupling": "--coupling", "planner.horizon": "--horizon",
             "run.steps": "--steps", "seed": "--seed", "planner.budget": "--budget",
             "planner.samples": "--samples", "comms.latency": "--latency",
             "comms.jitter": "--jitter", "comms.bandwidth": "--bandwidth",
             "comms.loss": "--loss", "comms.comm_range": "--comm-range"}
    try:
        return with_overrides(scenario, overrides)
    except ConfigError as exc:
        text = str(exc)
        for key, flag in names.items():
            if text.startswith(key + " "):
                text = f"{flag} ({key})" + text[len(key):]
                break
        raise ConfigError(text) from None


_RUN_FILES = ("config.toml", "steps.jsonl", "summary.json", "timings.jsonl", "logs")


def _fresh_run_dir(out: Path | None, overwrite: bool, seed: int) -> Path:
    """Where a new run goes. ``out`` None: a new ``results/runs/<time>-s<seed>`` (and
    ``results/latest`` pointing to it). An ``out`` holding an earlier run is refused, naming
    it, unless ``overwrite`` (then it is cleared); one holding anything else is never
    cleared."""
    import shutil
    import time as time_mod

    if out is None:
        runs = Path("results") / "runs"
        stamp = time_mod.strftime("%Y%m%d-%H%M%S")
        out = runs / f"{stamp}-s{seed}"
        n = 1
        while out.exists():
            n += 1
            out = runs / f"{stamp}-s{seed}-{n}"
        out.mkdir(parents=True)
        latest = Path("results") / "latest"
        if latest.is_symlink() or not latest.exists():
            latest.unlink(missing_ok=True)
            latest.symlink_to(Path("runs") / out.name)
        return out
    if out.exists() and any(out.iterdir()):
        held = [f for f in _RUN_FILES if (out / f).exists()]
        if not held:
            raise ConfigError(f"--out {out}: the directory holds files that are not a run's; "
                              f"choose an empty or new directory")
        if not overwrite:
            raise ConfigError(f"--out {out}: holds an earlier run ({', '.join(held)}); choose "
                              f"another directory, or add --overwrite to replace it")
        shutil.rmtree(out)
    return out


_OPTION_FIELDS = {"agents": "team.agents", "strategy": "team.strategy",
                  "coupling": "team.coupling", "horizon": "planner.horizon",
                  "steps": "run.steps", "seed": "seed", "budget": "planner.budget",
                  "samples": "planner.samples", "latency": "comms.latency",
                  "jitter": "comms.jitter", "bandwidth": "comms.bandwidth",
                  "loss": "comms.loss", "comm_range": "comms.comm_range"}

_SCENARIO_OPTIONS = ("scenario", "agents", "strategy", "coupling", "horizon", "steps", "seed",
                     "budget", "samples", "latency", "jitter", "bandwidth", "loss",
                     "comm_range", "set")


def _cmd_run(args: argparse.Namespace) -> int:
    """``run`` and its alias ``sim`` (= ``run --transport memory``): one code path."""
    from analysis.launch.orchestrator import prepare_resume, run_distributed
    from analysis.launch.progress import Progress, final_line

    resume = getattr(args, "resume", None)
    if resume is not None:
        given = [f"--{k.replace('_', '-')}" for k in _SCENARIO_OPTIONS
                 if getattr(args, k, None) is not None]
        if given or args.out is not None:
            raise ConfigError(f"--resume {resume}: the run goes on with its own config.toml "
                              f"and directory; drop {', '.join(given) or '--out'}")
        scenario, done = prepare_resume(resume)
        args.out = resume
        if done is None:
            print(f"{resume}: the run is already complete; nothing to resume")
            return 0
        print(f"resume: re-running steps 0 .. {done - 1} of {resume} (each must equal the "
              f"interrupted log byte for byte), then going on from step {done}", flush=True)
    else:
        scenario = _scenario_from_args(args)
        args.out = _fresh_run_dir(args.out, args.overwrite, scenario.seed)
    transport = "memory" if args.command == "sim" else (args.transport
                                                         or scenario.comms.transport)
    progress = Progress(scenario.run.steps, scenario.world.dt)
    live, record = getattr(args, "live", None), getattr(args, "record", None)
    if live is not None or record is not None:
        check_view(live, record, transport)

    if transport == "memory":
        # the team's modules only here: the orchestrator of `run` imports none of them
        from analysis.launch.run import run_team
        from world.runtime import RunTimeout

        try:
            summary = run_team(scenario, args.out, progress=progress,
                               resume=resume is not None, timeout=args.timeout,
                               plot=not args.no_plot)
            code = 0
        except RunTimeout as exc:
            print(f"error: {exc} (--timeout {args.timeout:g} s); the log is complete up to "
                  f"the step before", file=sys.stderr)
            summary, code = None, 4
    else:
        code, summary = run_distributed(scenario, args.out, timeout=args.timeout,
                                        printer=lambda s: print(s, flush=True),
                                        zenoh_config=args.zenoh_config,
                                        restart=args.restart, resume=resume is not None,
                                        listen=args.listen, local_agents=args.local_agents,
                                        tls=args.tls, live=args.live, record=args.record,
                                        plot=not args.no_plot, executor=args.executor)
    if summary is not None:
        print(final_line(summary, args.out, transport))
    return code


EXIT_RUNS_FAILED = 3     # `study`: some of its runs failed


def _cmd_study(args: argparse.Namespace) -> int:
    from analysis.launch.study import load_study, run_study

    study = load_study(args.file)
    pairs = _set_pairs(args.set or [])
    if pairs:
        import dataclasses

        from world.scenario import with_overrides

        factors = set(study.factors) | {k for d in study.designs.values() for k in d}
        clash = sorted(set(pairs) & factors)
        if clash:
            raise ConfigError(f"--set {clash[0]}: a factor of this study (its values come "
                              f"from the study file); --set changes the base only")
        study = dataclasses.replace(study, base=with_overrides(study.base, pairs))
    out = args.out or Path("results") / "studies" / study.name
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers = {args.workers}: must be an integer >= 1")

    def progress(done: int, total: int, failed: int, left: float) -> None:
        print(f"runs {done}/{total} done, {failed} failed, {left:6.0f} s left", flush=True)

    rows = run_study(study, out, args.workers, args.transport, progress, args.executor)
    failed = sum(r["status"] != "ok" for r in rows)
    print(f"wrote {out}/runs.csv and steps.csv: {len(rows)} runs, {failed} failed")
    if failed:
        print(f"error: {failed} of {len(rows)} runs failed (each run's error.txt under "
              f"{out}/runs says why; the others are kept, and a rerun resumes)",
              file=sys.stderr)
        return EXIT_RUNS_FAILED
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from analysis.report import check_docs, write_report

    if not (args.dir / "runs.csv").exists():
        raise ConfigError(f"{str(args.dir)!r} holds no runs.csv: run `searchtrack study` first")
    if args.docs is None:
        print(f"wrote {write_report(args.dir)}")
        return 0
    if not args.docs.is_file():
        raise ConfigError(f"--docs = {str(args.docs)!r}: not a file (a page quoting the "
                          f"study's tables between <!-- report: STUDY:NAME --> markers)")
    problems = check_docs(args.dir, args.docs)
    for line in problems:
        print(line, file=sys.stderr)
    print(f"{args.docs}: {'differs from' if problems else 'agrees with'} {args.dir}")
    return 1 if problems else 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from analysis.replay import replay

    if not (args.run / "config.toml").exists():
        raise ConfigError(f"{str(args.run)!r} is not a run directory (no config.toml)")
    if args.every < 1:
        raise ConfigError(f"--every = {args.every}: must be an integer >= 1")
    frames = replay(args.run, args.gif, every=args.every)
    print(f"wrote {args.gif}: {frames} frames")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from analysis.launch.orchestrator import tail_jsonl
    from analysis.plots import plot_run

    for name in ("config.toml", "steps.jsonl"):
        if not (args.run / name).exists():
            raise ConfigError(f"{str(args.run)!r} is not a run directory (no {name})")
    scenario = load_scenario(args.run / "config.toml")
    lines, _ = tail_jsonl(args.run / "steps.jsonl")    # a killed run's cut last line: left out
    out = args.out or args.run / "run.png"
    plot_run(scenario, lines, out)
    print(f"wrote {out}")
    return 0


def _cmd_bound_check(args: argparse.Namespace) -> int:
    from analysis.boundcheck import bound_check

    if not (args.run / "config.toml").exists():
        raise ConfigError(f"{str(args.run)!r} is not a run directory (no config.toml)")
    res = bound_check(args.run, every=args.every)
    for r in res["rows"]:
        print(f"step {r['step']:>4}: J independent {r['J_independent']:8.3f}  J full "
              f"{r['J_full']:8.3f}  gap {r['gap']:+7.3f}  bound {r['bound']:7.3f}  "
              f"{'ok' if r['within'] else 'GAP ABOVE BOUND'}")
    print(f"gap <= bound at {100 * res['fraction_within']:.0f} % of {res['steps']} steps; "
          f"wrote {args.run / 'bound_check.json'}")
    return 0


def _cmd_world(args: argparse.Namespace) -> int:
    from analysis.launch.processes import world_main

    return world_main(args.config, args.run_id, args.listen, args.out, args.zenoh_config,
                      plot=not args.no_plot, expect=args.expect,
                      hello_timeout=args.hello_timeout, tls=args.tls,
                      viewer_wait=args.viewer_wait)


def _cmd_agent(args: argparse.Namespace) -> int:
    from analysis.launch.processes import agent_main
    from world.telemetry import TelemetryRates

    try:
        rates = TelemetryRates.parse(args.telemetry)
    except ValueError as exc:
        raise ConfigError(f"--telemetry: {exc}") from None
    return agent_main(args.id, args.config, args.run_id, args.connect, args.zenoh_config,
                      rejoin=args.rejoin, resync=args.resync, key_file=args.key_file,
                      tls=args.tls, telemetry=rates, viewer=args.viewer,
                      start_timeout=args.start_timeout)


def _cmd_figures_planner(args: argparse.Namespace) -> int:
    from analysis.planner_figures import format_accuracy, write_planner_figures

    res = write_planner_figures(args.out, seeds=args.seeds, steps=args.steps,
                                progress=lambda s: print(f"seed {s} done", flush=True))
    print(format_accuracy(res["accuracy"]))
    print(f"wrote {args.out}")
    return 0


_STREETS = Path(__file__).resolve().parents[2] / "scenarios" / "streets.toml"


def _cmd_figures_streets(args: argparse.Namespace) -> int:
    from analysis.street_figures import write_street_figures

    if args.wide_q < 0:
        raise ConfigError(f"--wide-q = {args.wide_q!r} m^2: must be >= 0 (0: no wider walk)")
    if args.filter_seeds < 0:
        raise ConfigError(f"--filter-seeds = {args.filter_seeds!r}: must be >= 0")
    res = write_street_figures(load_scenario(args.scenario), args.out, vehicles=args.vehicles,
                               wide_q=args.wide_q or None)
    print(f"{'t [s]':>6} " + " ".join(f"{name + ' in 95 %':>24}" for name in res["scores"]))
    for i, t in enumerate(res["times"]):
        print(f"{t * res['dt']:6g} " + " ".join(f"{100 * sc['in_95'][i]:23.1f}%"
                                               for sc in res["scores"].values()))
    print(f"wrote {args.out / 'streets_spread.png'} and streets_spread.json")
    if args.filter_seeds:
        import json

        from analysis.street_filters import compare_filters, format_table

        result = compare_filters(load_scenario(args.scenario), seeds=range(args.filter_seeds))
        print(format_table(result))
        (args.out / "street_filters.json").write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out / 'street_filters.json'}")
    return 0


# bench name -> (function, table formatter, keyword arguments from the options)
_BENCHES = {
    "filter": ("bench_filter", "format_filter_table",
               lambda a: {"sizes": tuple(a.sizes), "batch": a.batch, "repeats": a.repeats}),
    "planner": ("bench_planner", "format_planner_table",
                lambda a: {"horizons": tuple(a.horizons), "decisions": a.decisions,
                           "mcts_horizons": tuple(a.mcts_horizons)}),
    "comms": ("bench_comms", "format_comms_table",
              lambda a: {"messages": a.messages, "pings": a.pings}),
    "liveliness": ("bench_liveliness", "format_liveliness_table",
                   lambda a: {"kills": a.kills}),
    "run": ("bench_run", "format_run_table",
            lambda a: {"teams": tuple(a.agents), "steps": a.steps, "sizes": tuple(a.sizes),
                       "predictions": not a.no_predictions}),
    "study": ("bench_study", "format_study_table",
              lambda a: {"study_file": a.study, "runs": a.runs, "workers": tuple(a.workers),
                         "transports": tuple(a.transports)}),
    "chaos": ("bench_chaos", "format_chaos_table",
              lambda a: {"agents": a.agents, "steps": a.steps, "every": a.every,
                         "seed": a.seed, "out": a.out}),
    "relay": ("bench_relay", "format_relay_table",
              lambda a: {"agents": a.agents, "size": a.size, "cell": a.cell,
                         "comm_range": a.comm_range, "steps": a.steps, "seed": a.seed,
                         "formation": a.formation}),
    "cluster": ("bench_cluster", "format_cluster_table",
                lambda a: {"agents": a.agents, "steps": a.steps, "pairs": a.pairs,
                           "executor": a.executor, "workers": a.workers}),
    "view": ("bench_view", "format_view_table",
             lambda a: {"teams": tuple(a.agents), "steps": tuple(a.steps), "pairs": a.pairs,
                        "export_steps": a.export_steps, "record": a.record}),
}


def _cmd_bench(args: argparse.Namespace) -> int:
    """Run one benchmark, print its table, optionally write its JSON."""
    from analysis import bench

    fn, fmt, kwargs = _BENCHES[args.bench]
    result = getattr(bench, fn)(**kwargs(args))
    print(getattr(bench, fmt)(result))
    if args.json:
        bench.write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def _cmd_keys(args: argparse.Namespace) -> int:
    from comms.certs import make_certificates

    written = make_certificates(args.out, args.agents, args.host)
    print(f"wrote to {args.out}: {', '.join(p.name for p in written.values())} (and their "
          f".key files, mode 600; ca.key signs more certificates, keep it here)")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    pairs = _set_pairs(args.set or [])
    if pairs:
        from world.scenario import with_overrides

        scenario = with_overrides(scenario, pairs)
    sys.stdout.write(dump_scenario(scenario))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``searchtrack``: one function below adds each group of
    commands."""
    parser = argparse.ArgumentParser(
        prog="searchtrack",
        description="Cooperative search and tracking by a team of UAVs with bearing-only "
                    "cameras, minimising expected entropy over a receding horizon.")
    from analysis.launch.provenance import package_version

    parser.add_argument("--version", action="version",
                        version=f"searchtrack {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_figures(sub)
    _add_run(sub)
    _add_study(sub)
    _add_run_tools(sub)
    add_view(sub)
    _add_processes(sub)
    _add_bench(sub)
    _add_keys_and_config(sub)
    format_all(parser)
    return parser


def _add_figures(sub) -> None:
    """``figures coupling`` and ``figures planner``: the paper's figures."""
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
    planner = fsub.add_parser("planner", help="Fig. 1, 3, 6-8 and prediction_accuracy.json")
    planner.add_argument("--out", type=Path, default=Path("results/planner"),
                         help="output directory (default: results/planner)")
    planner.add_argument("--seeds", type=_positive_int, default=10,
                         help="seeds of the Fig. 6-8 runs (default: 10)")
    planner.add_argument("--steps", type=_positive_int, default=40,
                         help="steps of each Fig. 6-8 run (default: 40)")
    planner.set_defaults(func=_cmd_figures_planner)
    streets = fsub.add_parser("streets", help="a belief spreading along the streets after a "
                              "sighting, against the true vehicles (streets_spread.png)")
    streets.add_argument("--scenario", type=Path, default=_STREETS,
                         help="the street scenario (default: scenarios/streets.toml)")
    streets.add_argument("--out", type=Path, default=Path("results/streets"),
                         help="output directory (default: results/streets)")
    streets.add_argument("--vehicles", type=_positive_int, default=2000,
                         help="simulated true vehicles (default: 2000)")
    streets.add_argument("--wide-q", type=float, default=400.0,
                         help="variance per step [m^2] of the wider walk on the streets "
                         "shown too (default: 400; 0: leave it out)")
    streets.add_argument("--filter-seeds", type=int, default=0, metavar="N",
                         help="also replay N seeds of team runs through the street filter, "
                         "the free walk and a particle filter of the true vehicle model "
                         "(street_filters.json; about 12 s a seed; default: 0, skip)")
    streets.set_defaults(func=_cmd_figures_streets)


def _add_scenario_options(cmd) -> None:
    """The options of ``run`` and ``sim`` that set a scenario field; each one's help shows
    the built-in value (the scenario file's, when one is given, wins over it)."""
    cmd.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    cmd.add_argument("--agents", type=int, help="number of UAVs M")
    cmd.add_argument("--strategy", choices=strategy_names(),
                     help="cooperation strategy: " + "; ".join(
                         f"{e.name}: {e.summary}" for e in map(entry, strategy_names())))
    cmd.add_argument("--coupling", choices=COUPLINGS,
                     help="how an agent's cost accounts for its teammates (the strategy's "
                     "own when left out)")
    cmd.add_argument("--horizon", type=int, help="N: plans of N + 1 turn rates")
    cmd.add_argument("--steps", type=int, help="steps K to simulate")
    cmd.add_argument("--seed", type=int, help="the run's seed")
    cmd.add_argument("--budget", type=int, help="cost evaluations per plan decision")
    cmd.add_argument("--samples", type=int, help="sampled histories per sensor")
    cmd.add_argument("--latency", type=float, help="link latency [s]")
    cmd.add_argument("--jitter", type=float, help="link jitter [s]")
    cmd.add_argument("--bandwidth", type=float, help="link bandwidth [bytes/s], 0 = no cap")
    cmd.add_argument("--loss", type=float, help="message loss probability")
    cmd.add_argument("--comm-range", type=float, help="communication range [m], 0 = any")
    base = Scenario()
    for action in cmd._actions:      # the scenario's own value is these options' default
        key = _OPTION_FIELDS.get(action.dest)
        if key is not None:
            section, _, fname = key.rpartition(".")
            value = getattr(getattr(base, section), fname) if section else \
                getattr(base, fname)
            action.help = f"{action.help or key} (default: the scenario's {key}; " \
                          f"built in: {value})"


def _add_run(sub) -> None:
    """``run`` and ``sim``: a team, with the scenario options."""
    for name, text in (("run", "run a team: the world and one process per agent over Zenoh "
                                "(or --transport memory)"),
                       ("sim", "alias of `run --transport memory`: the team in one process")):
        cmd = sub.add_parser(name, help=text)
        _add_scenario_options(cmd)
        cmd.add_argument("--resume", type=Path, metavar="DIR",
                         help="continue an interrupted run (its world died, or it was killed) "
                         "from its own config.toml: the completed steps are re-run and checked "
                         "against its log, then the run goes on")
        cmd.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                         help="any scenario field, e.g. --set target.prior=lkp (repeatable; "
                              "`searchtrack config` lists them)")
        cmd.add_argument("--timeout", type=float,
                         help="wall-clock limit [s]: past it the run stops (exit 4), its log "
                         "kept")
        if name == "run":
            cmd.add_argument("--transport", choices=("zenoh", "memory"),
                             help="default: the scenario's comms.transport (zenoh)")
            cmd.add_argument("--zenoh-config", help="a Zenoh JSON5 config for every session")
            cmd.add_argument("--listen", metavar="tcp/ADDR:PORT",
                             help="the world's endpoint, for agents on other hosts (default: "
                             "a free port on 127.0.0.1)")
            cmd.add_argument("--tls", type=Path, metavar="DIR",
                             help="every session over mutual TLS with the run's certificates "
                             "in DIR (make them with searchtrack keys); endpoints tls/ADDR:PORT")
            cmd.add_argument("--local-agents", type=int, metavar="K",
                             help="start agents 0 .. K-1 here and print the command for each "
                             "of the others, to run on another host (default: all here); "
                             "with --executor, the others run on the Dask workers (default: "
                             "none here)")
            cmd.add_argument("--executor", metavar="dask://HOST:PORT",
                             help="run the agents on the workers of this Dask cluster, each "
                             "its own process started by a task (docs/cluster.md); the world "
                             "here, on --listen or this host's address towards the scheduler")
            cmd.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                             help="a live view for Foxglove or Lichtblick: a WebSocket server "
                             "on HOST:PORT (default 127.0.0.1:8765), the layout in "
                             "docs/foxglove/searchtrack.json (needs the viz extra)")
            cmd.add_argument("--record", type=Path, metavar="FILE.mcap",
                             help="record the live view's topics to this new MCAP file "
                             "while running (with or without --live)")
            cmd.add_argument("--restart", type=int, default=3, metavar="N",
                             help="start an agent that dies again, at most N times per agent "
                             "(default 3; 0: a dead agent fails the run)")
        cmd.add_argument("--out", type=Path,
                         help="run directory, which must not hold a run yet (default: a new "
                         "results/runs/<time>-<seed>, with results/latest pointing to it)")
        cmd.add_argument("--overwrite", action="store_true",
                         help="--out may hold an earlier run: clear it first")
        cmd.add_argument("--no-plot", action="store_true",
                         help="do not draw run.png (about 1.3 s of CPU; `searchtrack plot RUN` "
                         "draws it later from the log)")
        cmd.set_defaults(func=_cmd_run)


def _add_study(sub) -> None:
    """``study``: many runs over a grid of factors."""
    study = sub.add_parser("study", help="run a study: many runs over a grid of factors")
    study.add_argument("file", type=Path, help="the study TOML (studies/*.toml)")
    study.add_argument("--out", type=Path, help="default: results/studies/<name>")
    study.add_argument("--workers", type=int, help="parallel runs (default: one per core)")
    study.add_argument("--transport", choices=("zenoh", "memory"),
                       help="default: the study's (memory)")
    study.add_argument("--executor", help="dask://HOST:PORT: run on an existing Dask cluster")
    study.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                       help="override a field of the study's base scenario (repeat), e.g. "
                       "--set run.steps=100")
    study.set_defaults(func=_cmd_study)


def _add_run_tools(sub) -> None:
    """``report``, ``replay``, ``plot``, ``bound-check``: what is made of a run or a study."""
    report = sub.add_parser("report", help="REPORT.md of a study directory")
    report.add_argument("dir", type=Path)
    report.add_argument("--docs", type=Path, metavar="PAGE",
                        help="also check the tables PAGE quotes from this study (its "
                             "<!-- report: STUDY:NAME --> blocks) against the fresh report; exit 1 "
                             "naming the first line that differs")
    report.set_defaults(func=_cmd_report)

    rep = sub.add_parser("replay", help="an animated GIF of a run (re-run from its config)")
    rep.add_argument("run", type=Path, help="a run directory")
    rep.add_argument("--gif", type=Path, required=True, help="the GIF to write")
    rep.add_argument("--every", type=int, default=1, help="draw every n-th step")
    rep.set_defaults(func=_cmd_replay)

    pl = sub.add_parser("plot", help="draw a run's run.png from its log (study runs skip it "
                        "unless the study sets run_plots = true)")
    pl.add_argument("run", type=Path, help="a run directory")
    pl.add_argument("--out", type=Path, help="the PNG to write (default: RUN/run.png)")
    pl.set_defaults(func=_cmd_plot)

    bc = sub.add_parser("bound-check", help="two agents: at every step, the gap between the "
                        "independent and the fully cooperative plans against the bound")
    bc.add_argument("run", type=Path, help="a two-agent run directory")
    bc.add_argument("--every", type=_positive_int, default=1, help="check every n-th step")
    bc.set_defaults(func=_cmd_bound_check)


def _add_processes(sub) -> None:
    """``world`` and ``agent``: the processes of a run, for the orchestrator or by hand."""
    world = sub.add_parser("world", help="the world process of a run: the orchestrator starts "
                           "it; by hand, give it the run's config, a run id, its endpoint, "
                           "and its key in SEARCHTRACK_KEY")
    world.add_argument("--config", type=Path, required=True)
    world.add_argument("--run-id", required=True)
    world.add_argument("--listen", required=True, help="e.g. tcp/127.0.0.1:7447")
    world.add_argument("--out", type=Path, required=True)
    world.add_argument("--zenoh-config")
    world.add_argument("--no-plot", action="store_true", help="do not draw run.png")
    world.add_argument("--expect", type=Path, metavar="LOG",
                       help="a resumed run: the interrupted steps.jsonl each re-run step must "
                       "equal byte for byte")
    world.add_argument("--tls", type=Path, metavar="DIR",
                       help="mutual TLS with the certificates in DIR (searchtrack keys)")
    world.add_argument("--hello-timeout", type=float, metavar="S",
                       help="wait this long for every agent's hello (default 120 s)")
    world.add_argument("--viewer-wait", type=float, default=0.0, metavar="S",
                       help="wait this long for a viewer (searchtrack watch) to listen before "
                       "the run starts (default 0: do not wait)")
    world.set_defaults(func=_cmd_world)

    agent = sub.add_parser("agent", help="an agent process (also on another host: export "
                           "SEARCHTRACK_KEY and pass --connect tcp/HOST:PORT)")
    agent.add_argument("--id", type=int, required=True, help="this agent's index j")
    agent.add_argument("--config", type=Path, required=True, help="the run's config.toml")
    agent.add_argument("--run-id", required=True)
    agent.add_argument("--connect", required=True, help="the world's endpoint, tcp/HOST:PORT")
    agent.add_argument("--zenoh-config")
    agent.add_argument("--rejoin", type=int, default=0, metavar="K",
                       help="(the orchestrator's) restarted after the outage of the "
                       "scenario's [faults]: plan again from step K")
    agent.add_argument("--key-file", type=Path, metavar="FILE",
                       help="this agent's keys (the run directory's agent<J>.key, or run.key "
                       "with comms.auth = hmac, copied here), instead of the SEARCHTRACK_KEY "
                       "environment variable")
    agent.add_argument("--tls", type=Path, metavar="DIR",
                       help="mutual TLS: DIR holds ca.pem and this agent's agent<J>.pem and "
                       "agent<J>.key (searchtrack keys)")
    agent.add_argument("--telemetry", default="128:0", metavar="GRID:EVERY",
                       help="what the agent publishes while a viewer listens: its belief in "
                       "blocks of at most GRID cells a side, every EVERY steps (0: one agent "
                       "a step, in turn); default 128:0")
    agent.add_argument("--viewer", action="store_true",
                       help="(the orchestrator's, with run --live / --record) a viewer is "
                       "coming: at the start, wait up to 5 s for it to listen")
    agent.add_argument("--start-timeout", type=float, metavar="S",
                       help="wait this long for the world's start (default 120 s; run "
                       "--local-agents gives 600, as long as the world waits for the hellos)")
    agent.add_argument("--resync", action="store_true",
                       help="restarted after a crash: ask the world for the step to rejoin at, "
                       "and a teammate for the belief to go on from")
    agent.set_defaults(func=_cmd_agent)


def _add_bench(sub) -> None:
    """``bench ...``: the benchmarks."""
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
    bfilter.set_defaults(func=_cmd_bench)

    bplanner = bsub.add_parser("planner", help="plan decision time by horizon, speed-up over "
                               "the reference estimator, peak memory")
    bplanner.add_argument("--horizons", type=_positive_int, nargs="+",
                          default=[1, 2, 3, 4, 6, 8], help="horizons N (default: 1 2 3 4 6 8)")
    bplanner.add_argument("--decisions", type=_positive_int, default=8,
                          help="plan decisions timed per horizon (default: 8)")
    bplanner.add_argument("--mcts-horizons", type=_positive_int, nargs="*", default=[3, 6, 10],
                          help="horizons N of the MCTS rows, at the same evaluation budget "
                          "(default: 3 6 10; none: no MCTS rows)")
    bplanner.add_argument("--json", type=Path, help="also write the result as JSON here")
    bplanner.set_defaults(func=_cmd_bench)

    bcomms = bsub.add_parser("comms", help="comms layer vs raw Zenoh between two processes")
    bcomms.add_argument("--messages", type=_positive_int, default=2000)
    bcomms.add_argument("--pings", type=_positive_int, default=300)
    bcomms.add_argument("--json", type=Path, help="also write the result as JSON here")
    bcomms.set_defaults(func=_cmd_bench)
    blive = bsub.add_parser("liveliness", help="crash detection: SIGKILL to the liveliness "
                            "token's DELETE, both ways between world and agent")
    blive.add_argument("--kills", type=_positive_int, default=20)
    blive.add_argument("--json", type=Path, help="also write the result as JSON here")
    blive.set_defaults(func=_cmd_bench)

    bchaos = bsub.add_parser("chaos", help="faults at scale: a large team over Zenoh with an "
                             "agent SIGKILLed every K steps, victims drawn from a seed")
    bchaos.add_argument("--agents", type=_positive_int, default=32)
    bchaos.add_argument("--steps", type=_positive_int, default=100)
    bchaos.add_argument("--every", type=_positive_int, default=20,
                        help="a kill every this many steps (default: 20)")
    bchaos.add_argument("--seed", type=int, default=0, help="draws the victims (default: 0)")
    bchaos.add_argument("--out", type=Path, help="keep the run directory here")
    bchaos.add_argument("--json", type=Path, help="also write the result as JSON here")
    bchaos.set_defaults(func=_cmd_bench)

    brun = bsub.add_parser("run", help="the default run over Zenoh vs in memory, by team size")
    brun.add_argument("--agents", type=_positive_int, nargs="+", default=[2, 4, 8])
    brun.add_argument("--steps", type=_positive_int, default=40)
    brun.add_argument("--sizes", type=_positive_int, nargs="+", default=[], metavar="M",
                      help="also large teams of M UAVs over Zenoh, 0.5 km^2 per UAV, grid "
                      "formation (e.g. 16 32 64; minutes each)")
    brun.add_argument("--no-predictions", action="store_true",
                      help="the large teams without the logged team-cost predictions "
                      "(run.predictions = false)")
    brun.add_argument("--json", type=Path, help="also write the result as JSON here")
    brun.set_defaults(func=_cmd_bench)
    bstudy = bsub.add_parser("study", help="study throughput (runs per hour) by transport and "
                             "worker count")
    bstudy.add_argument("--study", type=Path, default=Path("studies/strategies.toml"),
                        help="the study whose first runs are timed (default: "
                        "studies/strategies.toml)")
    bstudy.add_argument("--runs", type=_positive_int, default=12,
                        help="at least this many runs, whole seeds (default: 12)")
    bstudy.add_argument("--workers", type=_positive_int, nargs="+", default=[1, 2])
    bstudy.add_argument("--transports", nargs="+", choices=("memory", "zenoh"),
                        default=["memory", "zenoh"])
    bstudy.add_argument("--json", type=Path, help="also write the result as JSON here")
    bstudy.set_defaults(func=_cmd_bench)
    brelay = bsub.add_parser("relay", help="the largest KL divergence between two agents' "
                             "beliefs per step under a comm range, relaying off and on")
    brelay.add_argument("--agents", type=_positive_int, default=8)
    brelay.add_argument("--size", type=float, default=2800.0, help="area side [m]")
    brelay.add_argument("--cell", type=float, default=10.0, help="grid cell [m]")
    brelay.add_argument("--comm-range", type=float, default=800.0, help="[m], > 0")
    brelay.add_argument("--steps", type=_positive_int, default=120)
    brelay.add_argument("--seed", type=int, default=0)
    brelay.add_argument("--formation", choices=("grid", "line"), default="grid")
    brelay.add_argument("--json", type=Path, help="also write the result as JSON here")
    brelay.set_defaults(func=_cmd_bench)
    bcluster = bsub.add_parser("cluster", help="a team's start-up with its agents on Dask "
                               "workers (run --executor) against one host, paired")
    bcluster.add_argument("--agents", type=_positive_int, default=16)
    bcluster.add_argument("--steps", type=_positive_int, default=3)
    bcluster.add_argument("--pairs", type=_positive_int, default=3)
    bcluster.add_argument("--executor", metavar="dask://HOST:PORT",
                          help="an existing cluster (default: one of its own on loopback)")
    bcluster.add_argument("--workers", type=_positive_int, default=2,
                          help="the workers of its own cluster (default: 2)")
    bcluster.add_argument("--json", type=Path, help="also write the result as JSON here")
    bcluster.set_defaults(func=_cmd_bench)
    bview = bsub.add_parser("view", help="the live view's cost (runs without and with --live "
                            "and a subscribed client, in turn) and the export time of a run")
    bview.add_argument("--agents", type=_positive_int, nargs="+", default=[2, 16])
    bview.add_argument("--steps", type=_positive_int, nargs="+", default=[300, 40],
                       help="the run length of each team size (default 300 40)")
    bview.add_argument("--pairs", type=_positive_int, default=3)
    bview.add_argument("--export-steps", type=_positive_int, default=300)
    bview.add_argument("--record", action="store_true",
                       help="the live runs also record to MCAP (the world then waits for the "
                       "viewer before its first step)")
    bview.add_argument("--json", type=Path, help="also write the result as JSON here")
    bview.set_defaults(func=_cmd_bench)


def _add_keys_and_config(sub) -> None:
    """``keys`` (TLS certificates) and ``config`` (the resolved scenario)."""
    keys = sub.add_parser("keys", help="a certificate authority and certificates for the world "
                          "and each agent, for runs over mutual TLS (run --tls DIR)")
    keys.add_argument("--out", type=Path, required=True, help="the folder to write them to")
    keys.add_argument("--agents", type=_positive_int, default=2,
                      help="certificates for agents 0 .. N-1 (default 2)")
    keys.add_argument("--host", action="append", default=[], metavar="NAME_OR_ADDR",
                      help="a name or address the agents will reach the world at (repeat; "
                      "localhost and 127.0.0.1 are always in)")
    keys.set_defaults(func=_cmd_keys)

    config = sub.add_parser("config", help="print the fully resolved scenario as TOML")
    config.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    config.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                        help="override a field, as for run, sim and study (repeatable); the "
                        "scenario is printed with the overrides applied")
    config.set_defaults(func=_cmd_config)


def _check_ranges(args: argparse.Namespace) -> None:
    """Value checks argparse cannot express; raise ConfigError naming the option."""
    if getattr(args, "figure", None) == "coupling":
        if not (args.sigma > 0 and args.sigma < 1e3):
            raise ConfigError(f"--sigma = {args.sigma!r}: must be in (0, 1000)")
        if not 0.0 <= args.p_miss < 1.0:
            raise ConfigError(f"--p-miss = {args.p_miss!r}: must be in [0, 1)")
    listen = getattr(args, "listen", None)
    if listen is not None and args.command == "watch":
        from analysis.launch.watch import parse_listen

        try:
            parse_listen(listen, "--listen")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    elif listen is not None:
        from analysis.launch.orchestrator import parse_tcp

        try:
            parse_tcp(listen)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    executor = getattr(args, "executor", None)
    if executor is not None and args.command == "run":
        from analysis.launch.cluster import parse_executor

        parse_executor(executor)
        if args.transport == "memory":
            raise ConfigError(f"--executor {executor} with --transport memory: agents on Dask "
                              f"workers talk over Zenoh; drop --transport memory")
    local = getattr(args, "local_agents", None)
    if local is not None and local < 0:
        raise ConfigError(f"--local-agents = {local!r}: must be an integer >= 0")
    restart = getattr(args, "restart", None)
    if restart is not None and not 0 <= restart <= 100:
        raise ConfigError(f"--restart = {restart!r}: must be an integer in [0, 100]")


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
