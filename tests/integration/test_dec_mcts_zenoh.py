"""Dec-MCTS over real Zenoh: three agent processes and a world on loopback, intents through
the codec, signed, on links with latency, jitter and loss. The run must write exactly the
in-process run's steps.jsonl and count the same intents delivered."""

from __future__ import annotations

import pytest
from small_scenarios import small_scenario

from analysis.launch.orchestrator import run_distributed
from analysis.launch.run import run_team

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

RUN_TIMEOUT = 60.0    # wall-clock cap [s]; a healthy run takes a few seconds


def test_a_dec_mcts_run_over_zenoh_equals_the_in_process_run(tmp_path):
    sc = small_scenario({"team.agents": 3, "team.strategy": "dec_mcts", "run.steps": 5,
                         "planner.budget": 12, "planner.max_rounds": 3,
                         "comms.latency": 0.1, "comms.jitter": 0.1, "comms.loss": 0.2,
                         "seed": 4})
    printed: list[str] = []
    code, summary = run_distributed(sc, tmp_path / "zenoh", timeout=RUN_TIMEOUT,
                                    printer=printed.append, plot=False)
    assert code == 0, "\n".join(printed)
    memory = run_team(sc, tmp_path / "memory", plot=False)
    mem = (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert mem and (tmp_path / "zenoh" / "steps.jsonl").read_bytes() == mem
    assert summary["delivered_by_kind"] == memory["delivered_by_kind"]
    assert summary["delivered_by_kind"]["intent"] > 0
    assert summary["rejected"] == 0
