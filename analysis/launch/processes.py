"""The process shells of a distributed run: ``searchtrack world`` and ``searchtrack agent``.

Each opens its own Zenoh session inside its own process and runs the same runtime as the
in-process team; nothing here computes anything. SIGTERM ends a shell cleanly (the session is
closed, the log keeps every completed step).
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from analysis.launch.cluster import PRIVATE_ENV, remove_key, remove_secrets
from analysis.launch.orchestrator import COMPILE_TIME, COMPILING, child_alive, run_key, run_start
from analysis.launch.run import summarize, write_outputs
from comms.messages import Shutdown, Telemetry
from world.core import WorldCore
from world.runtime import WorldRuntime, read_complete_lines
from world.scenario import dump_scenario, load_scenario
from world.telemetry import TelemetryRates

__all__ = ["agent_main", "world_main"]


def _terminate_on_sigterm() -> None:
    def handler(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)


def _return_freed_memory(every: float = 1.0) -> None:
    """Hand the memory freed on the heap back to the system every ``every`` seconds (glibc's
    ``malloc_trim``, from a daemon thread): the planner's large temporary arrays, once freed,
    otherwise stay in the process's heap, which grows by tens of MB over a run. Without
    glibc, nothing; ``SEARCHTRACK_TRIM=0`` in the environment turns it off (to measure it).
    (A fixed ``mmap`` threshold would return them too, at about 25 % more CPU per step.)"""
    import ctypes
    import os
    import threading

    if os.environ.get("SEARCHTRACK_TRIM", "1") == "0":
        return
    try:
        trim = ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return

    def loop() -> None:
        while True:
            time.sleep(every)
            trim(0)

    threading.Thread(target=loop, name="malloc-trim", daemon=True).start()


def _unused_kernels(scenario) -> set[str]:
    """The compiled kernels no agent of ``scenario`` calls: the street walk's prediction
    without streets in the filter, the range sensor's bound in a team without one."""
    skip = set()
    t = scenario.target
    if not (t.model == "streets" and t.filter_model == "truth"):    # agents.filter_motion
        skip.add("predict_road")
    if all(scenario.sensor_of(j).kind != "range" for j in range(scenario.team.agents)):
        skip.add("horizon_bound_range")
    return skip


