"""Tests of bad messages during live runs: garbage, messages signed with a wrong key, messages
of another run and forged team messages on the bus are rejected and counted by the receiving
runtime, and the run goes on to write exactly the log of an undisturbed run."""

from __future__ import annotations

import json
import math
import re
import threading
import time

import numpy as np
import pytest
from small_scenarios import small_scenario

import analysis.launch.run as run_module
from analysis.launch.orchestrator import run_distributed
from analysis.launch.run import run_team
from comms.codec import encode, new_run
from comms.memory import MemoryNetwork
from comms.messages import Likelihood, Plan, SensorSpec
from world.scenario import Scenario

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)


def _scenario(**kw) -> Scenario:
    """The small scenario signed with one shared HMAC key, so that the tests can forge
    messages with it (Ed25519: test_keys.py)."""
    return small_scenario({"comms.auth": "hmac", **kw})


def _lik(agent: int) -> Likelihood:
    return Likelihood(step=0, agent=agent, pose=np.array([150.0, 60.0, 1.5]), roll=0.0,
                      z=math.nan, sensor=SPEC)


def _plan(agent: int) -> Plan:
    return Plan(step=0, agent=agent, round=0, controls=np.zeros(4), poses=np.zeros((4, 3)),
                corners=np.zeros((4, 4, 2)), individual_cost=1.0, sensor=SPEC)


def _unauthenticated(run: str) -> list[bytes]:
    """Bytes no receiver of run ``run`` may accept: garbage, truncated, wrong key, other run."""
    other_run, other_key = new_run()
    return [b"\xde\xad\xbe\xef garbage", encode(_lik(0), b"\x07" * 32, run, 0, 0, 0.5)[:-9],
            encode(_lik(0), b"\x07" * 32, run, 0, 0, 0.5),
            encode(_lik(0), other_key, other_run, 0, 0, 0.5)]


@pytest.mark.parametrize("copies", [1, 40], ids=["a-few", "hundreds"])
def test_memory_run_rejects_injected_messages_and_is_unchanged(tmp_path, monkeypatch, copies):
    """Bad bytes and forged (correctly signed, wrong sender) messages queued for every node of
    an in-process run, a few or hundreds of them, are all rejected and counted, and the run
    writes byte for byte the steps.jsonl of a clean run."""
    sc = _scenario(**{"comms.latency": 0.6})
    run_team(sc, tmp_path / "clean")
    injected: dict = {}

    class Poisoned(MemoryNetwork):
        def __init__(self, n_agents, run, key):
            super().__init__(n_agents, run, key)
            for node in self.queues:
                bad = _unauthenticated(run)
                if node == "world":
                    bad += [encode(_plan(0), key, run, 0, 0, 0.0),        # a Plan to the world
                            encode(_lik(1), key, run, 7, 0, 0.0)]         # from a non-agent
                else:
                    other = 1 - node
                    bad += [encode(_lik(node), key, run, other, 0, 0.5)]  # forged agent id
                bad *= copies
                for data in bad:
                    self.queues[node].put(data)
                injected[node] = len(bad)

    monkeypatch.setattr(run_module, "MemoryNetwork", Poisoned)
    summary = run_team(sc, tmp_path / "poisoned")
    assert injected and summary["rejected"] == sum(injected.values())
    clean = (tmp_path / "clean" / "steps.jsonl").read_bytes()
    assert (tmp_path / "poisoned" / "steps.jsonl").read_bytes() == clean


def test_zenoh_run_rejects_bad_bytes_published_during_the_run(tmp_path):
    """Garbage and wrong-key messages published on the run's keys (to/world, to/a0, to/a1,
    to/team) while a Zenoh run is live are rejected and counted by the world and the agents,
    and the run completes with the steps.jsonl of the memory run, byte for byte."""
    from comms.zenoh_transport import ZenohEndpoint, make_config

    sc = _scenario(**{"run.steps": 12, "comms.latency": 0.6})
    run_team(sc, tmp_path / "memory")
    printed: list[str] = []
    started = threading.Event()
    result: dict = {}

    def printer(text: str) -> None:
        printed.append(text)
        if text.startswith("run "):
            started.set()

    def go() -> None:
        result["out"] = run_distributed(sc, tmp_path / "zenoh", timeout=60.0, printer=printer,
                                        plot=False)

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    assert started.wait(30.0), printed
    match = re.match(r"run (\w+): world pid \d+ on (tcp/127\.0\.0\.1:\d+),", printed[0])
    assert match, printed[0]
    run_id, endpoint = match.groups()
    intruder = ZenohEndpoint("world", run_id, b"\x09" * 32,
                             make_config("client", connect=[endpoint]))
    puts = 0
    try:
        while thread.is_alive():
            for suffix in ("to/world", "to/a0", "to/a1", "to/team"):
                for data in _unauthenticated(run_id):
                    intruder.raw_put(suffix, data)
                    puts += 1
            time.sleep(0.05)
    finally:
        intruder.close()
    thread.join(30.0)
    code, summary = result["out"]
    assert code == 0, "\n".join(printed)
    assert puts > 0
    assert summary["rejected"] > 0
    reasons = " ".join(summary["rejected_reasons"])
    assert "authentication" in reasons and "msgpack" in reasons
    timings = (tmp_path / "zenoh" / "timings.jsonl").read_text().splitlines()
    last = json.loads(timings[-1])
    assert all(a["rejected"] > 0 for a in last["agents"]), last["agents"]
    # the run itself is undisturbed (the byte count of the records is checked, with a known
    # number of rejections, by the memory test above)
    mem = (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == mem
