"""The small scenario most tests run: one definition, each test's differences named where it
builds its scenario.

:data:`SMALL` is a 300 m x 300 m area (60 x 60 cells of 5 m) with the target fixed at its
centre, the default team of two starting 60 m north of the south edge 80 m apart, four steps,
and a planner cheap enough for a test (6 cost evaluations a decision, 4 sampled histories a
sensor, 8 behind the logged predictions). Everything else is the default :class:`Scenario`.

A test states what it changes::

    small_scenario({"team.agents": 3, "run.steps": 6})
    small_scenario({"target.prior": "gaussian"}, defaults=("planner.prediction_samples",))
    small_scenario(defaults=("target", "team"))   # the default target and team layout

``overrides`` are dotted scenario fields (:func:`world.scenario.with_overrides`);
``defaults`` names fields of :data:`SMALL`, or whole sections of it, that the test leaves at
the base scenario's value (``"team"``: the default start line and spacing, 0 m: the UAVs
start at one point). All of it is applied in one :func:`with_overrides` call, so a scenario
is valid as a whole, not field by field.

These are plain functions, not fixtures: tests build scenarios at import time, in
``parametrize`` lists and in Hypothesis strategies. ``tests/`` is on ``sys.path`` because
pytest inserts the directory of the root ``conftest.py`` there, so test modules import
this one as ``from small_scenarios import ...``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any

from world.scenario import Scenario, with_overrides

__all__ = ["SMALL", "small_overrides", "small_scenario"]

SMALL: Mapping[str, Any] = MappingProxyType({
    "grid.width": 300.0, "grid.height": 300.0,                       # [m]
    "target.start": "fixed", "target.start_x": 150.0, "target.start_y": 150.0,   # [m]
    "team.start_y": 60.0, "team.spacing": 80.0,                      # [m]
    "run.steps": 4,
    "planner.budget": 6, "planner.samples": 4, "planner.prediction_samples": 8,
})


def _covers(name: str, field: str) -> bool:
    """Does ``name`` (a dotted field or a section) name ``field``?"""
    return field == name or field.startswith(name + ".")


def small_overrides(overrides: Mapping[str, Any] | None = None, *,
                    defaults: Iterable[str] = ()) -> dict[str, Any]:
    """The dotted overrides of a small scenario: :data:`SMALL` without the fields ``defaults``
    names (a field, or a section such as ``"target"``), then ``overrides`` on top. A name in
    ``defaults`` that covers no field of :data:`SMALL` is refused (ValueError), so that a
    typo cannot silently keep the small value."""
    defaults = tuple(defaults)
    for name in defaults:
        if not any(_covers(name, f) for f in SMALL):
            raise ValueError(f"defaults: {name!r} names no field of SMALL "
                             f"({', '.join(SMALL)})")
    out = {f: v for f, v in SMALL.items() if not any(_covers(n, f) for n in defaults)}
    out.update(overrides or {})
    return out


def small_scenario(overrides: Mapping[str, Any] | None = None, *, defaults: Iterable[str] = (),
                   base: Scenario | None = None) -> Scenario:
    """``base`` (default: ``Scenario()``) with :func:`small_overrides` applied in one
    :func:`world.scenario.with_overrides` call."""
    return with_overrides(base if base is not None else Scenario(),
                          small_overrides(overrides, defaults=defaults))
