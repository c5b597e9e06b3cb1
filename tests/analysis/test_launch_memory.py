"""What the processes of a distributed run load and hold: the modules each imports (a fresh
interpreter per case), the peak memory the orchestrator samples, and the kernels an agent
skips at warm-up."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from analysis.launch.orchestrator import PeakMemory
from analysis.launch.processes import _unused_kernels
from world.scenario import Scenario, with_overrides


def _loaded(code: str, modules: list[str]) -> dict[str, bool]:
    """Which of ``modules`` a fresh interpreter has loaded after running ``code``."""
    probe = f"{code}\nimport sys\nprint(*[m in sys.modules for m in {modules!r}])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.split()
    return dict(zip(modules, [x == "True" for x in out], strict=True))


@pytest.mark.slow
def test_the_orchestrator_and_the_world_import_no_agent_code():
    """`searchtrack run` and the world process load neither the agents nor Numba (about
    100 MB and half a second each); an agent loads Numba but not scipy.special or
    scipy.ndimage, which only reference paths and figures use."""
    heavy = ["numba", "agents.core", "scipy.special", "scipy.ndimage", "matplotlib"]
    orchestrator = _loaded("import analysis.launch.cli, analysis.launch.orchestrator", heavy)
    assert not any(orchestrator.values()), orchestrator
    world = _loaded("import analysis.launch.processes", heavy)
    assert not any(world.values()), world
    agent = _loaded("from analysis.launch.run import build_agent\n"
                    "from agents.runtime import AgentRuntime\n"
                    "from world.scenario import Scenario\n"
                    "build_agent(Scenario(), 0)", heavy)
    assert agent == {"numba": True, "agents.core": True, "scipy.special": False,
                     "scipy.ndimage": False, "matplotlib": False}, agent


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs /proc")
def test_peak_memory_is_sampled_per_role_and_summarised():
    """A live process's VmHWM and RssAnon are recorded under its role (the larger of two
    samples kept), a process that is gone adds nothing, and the summary lists every agent,
    None for one never seen."""
    mem = PeakMemory()
    mem.sample("agent1", os.getpid())
    mem.peak["agent1"] = 1.0e9          # a larger earlier sample is kept
    mem.sample("agent1", os.getpid())
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    mem.sample("world", dead.pid)
    assert "world" not in mem.peak
    assert mem.peak["agent1"] == 1.0e9 and 0.0 < mem.anon["agent1"] < 1.0e9
    doc = mem.summary(3)
    peak, anon = doc["peak_memory_mb"], doc["peak_anon_mb"]
    assert peak["agents"] == [None, 1.0e9, None] and peak["agent_max"] == 1.0e9
    assert peak["world"] is None and peak["orchestrator"] > 0.0
    assert anon["agents"][1] == anon["agent_mean"] == anon["agent_max"] > 0.0


def test_an_agent_skips_only_the_kernels_its_run_never_calls():
    """The street walk's prediction is skipped unless the filter walks the streets; the
    range sensor's bound unless some member has a range sensor."""
    assert _unused_kernels(Scenario()) == {"predict_road", "horizon_bound_range"}
    ranged = with_overrides(Scenario(), {"sensor.kind": "range"})
    assert _unused_kernels(ranged) == {"predict_road"}
    streets = with_overrides(Scenario(), {"target.model": "streets"})
    assert _unused_kernels(streets) == {"horizon_bound_range"}
    blind = with_overrides(streets, {"target.filter_model": "random_walk"})
    assert _unused_kernels(blind) == {"predict_road", "horizon_bound_range"}