def world_main(config: Path, run_id: str, listen: str, out: Path,
               zenoh_config: str | None = None, wait_timeout: float = 120.0,
               plot: bool = True, expect: Path | None = None,
               hello_timeout: float | None = None, tls: Path | None = None,
               viewer_wait: float = 0.0) -> int:
    """The world process: a Zenoh router, the world core, the run's log and summary (and
    ``run.png`` if ``plot``); ``expect``: the interrupted log a resumed run must equal;
    ``viewer_wait`` > 0: wait that long [s] for a viewer before the run starts."""
    from comms.zenoh_transport import ZenohEndpoint, make_config

    _terminate_on_sigterm()
    scenario = load_scenario(config)
    t0 = time.perf_counter()
    t_mono = time.monotonic()
    from comms.certs import access_control

    # over TLS, what each authenticated agent may send (comms/certs.py)
    access = access_control(f"searchtrack/{run_id}", scenario.team.agents) if tls else None
    ep = ZenohEndpoint("world", run_id, run_key(),
                       make_config("router", listen=[listen], config_file=zenoh_config,
                                   tls=(tls, "world") if tls else None, access=access))
    # viewers that join at any time ask for the run's config (analysis/launch/watch.py)
    ep.serve("config", Telemetry(step=0, record={"config": dump_scenario(scenario),
                                                 "run": run_id}, belief=np.zeros((0, 0))))
    rt = WorldRuntime(WorldCore(scenario), ep, out, wait_timeout=wait_timeout,
                      alive=child_alive,
                      expected=read_complete_lines(expect) if expect else None,
                      hello_timeout=hello_timeout, viewer_wait=viewer_wait)
    try:
        lines = rt.run()
        summary = summarize(scenario, lines, time.perf_counter() - t0)
        origin = run_start()
        summary["startup_s"] = rt.start_time - (origin if origin is not None else t_mono)
        summary["loop_s"] = rt.loop_s
        summary["delivered_by_kind"] = rt.delivered_by_kind()
        summary["crashes"] = rt.crashes
        summary.update({"transport": "zenoh",
                        "agent_pids": [rt.pids[j] for j in sorted(rt.pids)],
                        "rejected": ep.rejected, "rejected_reasons": dict(ep.reasons)})
        write_outputs(scenario, lines, summary, Path(out), plot)
        time.sleep(0.2)  # let the shutdown reach the agents before the router closes
        return 0
    except BaseException as exc:
        rt.abort(f"world stopped: {type(exc).__name__}")
        if isinstance(exc, SystemExit | KeyboardInterrupt):
            raise
        print(f"world: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        ep.close()


def agent_main(agent: int, config: Path, run_id: str, connect: str,
               zenoh_config: str | None = None, wait_timeout: float = 120.0,
               rejoin: int = 0, resync: bool = False, key_file: Path | None = None,
               tls: Path | None = None, telemetry: TelemetryRates | None = None,
               viewer: bool = False, start_timeout: float | None = None) -> int:
    """An agent process: a Zenoh client, the agent core and its runtime (``rejoin`` k > 0:
    the agent restarted after its outage of ``[faults]``, back at step k; ``resync``:
    restarted after a crash, back at the step the world names; ``start_timeout``: how long
    to wait for the world's start, default ``wait_timeout``)."""
    # first of all (before the heavy imports): a SIGTERM ends the process cleanly, and an
    # agent on a Dask worker takes its key and certificates with it, also when its worker
    # dies first (it then gets SIGTERM: PR_SET_PDEATHSIG)
    _terminate_on_sigterm()
    atexit.register(remove_secrets, os.environ.get(PRIVATE_ENV))
    # the agent's modules (and with them Numba) here, not at the top: the world needs none
    from agents import kernels
    from agents.runtime import AgentRuntime, RunAborted
    from analysis.launch.run import build_agent, link_limits
    from comms.zenoh_transport import ZenohEndpoint, ZenohError, make_config

    scenario = load_scenario(config)
    if not 0 <= agent < scenario.team.agents:
        print(f"agent: --id = {agent}: must be in [0, {scenario.team.agents - 1}] for a team "
              f"of {scenario.team.agents}", file=sys.stderr)
        return 2
    # compiled kernels: loaded from the cache, or (first run on this machine) compiled, the
    # team's agents splitting the work between them (agents.kernels.warm_up); not those this
    # run never calls (the street walk's, the range sensor's bound)
    skip = _unused_kernels(scenario)
    cold = kernels.cold_groups(skip)
    if cold:
        # the orchestrator relays this line (it waits for the first step meanwhile)
        print(f"{COMPILING} (groups {cold}): the first run on this machine, or the kernels' "
              f"code changed; {COMPILE_TIME}, once: later runs load them from the cache",
              flush=True)
    kernels.warm_up(first=agent, skip=skip)
    _return_freed_memory()
    key = run_key(key_file)
    remove_key(os.environ.get(PRIVATE_ENV))    # (on a Dask worker: read, so off the disk)
    if getattr(key, "node", agent) != agent:
        print(f"agent: --id = {agent}, but the key given is agent {key.node}'s",
              file=sys.stderr)
        return 2
    # a restarted process subscribes without recovery: a recovering subscriber would fetch
    # its predecessor's traffic from the publishers' caches; it gets what it needs by the
    # rejoin (world/faults.py) instead
    try:
        ep = ZenohEndpoint(agent, run_id, key,
                           make_config("client", connect=[connect], config_file=zenoh_config,
                                       tls=(tls, agent) if tls else None),
                           recover=not (rejoin or resync))
    except ZenohError as exc:       # by hand on another host, a wrong address is likely
        reason = str(exc).partition("  at /")[0]       # (Zenoh's source location left out)
        made = ", and the world's certificate made for it (searchtrack keys --host)"
        print(f"agent {agent}: could not reach the world at {connect} ({reason}). Is its run "
              f"waiting for agents, and that address reachable from here{made if tls else ''}?",
              file=sys.stderr)
        return 1
    rt = AgentRuntime(build_agent(scenario, agent, restart=rejoin), ep, link_limits(scenario),
                      scenario.seed, wait_timeout, alive=child_alive, start_step=rejoin,
                      stop_when_down=False,
                      rebuild=(lambda k: build_agent(scenario, agent, restart=k)) if resync
                      else None, telemetry=telemetry, viewer=viewer,
                      start_timeout=start_timeout)
    try:
        rt.run()
        # linger until the world says the run is over, so the last messages get out
        deadline = time.monotonic() + 10.0
        while not rt.complete and time.monotonic() < deadline:
            env = ep.recv(0.1)
            if env is not None and isinstance(env.msg, Shutdown):
                break
        return 0
    except RunAborted as exc:        # (its message names the agent)
        print(exc, file=sys.stderr, flush=True)
        return 1
    finally:
        ep.close()
