"""Fixtures shared by every test package.

Markers (registered in pyproject.toml): ``processes`` for tests that start OS processes or
open Zenoh sessions, ``slow`` for tests that take more than about 1 s on a 2-core machine.
``make test-fast`` runs the rest (in under a minute); ``make test`` and CI run everything,
spread over every core (``pytest -n auto``, pytest-xdist), slow tests first.

The small scenario most tests run is one definition in ``tests/small_scenarios.py``
(``small_scenario({...})``, each test's differences named where it builds its scenario):
plain functions rather than fixtures, since tests build scenarios at import time, in
``parametrize`` lists and in Hypothesis strategies. This file's directory is on
``sys.path`` (pytest puts the root conftest's directory there), so test modules import it
as ``from small_scenarios import small_scenario``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import TypeVar

import pytest

T = TypeVar("T")


def _wait_for(condition: Callable[[], T], timeout: float, what: str,
              interval: float = 0.01) -> T:
    """Wait until ``condition()`` is truthy and return its value; AssertionError naming
    ``what`` after ``timeout`` seconds. For states kept by another process (a file it
    writes); where this process can be told of a change, wait on an event instead."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout:g} s for {what}")
        time.sleep(interval)


@pytest.fixture
def wait_for() -> Callable[..., object]:
    """``wait_for(condition, timeout, what)``: poll another process's state until it holds
    (:func:`_wait_for`)."""
    return _wait_for


def pytest_collection_modifyitems(config, items):
    """The slow tests first (then the rest, each group in collection order): with the suite
    spread over processes (``pytest -n``, as ``make test`` runs it), a long test started last
    would run on alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def pytest_sessionstart(session):
    """Load the compiled kernels (on a fresh machine: compile them) once, before any test:
    each pytest-xdist worker starts at a different compilation group and loads the others'
    from the cache (``agents.kernels.warm_up``'s file locks), rather than every worker
    compiling every kernel the first time a test calls it. Not in the process that only
    hands out tests to the workers."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None and session.config.getoption("numprocesses", None):
        return
    from agents import kernels

    kernels.warm_up(first=int(worker[2:]) if worker else 0)
