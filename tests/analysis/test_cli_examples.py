"""Every command's --help ends with an example, and every example is a command line the
parser takes as it is written (issue 25: small consistencies)."""

from __future__ import annotations

import argparse
import re
import shlex

import pytest

from analysis.launch.cli import build_parser


def _commands(parser, prefix=()):
    """(full name, parser) of every command and sub-command."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name), sub
                yield from _commands(sub, (*prefix, name))


PARSER = build_parser()
COMMANDS = list(_commands(PARSER))


def _examples(epilog: str) -> list[list[str]]:
    """The command lines of an epilog: continuation lines joined, the note after two or more
    spaces dropped, split as a shell splits them."""
    text = re.sub(r"\s*\\\n\s*", " ", epilog)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("searchtrack "):
            out.append(shlex.split(re.split(r"\s{2,}", line)[0])[1:])
    return out


@pytest.mark.parametrize("name,sub", COMMANDS, ids=[" ".join(n) for n, _ in COMMANDS])
def test_every_help_ends_with_an_example_the_parser_takes(name, sub):
    """The epilog starts "example", names the command itself, and each of its command lines
    parses to this command (argparse exits on anything it does not take)."""
    assert sub.epilog and sub.epilog.startswith("example"), name
    lines = _examples(sub.epilog)
    assert lines, name
    for args in lines:
        assert tuple(args[:len(name)]) == name, (name, args)
        PARSER.parse_args(args)


def test_config_takes_set_like_run(capsys):
    """`searchtrack config --set` prints the scenario with the overrides applied, and names
    a bad field."""
    from analysis.launch.cli import main

    assert main(["config", "--set", "team.agents=3", "--set", "planner.horizon=5"]) == 0
    out = capsys.readouterr().out
    assert "\nagents = 3" in out and "\nhorizon = 5" in out
    assert main(["config", "--set", "team.nothing=1"]) == 2
    assert "team.nothing" in capsys.readouterr().err
