"""Unit tests of the strategy registry (agents/strategies/registry.py), through its public
names only: the registered names and their entries, the errors that name what is
registered, which couplings a strategy accepts, registration (refused duplicates and
couplings, ``replace=True``), the import of a strategy's class on first use, and
``make_strategy``.

A registration that succeeds changes the process's registry for every later test, and the
registry has no public way to undo one, so those tests run in a fresh interpreter
(:func:`_fresh`)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from agents.strategies.base import CooperationStrategy
from agents.strategies.registry import (
    COUPLINGS,
    StrategyEntry,
    coupling_for,
    entry,
    make_strategy,
    register,
    strategy_class,
    strategy_names,
)

ROOT = Path(__file__).resolve().parents[2]
NAMES = strategy_names()
# (strategy, coupling) for every coupling of every registered strategy, accepted or not
PAIRS = [(s, c) for s in NAMES for c in COUPLINGS]


def _fresh(code: str) -> None:
    """Run ``code`` in a new interpreter (its own registry); it checks with ``assert``."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_the_registered_strategies_in_order():
    """The strategies, in registration order, each entry under its own name with a
    non-empty selection of the couplings, its default first, and a line for --help."""
    assert COUPLINGS == ("individual", "bound", "joint")
    assert NAMES == ("independent", "greedy", "full", "adaptive", "pursuit", "lawnmower", "rsp",
                     "dec_mcts")
    for name in NAMES:
        e = entry(name)
        assert isinstance(e, StrategyEntry) and e.name == name
        assert e.couplings and set(e.couplings) <= set(COUPLINGS)
        assert e.default_coupling == e.couplings[0]
        assert e.summary
    assert {n: entry(n).couplings for n in NAMES} == {
        "independent": ("individual",), "greedy": ("bound", "joint"),
        "full": ("bound", "joint"), "adaptive": ("bound", "joint"),
        "pursuit": ("individual",), "lawnmower": ("individual",), "rsp": ("bound", "joint"),
        "dec_mcts": ("bound", "joint")}


def test_an_unknown_name_is_refused_naming_the_registered_ones():
    """entry, coupling_for, strategy_class and make_strategy refuse an unknown name with
    one message that lists every registered strategy."""
    listed = ", ".join(repr(n) for n in NAMES)
    message = f"strategy must be one of {listed}, got 'anarchy'"
    for call in (lambda: entry("anarchy"), lambda: coupling_for("anarchy", None),
                 lambda: strategy_class("anarchy"), lambda: make_strategy("anarchy")):
        with pytest.raises(ValueError) as err:
            call()
        assert str(err.value) == message


@pytest.mark.parametrize(("strategy", "coupling"), PAIRS, ids=[f"{s}-{c}" for s, c in PAIRS])
def test_coupling_for_accepts_a_listed_coupling_and_refuses_others_by_name(strategy,
                                                                           coupling):
    """A coupling the entry lists is returned as it is; None gives the default; any other
    one is refused with the message the scenario shows (both names, what is accepted, the
    default)."""
    e = entry(strategy)
    assert coupling_for(strategy, None) == e.couplings[0]
    if coupling in e.couplings:
        assert coupling_for(strategy, coupling) == coupling
        return
    accepted = ", ".join(repr(c) for c in e.couplings)
    with pytest.raises(ValueError) as err:
        coupling_for(strategy, coupling)
    assert str(err.value) == (
        f"team.coupling = {coupling!r} means nothing with team.strategy = {strategy!r}: it "
        f"accepts {accepted} (leave team.coupling out for {e.couplings[0]!r})")


def test_coupling_for_refuses_the_independent_agents_a_bound():
    """The example of the docstring, written out."""
    with pytest.raises(ValueError) as err:
        coupling_for("independent", "bound")
    assert str(err.value) == ("team.coupling = 'bound' means nothing with team.strategy = "
                              "'independent': it accepts 'individual' (leave team.coupling "
                              "out for 'individual')")


def test_register_refuses_a_duplicate_and_bad_couplings_and_changes_nothing():
    """A name registered already (without replace=True), no coupling at all, or a coupling
    that is not one is refused by name; the registry is as it was."""
    before = {n: entry(n) for n in NAMES}
    with pytest.raises(ValueError) as err:
        register("greedy", "x:Y", ("bound",))
    assert str(err.value) == ("strategy 'greedy' is registered already "
                              "(agents.strategies.greedy:GreedySequential)")
    for couplings in [("telepathy",), (), ("bound", "telepathy")]:
        with pytest.raises(ValueError) as err:
            register("new", "x:Y", couplings)
        assert str(err.value) == (f"strategy 'new': couplings {couplings!r} must be a "
                                  f"non-empty selection of {COUPLINGS!r}")
    with pytest.raises(ValueError, match="couplings"):
        register("greedy", "x:Y", ("telepathy",), replace=True)   # checked before replace
    assert strategy_names() == NAMES
    assert {n: entry(n) for n in NAMES} == before


