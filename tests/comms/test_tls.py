"""Mutual TLS with the run's own certificates (``searchtrack keys``, ``run --tls DIR``): a
run over TLS on loopback gives the in-memory run's log byte for byte, and a session without
a certificate of the run's CA, whether over TCP, over TLS with none, or with one from
another CA, cannot join (Zenoh refuses it at the handshake)."""

from __future__ import annotations

import json
import stat

import pytest
import zenoh

from analysis.launch.cli import main
from analysis.launch.orchestrator import free_port, run_distributed
from analysis.launch.run import run_team
from comms.certs import make_certificates, tls_settings
from comms.zenoh_transport import make_config
from world.scenario import Scenario, with_overrides

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    assert main(["keys", "--out", str(d), "--agents", "2"]) == 0
    return d


def test_keys_writes_a_ca_and_a_certificate_per_member(certs):
    for name in ("ca", "world", "agent0", "agent1"):
        assert (certs / f"{name}.pem").read_bytes().startswith(b"-----BEGIN CERTIFICATE")
        assert stat.S_IMODE((certs / f"{name}.key").stat().st_mode) == 0o600
    with pytest.raises(ValueError, match=r"no agent2.pem there"):
        tls_settings(certs, 2, listen=False)


def _client(endpoint: str, **tls) -> zenoh.Session:
    conf = make_config("client", connect=[endpoint])
    for path, value in tls.items():
        conf.insert_json5(path, json.dumps(value))
    return zenoh.open(conf)


def test_a_session_without_the_runs_certificate_cannot_join(certs, tmp_path):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = zenoh.open(make_config("router", listen=[endpoint], tls=(certs, "world")))
    try:
        ok = zenoh.open(make_config("client", connect=[endpoint], tls=(certs, 0)))
        ok.close()                                        # the positive control
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _client(endpoint.replace("tls/", "tcp/"))     # plain TCP
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _client(endpoint, **{"transport/link/tls/root_ca_certificate":
                                 str(certs / "ca.pem")})  # TLS, no certificate of its own
        other = tmp_path / "other"
        make_certificates(other, 1)
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(make_config("client", connect=[endpoint], tls=(other, 0)))
    finally:
        router.close()


def test_a_run_over_mutual_tls_equals_the_memory_run(certs, tmp_path):
    sc = with_overrides(Scenario(), {"grid.width": 300.0, "grid.height": 300.0,
                                     "run.steps": 12, "planner.budget": 4,
                                     "planner.samples": 2, "run.predictions": False})
    printed: list[str] = []
    code, summary = run_distributed(sc, tmp_path / "tls", timeout=90.0, printer=printed.append,
                                    plot=False, tls=certs)
    assert code == 0 and summary["rejected"] == 0, "\n".join(printed)
    assert " on tls/127.0.0.1:" in printed[0]
    run_team(sc, tmp_path / "memory", plot=False)
    assert (tmp_path / "tls" / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()
    assert main(["run", "--tls", str(certs), "--listen", "tcp/127.0.0.1:7447",
                 "--steps", "2", "--out", str(tmp_path / "bad")]) == 2


def test_the_access_control_list_holds_an_agent_to_its_own_identity(certs):
    """Over mutual TLS the world's router lets agent 0 publish on the run's message keys and
    hold its own liveliness token, and nothing else: a token in the world's or agent 1's
    name, or a publication outside the run's keys, never reaches the router."""
    import threading
    import time

    from comms.certs import access_control

    prefix = "searchtrack/aclrun000000"
    endpoint = f"tls/127.0.0.1:{free_port()}"
    conf = make_config("router", listen=[endpoint], tls=(certs, "world"))
    conf.insert_json5("access_control", json.dumps(access_control(prefix, 2)))
    router = zenoh.open(conf)
    puts: list[str] = []
    tokens: list[str] = []
    allowed = threading.Event()        # both allowed puts and the allowed token are in

    def heard(into: list[str]):
        def callback(sample) -> None:
            into.append(str(sample.key_expr))
            if len(puts) >= 2 and tokens:
                allowed.set()
        return callback

    subs = [router.declare_subscriber("searchtrack/**", heard(puts)),
            router.liveliness().declare_subscriber("searchtrack/**", heard(tokens))]
    agent = zenoh.open(make_config("client", connect=[endpoint], tls=(certs, 0)))
    try:
        deadline = time.monotonic() + 5.0      # the TLS session is up (this process's state)
        while not list(agent.info.routers_zid()) and time.monotonic() < deadline:
            time.sleep(0.01)
        for key in (f"{prefix}/to/world", f"{prefix}/to/team", f"{prefix}/alive/a0/h/1",
                    "searchtrack/otherrun0000/to/world"):
            agent.put(key, b"x")
        held = [agent.liveliness().declare_token(f"{prefix}/alive/{who}/h/1")
                for who in ("a0", "world", "a1")]
        assert allowed.wait(5.0), (puts, tokens)
        time.sleep(0.5)            # what is denied would have come by now
        assert sorted(puts) == [f"{prefix}/to/team", f"{prefix}/to/world"]
        assert tokens == [f"{prefix}/alive/a0/h/1"]
        for t in held:
            t.undeclare()
    finally:
        agent.close()
        for s in subs:
            s.undeclare()
        router.close()
