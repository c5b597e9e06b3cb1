"""Relayed likelihoods over real Zenoh (``comms.relay``): three UAVs in a line, the ends out
of each other's range, with a latency, a jitter and loss on every link, as one process per
agent and a world process on loopback. The run must write exactly the in-process run's
steps.jsonl (relaying is decided at simulated times only, agents/runtime.py), both must
show the ends fusing each other's likelihoods (late, over the middle UAV), and both
summaries must count the same deliveries by kind, relayed copies among the likelihoods."""

from __future__ import annotations

import json

import pytest
from small_scenarios import small_scenario

from analysis.launch.orchestrator import run_distributed
from analysis.launch.run import run_team

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

RUN_TIMEOUT = 60.0    # wall-clock cap [s]; a healthy run takes a few seconds


def test_a_relaying_run_over_zenoh_equals_the_in_process_run(tmp_path):
    sc = small_scenario({"team.agents": 3, "run.steps": 6, "grid.width": 900.0,
                         "team.spacing": 300.0, "target.start_x": 450.0,
                         "comms.comm_range": 400.0, "comms.relay": True,
                         "comms.latency": 0.3, "comms.jitter": 0.2, "comms.loss": 0.1,
                         "seed": 5})
    printed: list[str] = []
    code, summary = run_distributed(sc, tmp_path / "zenoh", timeout=RUN_TIMEOUT,
                                    printer=printed.append, plot=False)
    assert code == 0, "\n".join(printed)
    memory = run_team(sc, tmp_path / "memory", plot=False)
    mem = (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert mem and (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == mem
    assert summary["delivered_by_kind"] == memory["delivered_by_kind"]
    kinds = summary["delivered_by_kind"]
    assert set(kinds) == {"likelihood", "plan"}
    assert sum(kinds.values()) == summary["messages_delivered"]
    lines = [json.loads(x) for x in mem.decode().splitlines()]
    last = {a["agent"]: a for a in lines[-1]["agents"]}
    assert last[0]["comms"]["relayed_in"] > 0 and last[2]["comms"]["relayed_in"] > 0
    assert last[0]["late_fused"] > 0 and last[2]["late_fused"] > 0
    assert summary["rejected"] == 0
