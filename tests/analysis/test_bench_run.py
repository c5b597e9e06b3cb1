"""The large-team rows of ``bench run``: their scenarios and what they read from a log."""

from __future__ import annotations

import json

from analysis.bench.runs import _rounds, format_run_table, large_team
from world.scenario import Scenario, with_overrides


def test_large_teams_keep_the_density_and_64_is_the_issue_scenario():
    """About 0.5 km^2 per UAV at every size; M = 64 is exactly the 64-UAV scenario (5600 m
    square, 10 m cells, 1500 m range) in the grid formation."""
    for m in (16, 32, 64):
        sc = with_overrides(Scenario(), large_team(m))
        assert abs(sc.grid.width * sc.grid.height / m / 1e6 - 0.5) < 0.02
        assert sc.team.formation == "grid" and sc.team.agents == m
    assert large_team(64) == {"team.agents": 64, "grid.width": 5600.0, "grid.height": 5600.0,
                              "grid.cell": 10.0, "comms.comm_range": 1500.0,
                              "team.formation": "grid"}


def test_rounds_per_step_read_plan_rounds_when_the_log_has_them(tmp_path):
    """The mean of ``plan_rounds`` if the steps carry it (None if not), and of ``rounds``."""
    log = tmp_path / "steps.jsonl"
    log.write_text("".join(json.dumps(x) + "\n" for x in ({"step": 0, "rounds": 1},
                                                          {"step": 1, "rounds": 2})))
    assert _rounds(log) == (None, 1.5)
    log.write_text("".join(json.dumps(x) + "\n" for x in (
        {"step": 0, "rounds": 1, "plan_rounds": 4}, {"step": 1, "rounds": 1, "plan_rounds": 6})))
    assert _rounds(log) == (5.0, 1.0)


def test_the_table_shows_the_large_rows_and_memory():
    row = {"agents": 2, "steps": 40, "memory_s": 1.0, "zenoh_s": 2.0, "startup_s_zenoh": 1.0,
           "overhead_pct": 100.0, "realtime_x_zenoh": 20.0, "loop_realtime_x_zenoh": 40.0,
           "identical_logs": True, "agent_peak_mb": 180.0, "agent_anon_mb": 90.0,
           "world_peak_mb": 120.0}
    big = {"agents": 64, "side_m": 5600.0, "steps": 40, "predictions": False, "zenoh_s": 80.0,
           "startup_s_zenoh": 9.0, "realtime_x_zenoh": 0.5, "loop_realtime_x_zenoh": 0.56,
           "plan_rounds_per_step": None, "rounds_per_step": 1.0, "agent_peak_mb": 200.0,
           "agent_anon_mb": 100.0, "world_peak_mb": 130.0}
    text = format_run_table({"rows": [row], "large": [big], "cores": 2})
    assert "run.predictions = false" in text
    last = text.splitlines()[-1].split()
    assert last[:2] == ["64", "5600"] and "-" in last and "(" in text
