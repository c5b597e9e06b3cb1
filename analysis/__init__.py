"""analysis: the Python API (analysis/launch/api.py), figures, benchmarks, reports and the
``searchtrack`` command line.

    from analysis import Scenario, with_overrides, run_team, load_run, run_study, load_study

Names are imported on first use, so ``searchtrack`` itself starts without loading them.
Nothing else in the project imports this package; it imports the others.
"""

from __future__ import annotations

__all__ = ["Run", "Scenario", "StudyResult", "load_run", "load_scenario", "load_study",
           "run_study", "run_team", "with_overrides"]


def __getattr__(name: str):
    if name in ("Scenario", "load_scenario", "with_overrides"):
        import world.scenario as module
    elif name in __all__:
        import analysis.launch.api as module
    else:
        raise AttributeError(f"module 'analysis' has no attribute {name!r}")
    return getattr(module, name)
