"""Tests of the start of a distributed run (agents/runtime.py, world/runtime.py over Zenoh on
loopback): an agent may connect and say hello before the world has subscribed — the
orchestrator starts the agents as soon as the world's router accepts TCP connections, which
is about half a second before ``zenoh.open`` returns in the world and its subscribers exist —
and the run must still start."""

from __future__ import annotations

import threading

import pytest
import zenoh
from small_scenarios import small_scenario

from agents.runtime import AgentRuntime
from analysis.launch.orchestrator import free_port
from analysis.launch.run import build_agent, link_limits
from comms.codec import new_run
from comms.zenoh_transport import ZenohEndpoint, make_config
from world.core import WorldCore
from world.runtime import WorldAborted, WorldRuntime

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback


def test_agent_that_says_hello_before_the_world_subscribes_still_joins(tmp_path, wait_for):
    """An agent whose hello went out before the world's endpoint existed is still taken into
    the run: the world gets its hello (or a repeat of it) and the run completes."""
    sc = small_scenario({"run.steps": 2, "team.agents": 1}, defaults=("team.spacing",))
    run, key = new_run()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(make_config("router", listen=[endpoint]))
    agent_ep = ZenohEndpoint(0, run, key, make_config("client", connect=[endpoint]))
    agent = AgentRuntime(build_agent(sc, 0, predictions=False), agent_ep, link_limits(sc),
                         sc.seed, wait_timeout=20.0)
    errors: list[BaseException] = []

    def agent_main() -> None:
        try:
            agent.run()
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=agent_main, daemon=True)
    thread.start()
    # the hello is out, nobody listened yet
    wait_for(lambda: agent_ep.sent_msgs, 10.0, "the agent's first hello")
    world_ep = ZenohEndpoint("world", run, key, make_config("client", connect=[endpoint]))
    world = WorldRuntime(WorldCore(sc), world_ep, tmp_path, wait_timeout=8.0)
    lines, failure = [], None
    try:
        lines = world.run()
    except WorldAborted as exc:
        failure = str(exc)
        world.abort("test over")
    finally:
        thread.join(25.0)
        world_ep.close()
        agent_ep.close()
        router.close()
    assert failure is None, f"the run did not start: {failure}"
    assert len(lines) == sc.run.steps
    assert not errors, errors
