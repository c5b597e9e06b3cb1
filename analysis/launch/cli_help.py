"""The help of the ``searchtrack`` command line: the formatter (defaults shown, examples kept
as written) and each command's examples, by its full name (``bench run`` is not ``run``);
tests/analysis/test_cli_examples.py parses every example with the real parser."""

from __future__ import annotations

import argparse

__all__ = ["EXAMPLES", "Help", "format_all"]


class Help(argparse.RawDescriptionHelpFormatter):
    """Help that shows each option's default (unless its text already says it, or it has
    none), keeps the examples of an epilog as written, and lists the allowed values."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" not in text and default not in (None, False, argparse.SUPPRESS)
                and action.option_strings and not isinstance(default, list)):
            text += f" (default: {default})"
        return text


EXAMPLES = {
    "run": """examples:
  searchtrack run                                   the default team -> results/latest/
  searchtrack run --agents 3 --strategy full --set target.prior=lkp --out results/lkp
  searchtrack run --resume results/lkp              continue an interrupted run
  searchtrack run --agents 16 --executor dask://10.0.0.1:8786   the agents on Dask workers""",
    "sim": """examples:
  searchtrack sim --steps 100 --set comms.loss=0.3  one process, in-memory transport""",
    "study": """examples:
  searchtrack study studies/strategies.toml --workers 2
  searchtrack study studies/search.toml --set run.steps=120 --out results/studies/short""",
    "figures": """examples:
  searchtrack figures coupling --out results/coupling
  searchtrack figures planner --out results/planner""",
    "figures coupling": """example:
  searchtrack figures coupling --out results/coupling     Fig. 4 and 5 (PNG and CSV)""",
    "figures planner": """examples:
  searchtrack figures planner --out results/planner       Fig. 1, 3, 6-8, the accuracy
  searchtrack figures planner --seeds 3 --steps 20 --out /tmp/planner   a quick look""",
    "figures streets": """example:
  searchtrack figures streets --out results/streets --filter-seeds 10""",
    "report": """example:
  searchtrack report results/studies/strategies          writes its REPORT.md
  searchtrack report results/studies/comms --docs docs/comms.md
                                    and checks the tables docs/comms.md quotes from it""",
    "replay": """example:
  searchtrack replay results/latest --gif run.gif --every 5""",
    "plot": """example:
  searchtrack plot results/latest --out run.png""",
    "bound-check": """example:
  searchtrack bound-check results/latest --every 5       a two-agent run""",
    "watch": """examples:
  searchtrack watch --connect tcp/10.0.0.1:7447 --key-file viewer.key    ws://127.0.0.1:8765
  searchtrack watch --connect tcp/10.0.0.1:7447 --key-file viewer.key \\
      --no-server --record run.mcap""",
    "export": """examples:
  searchtrack export results/latest --mcap run.mcap      open it in Foxglove
  searchtrack export results/latest --rosbag run_bag     ros2 bag play run_bag --clock""",
    "world": """example (what the orchestrator runs; SEARCHTRACK_KEY holds the world's keys):
  searchtrack world --config run/config.toml --run-id 0123456789ab \\
      --listen tcp/127.0.0.1:7447 --out run""",
    "agent": """example (an agent on another host, from what `run --local-agents` printed):
  searchtrack agent --id 1 --config config.toml --key-file agent1.key \\
      --run-id 0123456789ab --connect tcp/10.0.0.1:7447 --start-timeout 600""",
    "bench": """examples:
  searchtrack bench planner --json results/bench_planner.json
  searchtrack bench run --agents 2 4""",
    "bench filter": """example:
  searchtrack bench filter --sizes 128 256 --json results/bench_filter.json""",
    "bench planner": """example:
  searchtrack bench planner --horizons 1 3 5 --json results/bench_planner.json""",
    "bench comms": """example:
  searchtrack bench comms --json results/bench_comms.json""",
    "bench liveliness": """example:
  searchtrack bench liveliness --kills 10""",
    "bench chaos": """example:
  searchtrack bench chaos --agents 16 --steps 60 --every 10""",
    "bench run": """examples:
  searchtrack bench run                                   2, 4, 8 agents, Zenoh and memory
  searchtrack bench run --agents 2 --sizes 16 32          and large teams over Zenoh""",
    "bench study": """example:
  searchtrack bench study --runs 8 --workers 1 2""",
    "bench relay": """example:
  searchtrack bench relay --agents 8 --comm-range 800""",
    "bench cluster": """examples:
  searchtrack bench cluster                  16 agents, a loopback cluster of its own
  searchtrack bench cluster --executor dask://10.0.0.1:8786 --json results/bench_cluster.json""",
    "bench view": """example:
  searchtrack bench view --agents 2 --steps 300 --pairs 5 --json results/bench_view.json""",
    "keys": """example:
  searchtrack keys --out certs --agents 2 --host 10.0.0.1   then run --tls certs""",
    "config": """examples:
  searchtrack config                                      the built-in scenario
  searchtrack config --scenario scenarios/streets.toml --set team.agents=3""",
}


def format_all(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """Give ``parser`` and every sub-command the :class:`Help` formatter and its examples
    (:data:`EXAMPLES`, by the command's full name: ``bench run`` is not ``run``)."""
    parser.formatter_class = Help
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                full = f"{prefix} {name}".strip()
                if full in EXAMPLES and sub.epilog is None:
                    sub.epilog = EXAMPLES[full]
                format_all(sub, full)