def test_register_a_class_and_a_path_in_a_fresh_registry():
    """A class registers under its import path, is used as it is (no import) and goes last;
    a path registers and is imported when first built; make_strategy gives the default
    coupling (the first listed) or the one asked for."""
    _fresh("""
        from agents.strategies.base import Solo
        from agents.strategies.registry import (entry, make_strategy, register,
                                                strategy_class, strategy_names)

        class Hermit(Solo):
            name = "hermit"

        before = strategy_names()
        e = register("hermit", Hermit, ("individual",), "plans alone")
        assert e.target == "__main__:Hermit" and e.summary == "plans alone"
        assert entry("hermit") == e and strategy_names() == (*before, "hermit")
        assert strategy_class("hermit") is Hermit
        s = make_strategy("hermit", max_rounds=2, change_tol=0.5)
        assert type(s) is Hermit and s.coupling == "individual"
        assert (s.max_rounds, s.change_tol) == (2, 0.5)

        e = register("again", "agents.strategies.greedy:GreedySequential", ("joint", "bound"))
        assert e.default_coupling == "joint"
        assert make_strategy("again").coupling == "joint"
        assert make_strategy("again", "bound").coupling == "bound"
        assert type(make_strategy("again")).__name__ == "GreedySequential"
        assert strategy_names() == (*before, "hermit", "again")
    """)


def test_replace_swaps_an_entry_in_place():
    """replace=True: the entry and its class are the new ones, the name keeps its place in
    the order, and a coupling the new entry does not list is refused from then on."""
    _fresh("""
        from agents.strategies.base import Solo
        from agents.strategies.registry import (coupling_for, entry, make_strategy, register,
                                                strategy_class, strategy_names)

        class Hermit(Solo):
            name = "hermit"

        before = strategy_names()
        e = register("greedy", Hermit, ("individual",), "replaced", replace=True)
        assert entry("greedy") == e and strategy_names() == before
        assert strategy_class("greedy") is Hermit
        assert type(make_strategy("greedy")) is Hermit
        assert coupling_for("greedy", None) == "individual"
        try:
            coupling_for("greedy", "bound")
        except ValueError as exc:
            assert "it accepts 'individual'" in str(exc)
        else:
            raise AssertionError("bound accepted after the replacement")
    """)


def test_replace_by_a_path_after_the_class_was_imported():
    """replace=True with an import path, after the old class was built once: the new path
    is the one built."""
    _fresh("""
        from agents.strategies.registry import register, strategy_class

        assert strategy_class("full").__name__ == "FullCooperation"
        register("full", "agents.strategies.greedy:GreedySequential", ("bound",), replace=True)
        assert strategy_class("full").__name__ == "GreedySequential"
    """)


def test_a_strategy_class_is_imported_on_first_use_only():
    """Importing the registry (what the scenario and --help do) loads no strategy module;
    strategy_class imports exactly the entry's module, once, and returns its class."""
    _fresh("""
        import sys

        from agents.strategies.registry import entry, strategy_class, strategy_names

        modules = {n: entry(n).target.partition(":")[0] for n in strategy_names()}
        assert not [m for m in modules.values() if m in sys.modules], sorted(sys.modules)
        for n, module in modules.items():
            cls = strategy_class(n)
            assert module in sys.modules
            assert f"{cls.__module__}:{cls.__qualname__}" == entry(n).target
            assert strategy_class(n) is cls
    """)


@pytest.mark.parametrize(("strategy", "coupling"),
                         [(s, c) for s in NAMES for c in (None, *entry(s).couplings)],
                         ids=[f"{s}-{c or 'default'}" for s in NAMES
                              for c in (None, *entry(s).couplings)])
def test_make_strategy_builds_each_strategy_with_its_coupling(strategy, coupling):
    """make_strategy builds the registered class with the coupling asked for (None: its
    default), the round limit and the tolerance."""
    s = make_strategy(strategy, coupling, max_rounds=3, change_tol=0.01)
    assert type(s) is strategy_class(strategy)
    assert isinstance(s, CooperationStrategy) and s.name == strategy
    assert s.coupling == (coupling or entry(strategy).default_coupling)
    assert (s.max_rounds, s.change_tol) == (3, 0.01)


@pytest.mark.parametrize(("strategy", "coupling"),
                         [(s, c) for s, c in PAIRS if c not in entry(s).couplings],
                         ids=[f"{s}-{c}" for s, c in PAIRS if c not in entry(s).couplings])
def test_make_strategy_refuses_a_coupling_the_strategy_does_not_accept(strategy, coupling):
    with pytest.raises(ValueError, match=rf"team.coupling = '{coupling}' means nothing"):
        make_strategy(strategy, coupling)
