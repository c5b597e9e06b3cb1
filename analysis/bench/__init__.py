"""Benchmarks (never tests): each prints a table and can write JSON
(``searchtrack bench NAME [--json FILE]``).

- ``filter``: one step of the grid filter, compiled and NumPy (compute.py)
- ``planner``: plan decision time against the horizon, the cost estimators (compute.py)
- ``comms``: the comms layer against raw Zenoh between two processes, signing (comms.py)
- ``liveliness``: how fast a crashed process is noticed (comms.py)
- ``run``: the default scenario end to end, over Zenoh and in memory (runs.py)
- ``study``: a study's runs per hour per transport and worker count (runs.py)
- ``chaos``: faults at scale, an agent SIGKILLed every K steps of a large team (chaos.py)
- ``relay``: the team's belief divergence under a comm range, relaying off and on (relay.py)
- ``view``: what the live view costs a team, and how fast a run exports (view.py)
- ``cluster``: a team's start-up with its agents on Dask workers against one host (cluster.py)

common.py holds what they share (timing, :func:`write_json`).
"""

from analysis.bench.chaos import bench_chaos, format_chaos_table
from analysis.bench.cluster import bench_cluster, format_cluster_table
from analysis.bench.common import write_json
from analysis.bench.comms import (
    bench_comms,
    bench_liveliness,
    format_comms_table,
    format_liveliness_table,
)
from analysis.bench.compute import (
    bench_filter,
    bench_planner,
    format_filter_table,
    format_planner_table,
)
from analysis.bench.relay import bench_relay, format_relay_table
from analysis.bench.runs import bench_run, bench_study, format_run_table, format_study_table
from analysis.bench.view import bench_view, format_view_table

__all__ = ["bench_chaos", "bench_cluster", "bench_comms", "bench_filter", "bench_liveliness",
           "bench_planner", "bench_relay", "bench_run", "bench_study", "bench_view",
           "format_chaos_table", "format_cluster_table", "format_comms_table",
           "format_filter_table", "format_liveliness_table", "format_planner_table",
           "format_relay_table", "format_run_table", "format_study_table", "format_view_table",
           "write_json"]
