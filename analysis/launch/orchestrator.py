"""``searchtrack run``: the world and M agents as separate OS processes over Zenoh.

The orchestrator writes the resolved ``config.toml``, picks a free loopback port, starts the
world process (a Zenoh router listening on ``tcp/127.0.0.1:PORT``) and one process per agent
(a Zenoh client connecting to it), shows progress from ``steps.jsonl`` as the world writes it,
and tears everything down on success, Ctrl-C, a crashed child or a timeout. Children are
fresh interpreters (never forked with a session), get the run's HMAC key through their
environment (not their command line), die with the orchestrator (``PR_SET_PDEATHSIG`` and a
parent check in their loops), and leave the log readable up to the last completed step.

The orchestrator supervises the agents: one that dies (any signal, any exit code) is started
again with ``--resync`` (at most ``restart`` times per agent); the world hears of the death
by liveliness, flies its UAV meanwhile, and names the step it rejoins at. The scenario's
``[faults]`` are the planned version: the orchestrator SIGKILLs the agent after the line of
the step before ``kill_at`` and starts the one that rejoins at ``kill_at + down``.

Exit codes: 0 done; 2 bad input; 3 a child failed; 4 timeout; 130 interrupted.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from analysis.launch.children import PARENT_ENV, die_with_parent, status_mb
from analysis.launch.cluster import ClusterError
from analysis.launch.progress import Progress
from comms.codec import new_run
from comms.keys import Keyring, make_keyrings
from world.faults import Outages
from world.runtime import RESUME_LOG, read_complete_lines
from world.scenario import ConfigError, Scenario, dump_scenario, load_scenario

__all__ = ["COMPILE_TIME", "COMPILING", "EXIT_CHILD", "EXIT_INTERRUPT", "EXIT_TIMEOUT",
           "compiling_note", "free_port", "prepare_resume", "run_distributed"]

EXIT_CHILD, EXIT_TIMEOUT, EXIT_INTERRUPT = 3, 4, 130
KEY_ENV = "SEARCHTRACK_KEY"
T0_ENV = "SEARCHTRACK_T0"   # the orchestrator's start, time.monotonic() (one clock per host)


COMPILING = "compiling the planner's and the filter's kernels"   # an agent's log says so
COMPILE_TIME = "about 25 s for two agents on 2 cores, a minute for one alone"   # measured


def compiling_note(logs: list[Path]) -> str | None:
    """What to tell the user while the first step is awaited, if an agent's log says it is
    compiling the kernels (analysis/launch/processes.py): one line saying so, why, and about
    how long; None otherwise."""
    for log in logs:
        try:
            text = log.read_text(errors="replace")
        except OSError:
            continue
        if COMPILING in text:
            return (f"the agents are {COMPILING} for this machine (once per machine, or after "
                    f"the kernels' code changed: {COMPILE_TIME}; later runs load them in "
                    f"about a second); the steps follow")
    return None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` (an address of this machine) that nothing listens on now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def parse_tcp(endpoint: str) -> tuple[str, int]:
    """(host, port) of a ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` endpoint; ValueError naming
    it otherwise."""
    if not endpoint.startswith(("tcp/", "tls/")) or ":" not in endpoint[4:]:
        raise ValueError(f"--listen = {endpoint!r}: must be tcp/HOST:PORT (or tls/HOST:PORT "
                         f"with --tls)")
    host, _, port = endpoint[4:].rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536 or not host:
        raise ValueError(f"--listen = {endpoint!r}: must be tcp/HOST:PORT with a port in "
                         f"1 .. 65535")
    return host.strip("[]"), int(port)


def _wait_listening(endpoint: str, proc: subprocess.Popen, limit: float = 30.0) -> bool:
    host, port = parse_tcp(endpoint)
    host = "127.0.0.1" if host in ("0.0.0.0", "") else host
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False


def tail_jsonl(path: Path, offset: int = 0) -> tuple[list[dict], int]:
    """Complete new lines of a JSONL file from ``offset`` (a cut last line, as a killed run
    leaves it, is not yet complete), and the offset after them."""
    if not path.exists():
        return [], offset
    with path.open("rb") as fh:
        fh.seek(offset)
        data = fh.read()
    end = data.rfind(b"\n")
    if end < 0:
        return [], offset
    lines = []
    for x in data[:end].split(b"\n"):
        try:
            lines.append(json.loads(x))
        except ValueError:
            continue  # progress only: a line we cannot read is not shown
    return lines, offset + end + 1


class PeakMemory:
    """The peak memory of a run's processes, by role (``world``, ``agent<j>``; a restarted
    agent's lives together), sampled from ``/proc`` while they run: ``peak`` the kernel's
    high-water mark of the resident set (VmHWM, exact however seldom it is read; it counts the
    pages shared with other processes, e.g. the mapped libraries), ``anon`` the largest
    resident anonymous memory seen (RssAnon: the process's own heap and arrays)."""

    def __init__(self) -> None:
        self.peak: dict[str, float] = {}
        self.anon: dict[str, float] = {}

    def sample(self, role: str, pid: int | str) -> None:
        got = status_mb(pid)
        if got is not None:
            self.record(role, *got)

    def record(self, role: str, peak: float, anon: float) -> None:
        """A sample taken elsewhere (an agent on a Dask worker reports its own) [MB]."""
        self.peak[role] = max(self.peak.get(role, 0.0), peak)
        self.anon[role] = max(self.anon.get(role, 0.0), anon)

    def summary(self, agents: int) -> dict:
        """``peak_memory_mb`` and ``peak_anon_mb`` of ``summary.json``: the orchestrator's
        own, the world's, every agent's and their largest and mean [MB]."""
        self.sample("orchestrator", "self")
        out = {}
        for name, table in (("peak_memory_mb", self.peak), ("peak_anon_mb", self.anon)):
            each = [round(table[f"agent{j}"], 1) if f"agent{j}" in table else None
                    for j in range(agents)]
            seen = [x for x in each if x is not None]
            out[name] = {"orchestrator": round(table.get("orchestrator", 0.0), 1),
                         "world": round(table["world"], 1) if "world" in table else None,
                         "agent_max": max(seen) if seen else None,
                         "agent_mean": round(sum(seen) / len(seen), 1) if seen else None,
                         "agents": each}
        return out


def _teardown(procs: list[subprocess.Popen], grace: float = 5.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_distributed(scenario: Scenario, out: str | Path, timeout: float | None = None,
                    printer=print, zenoh_config: str | None = None,
                    plot: bool = True, restart: int = 3,
                    resume: bool = False, listen: str | None = None,
                    local_agents: int | None = None,
                    tls: str | Path | None = None, live: str | None = None,
                    record: str | Path | None = None,
                    executor: str | None = None) -> tuple[int, dict | None]:
    """Run ``scenario`` as processes; returns (exit code, summary or None). ``plot``: the
    world process draws ``run.png``; ``restart``: how many times an agent that dies is
    started again before its death fails the run; ``resume``: ``out`` holds an interrupted
    run (:func:`prepare_resume`): the re-run must equal its log; ``listen`` (tcp/ADDR:PORT)
    and ``local_agents`` K: the world listens there and only agents 0 .. K-1 start here, the
    command for each of the others, to run on another host, is printed (each one's keys in
    ``agent<j>.key``, or the shared ``run.key`` with ``comms.auth = "hmac"``, in the run
    directory, never on a command line); ``tls``: a folder of the
    run's certificates (``searchtrack keys``): every session uses mutual TLS; ``live``
    (HOST:PORT) and/or ``record`` (a new .mcap file): a viewer process beside the team
    (``searchtrack watch``, analysis/launch/watch.py) serves the live view there and/or
    records it (a recording from step 0: the world waits for the viewer before the run
    starts; a live view alone from the step the viewer is ready at); ``executor``
    (dask://HOST:PORT): agents ``local_agents`` .. M-1 (all by default) run on the workers
    of that Dask cluster (analysis/launch/cluster.py), the world listening on ``listen`` or,
    without it, on this host's address on the route to the scheduler."""
    t_start = time.monotonic()
    out = Path(out)
    m = scenario.team.agents
    scheduler = None
    if executor is not None:
        from analysis.launch.cluster import parse_executor, route_to

        scheduler = parse_executor(executor)
    local = (0 if executor is not None else m) if local_agents is None else local_agents
    if not 0 <= local <= m:
        raise ConfigError(f"--local-agents = {local_agents!r}: must be in [0, {m}] for a team "
                          f"of {m}")
    if local < m and scenario.faults.agent >= local:
        raise ConfigError(f"faults.agent = {scenario.faults.agent}: the orchestrator can kill "
                          f"on schedule only the agents it starts on this host, 0 .. "
                          f"{local - 1} (--local-agents {local})")
    scheme = "tls" if tls else "tcp"
    if scheduler is not None and listen is None:     # where the workers can reach the world
        try:
            here = route_to(scheduler)
        except OSError as exc:
            raise ConfigError(f"--executor {executor}: no route to the scheduler ({exc}); "
                              f"give the world's endpoint, --listen {scheme}/ADDR:PORT") from None
        host = f"[{here}]" if ":" in here else here
        listen = f"{scheme}/{host}:{free_port(here)}"
    if local < m and listen is None:
        raise ConfigError(f"--local-agents {local}: agents on other hosts need the world's "
                          f"endpoint, --listen tcp/ADDR:PORT")
    if listen is not None and not listen.startswith(scheme + "/"):
        raise ConfigError(f"--listen = {listen!r}: {'with' if tls else 'without'} --tls the "
                          f"endpoint must be {scheme}/ADDR:PORT")
    if tls is not None and (live is not None or record is not None):
        raise ConfigError("--live / --record with --tls: the viewer has no certificate of the "
                          "run, and the access control lets only members publish; run the "
                          "view without --tls, or export the run afterwards")
    if tls is not None:
        from comms.certs import certificate_hosts, tls_settings

        for node in ["world", *range(m if executor is not None else local)]:
            try:
                tls_settings(tls, node, listen=node == "world")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        host = (listen or "tls/127.0.0.1:0").partition("/")[2].rpartition(":")[0].strip("[]")
        valid = certificate_hosts(tls)
        if host not in valid:     # every agent, agent 0 here too, would fail the handshake
            raise ConfigError(f"--listen {listen}: the world's certificate in {tls} is valid "
                              f"for {', '.join(valid)}, not {host}: make the certificates "
                              f"for it, searchtrack keys --out {tls} --host {host}")
    run_id, key = new_run()
    pool = None                  # the Dask cluster's agents (analysis/launch/cluster.py)
    if scheduler is not None:    # the cluster first: a refusal touches nothing in ``out``
        from analysis.launch.cluster import DaskAgents

        pool = DaskAgents(scheduler, run_id, m - local, out / "logs")
    try:
        return _launch(scenario, out, run_id, key, printer, pool, local=local, listen=listen,
                       scheme=scheme, timeout=timeout, zenoh_config=zenoh_config, plot=plot,
                       restart=restart, resume=resume, tls=tls, live=live, record=record,
                       executor=executor, t_start=t_start)
    finally:
        if pool is not None:
            pool.close()


def _launch(scenario: Scenario, out: Path, run_id: str, key: bytes, printer,
            pool, *, local: int, listen: str | None, scheme: str, timeout: float | None,
            zenoh_config: str | None, plot: bool, restart: int, resume: bool,
            tls: str | Path | None, live: str | None, record: str | Path | None,
            executor: str | None, t_start: float) -> tuple[int, dict | None]:
    """The run of :func:`run_distributed` once its input is checked and its cluster (if
    any) joined: the run directory, the processes, their supervision, the summary."""
    m = scenario.team.agents
    restarts: list[dict] = []
    expect = ["--expect", str(out / RESUME_LOG)] if resume else []
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("steps.jsonl", "timings.jsonl", "summary.json", "run.png", "processes.json",
                  "run.key", "viewer.key", *(f"agent{j}.key" for j in range(m))):
        (out / stale).unlink(missing_ok=True)
    config = out / "config.toml"
    config.write_text(dump_scenario(scenario))
    endpoint = listen or f"{scheme}/127.0.0.1:{free_port()}"
    # the run's keys: every member's own Ed25519 keyring (comms/keys.py), or one HMAC key
    rings = make_keyrings(m) if scenario.comms.auth == "ed25519" else None

    def secret(node) -> str:
        if node == "viewer" and rings is not None:   # checks signatures, signs nothing
            return Keyring("viewer", None, rings["world"].public).to_text()
        return rings[node].to_text() if rings is not None else key.hex()

    def key_name(j: int) -> str:
        return f"agent{j}.key" if rings is not None else "run.key"

    for j in range(local, m if pool is None else local):
        # the key files of the agents started by hand on other hosts (mode 600); agents on
        # Dask workers get theirs sealed (analysis/launch/cluster.py), never on disk here
        key_file = out / key_name(j)
        key_file.touch(mode=0o600)
        key_file.chmod(0o600)
        key_file.write_text(secret(j) + "\n")
    viewer_key = out / "viewer.key"      # for `searchtrack watch` on another host
    viewer_key.touch(mode=0o600)
    viewer_key.chmod(0o600)
    viewer_key.write_text(secret("viewer") + "\n")
    viewing = live is not None or record is not None
    env = dict(os.environ, **{PARENT_ENV: str(os.getpid()), T0_ENV: repr(t_start)})
    # -P: the installed package, never a folder of the same name where the run starts
    base = [sys.executable, "-P", "-m", "analysis.launch.cli"]
    extra = ["--zenoh-config", zenoh_config] if zenoh_config else []
    if tls is not None:
        extra += ["--tls", str(Path(tls).resolve())]
    no_plot = [] if plot else ["--no-plot"]
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    procs: list = []
    files = []
    log_of: dict = {}            # process (or remote agent) -> its log

    def spawn(name: str, args: list[str], node) -> subprocess.Popen:
        fh = (logs / f"{name}.log").open("w")
        files.append(fh)
        p = subprocess.Popen(base + args, env={**env, KEY_ENV: secret(node)}, stdout=fh,
                             stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, preexec_fn=die_with_parent)
        procs.append(p)
        log_of[p] = logs / f"{name}.log"
        return p

    def start_agent(name: str, j: int, rejoin: int = 0, resync: bool = False):
        """Agent ``j`` here (a child process) or, past ``local``, on a Dask worker."""
        if j < local or pool is None:
            return spawn(name, agent_args(j, rejoin, resync), j)
        (logs / f"{name}.log").write_text("")
        files_there = {"config.toml": config.read_bytes()}
        there = ["--config", "config.toml", "--key-file", "agent.key"]
        if zenoh_config:
            files_there[Path(zenoh_config).name] = Path(zenoh_config).read_bytes()
            there += ["--zenoh-config", Path(zenoh_config).name]
        sealed = {"agent.key": (secret(j) + "\n").encode()}
        if tls is not None:
            from comms.certs import member_name

            for f in ("ca.pem", f"{member_name(j)}.pem", f"{member_name(j)}.key"):
                sealed[f"certs/{f}"] = (Path(tls) / f).read_bytes()
            there += ["--tls", "certs"]
        handle = pool.spawn(name, j, agent_args(j, rejoin, resync, where=there), files_there,
                            sealed)
        procs.append(handle)
        log_of[handle] = logs / f"{name}.log"
        return handle

    memory = PeakMemory()

    def sample_memory() -> None:
        memory.sample("world", world.pid)
        for j, a in enumerate(agents):
            if isinstance(a, subprocess.Popen):     # one on a worker reports its own
                memory.sample(f"agent{j}", a.pid)

    t0 = time.monotonic()
    code = 0
    agents: list[subprocess.Popen] = []
    try:
        # remote agents are started by hand: give their hellos ten minutes, and every agent
        # as long for the world's start (which waits for the last hello)
        # (on Dask workers too: a worker's machine may compile the kernels first)
        hello = ["--hello-timeout", "600"] if local < m else []
        start_wait = ["--start-timeout", "600"] if local < m else []
        # a recording starts at step 0: the world waits for the viewer; a live view alone
        # never delays the team (it shows the run from the step it is ready at)
        viewer_wait = ["--viewer-wait", "60"] if record is not None else []
        world = spawn("world", ["world", "--config", str(config), "--run-id", run_id,
                                "--listen", endpoint, "--out", str(out), *extra, *no_plot,
                                *expect, *hello, *viewer_wait], "world")
        if not _wait_listening(endpoint, world):
            printer(f"error: the world process did not start listening on {endpoint} "
                    f"(see {logs / 'world.log'})")
            return EXIT_CHILD, None
        def agent_args(j: int, rejoin: int = 0, resync: bool = False,
                       where: list[str] | None = None) -> list[str]:
            """``searchtrack agent``'s arguments; ``where``: its files' arguments (default:
            this host's config, Zenoh config and certificates)."""
            files_args = ["--config", str(config), *extra] if where is None else where
            return ["agent", "--id", str(j), *files_args, "--run-id", run_id,
                    "--connect", endpoint, *start_wait,
                    *(["--rejoin", str(rejoin)] if rejoin else []),
                    *(["--resync"] if resync else []),
                    *(["--viewer"] if record is not None else [])]

        viewer = None
        if viewing:
            view_args = ["watch", "--connect", endpoint, "--run", run_id, *(
                ["--listen", live] if live is not None else ["--no-server"]), *(
                ["--record", str(Path(record).resolve())] if record is not None else []),
                *(["--zenoh-config", zenoh_config] if zenoh_config else [])]
            viewer = spawn("viewer", view_args, "viewer")
            if live is not None:
                printer(f"live view: ws://{live} (Foxglove or Lichtblick: Open connection; "
                        f"layout docs/foxglove/searchtrack.json)")
            if record is not None:
                printer(f"recording the live view's topics to {record}")
        agents = [start_agent(f"agent{j}", j) for j in range(m if pool else local)]
        _write_processes(out, world, agents, restarts)
        printer(f"run {run_id}: world pid {world.pid} on {endpoint}, agents "
                f"{[a.pid for a in agents[:local]]}"
                + (f" here, {m - local} on the Dask cluster at {executor}" if pool else "")
                + f"; logs in {logs}")
        if pool is not None and parse_tcp(endpoint)[0] in ("127.0.0.1", "::1", "localhost"):
            far = sorted(w for w in pool.workers() or () if "127.0.0.1" not in w)
            if far:             # those workers' agents will not reach the world
                printer(f"warning: the world listens on {endpoint}, on loopback, but workers "
                        f"{', '.join(far)} are elsewhere; give --listen an address they "
                        f"reach")
        if local < m and pool is None:
            names = sorted({key_name(j) for j in range(local, m)})
            # the printed command names each file by its name in the folder it is copied to
            zenoh_name = Path(zenoh_config).name if zenoh_config else None
            run_there = "then, in that folder, run one command per agent:"
            printer(f"waiting for agents {local} .. {m - 1} from other hosts (10 min). Copy "
                    f"{config}{f', {zenoh_config}' if zenoh_config else ''} and the key file "
                    f"({', '.join(names)} in {out}) into a folder there"
                    + ("," if tls is not None else f"; {run_there}"))
            if tls is not None:
                printer(f"and, from {tls}, ca.pem and each agent's agent<j>.pem and "
                        f"agent<j>.key into a folder certs/ in it; {run_there}")
            remote = ["--zenoh-config", zenoh_name] if zenoh_name else []
            remote += ["--tls", "certs"] if tls is not None else []
            for j in range(local, m):
                printer("  searchtrack agent " + " ".join(
                    ["--id", str(j), "--config", "config.toml", "--key-file", key_name(j),
                     "--run-id", run_id, "--connect", endpoint, *remote, *start_wait]))
        offset, done = 0, 0
        told = False           # the compiling note printed (or the first step came)
        progress = Progress(scenario.run.steps, scenario.world.dt, printer, t0)
        outages = Outages.of(scenario)
        planned: set[int] = set()         # pids the orchestrator killed by the schedule
        crashes = {j: 0 for j in range(scenario.team.agents)}
        while True:
            sample_memory()
            if pool is not None:
                started = [e for e in pool.events() if e["kind"] == "started"]
                for e in started:
                    printer(f"{e['name']}: pid {e['pid']} on {e['host']} (Dask worker "
                            f"{e['worker']})")
                    for r in restarts:           # a restart's pid, now that it is known
                        if r.get("name") == e["name"]:
                            r["pid"] = e["pid"]
                if started:
                    _write_processes(out, world, agents, restarts)
            lines, offset = tail_jsonl(out / "steps.jsonl", offset)
            if not told and not lines and done == 0:
                note = compiling_note([logs / f"agent{j}.log"
                                       for j in range(m if pool else local)])
                if note is not None:
                    printer(note)
                    told = True
            told = told or bool(lines)
            for line in lines:
                done = line["step"] + 1
                progress(line)
                j = outages.agent
                if j >= 0 and line["step"] == outages.kill_at - 1:
                    # the fault: kill the agent's process (it must not see step kill_at),
                    # and start the one that rejoins at step ``back``
                    old = agents[j]
                    planned.add(old.pid)
                    old.kill()
                    old.wait()
                    printer(f"fault: killed agent {j} (pid {old.pid}) at step "
                            f"{outages.kill_at}")
                    if outages.back < scenario.run.steps:
                        agents[j] = spawn(f"agent{j}.restart{len(restarts) + 1}",
                                          agent_args(j, outages.back), j)
                        restarts.append({"agent": j, "step": outages.back,
                                         "killed_pid": old.pid, "pid": agents[j].pid})
                        printer(f"fault: agent {j} restarted (pid {agents[j].pid}), back at "
                                f"step {outages.back}")
                    _write_processes(out, world, agents, restarts)
            if viewer is not None and viewer.poll() is not None and viewer.returncode != 0:
                why = (viewer.returncode, logs / "viewer.log")
                viewer = None
                if record is not None:      # the world waits for it: the run cannot start
                    printer(f"error: the viewer exited with {_exit_text(why[0])} (see "
                            f"{why[1]}), so there is nothing to record: the run stops")
                    code = EXIT_CHILD
                    break
                printer(f"error: the viewer exited with {_exit_text(why[0])} (see {why[1]}); "
                        f"the run goes on without a live view")
            rc = world.poll()
            if rc is not None:
                if rc != 0:
                    lines, offset = tail_jsonl(out / "steps.jsonl", offset)
                    done = lines[-1]["step"] + 1 if lines else done
                    printer(f"error: the world process exited with {_exit_text(rc)} after "
                            f"{done} of {scenario.run.steps} steps (see {logs / 'world.log'}); "
                            f"the log is complete up to step {done - 1}. Continue the run "
                            f"with: searchtrack run --resume {out}")
                    code = EXIT_CHILD
                break
            failed = [(j, a) for j, a in enumerate(agents)
                      if a.poll() is not None and a.returncode != 0 and a.pid not in planned]
            if pool is not None and pool.failure:     # no restart can help
                raise ClusterError(pool.failure)
            for j, a in failed:
                name = log_of[a]
                how = (f"was lost with its Dask worker {a.worker}" if getattr(a, "lost", False)
                       else f"failed on Dask worker {a.worker} ({a.error})"
                       if getattr(a, "error", None) else f"exited with {_exit_text(a.returncode)}")
                if crashes[j] >= restart:
                    printer(f"error: agent {j} {how} (see {name}); it was restarted "
                            f"{restart} times already")
                    code = EXIT_CHILD
                    break
                crashes[j] += 1
                agents[j] = start_agent(f"agent{j}.crash{crashes[j]}", j, resync=True)
                restarts.append({"agent": j, "step": None, "exit": a.returncode,
                                 "killed_pid": a.pid, "pid": agents[j].pid,
                                 **({"worker": a.worker, "new_worker": agents[j].worker,
                                     "lost": a.lost, "name": f"agent{j}.crash{crashes[j]}"}
                                    if pool and j >= local else {})})
                where = (f"on Dask worker {agents[j].worker}"
                         if getattr(agents[j], "worker", None) else f"pid {agents[j].pid}")
                pid = a.pid if a.pid is not None else "unknown: it had not started"
                printer(f"agent {j} (pid {pid}) {how}: restarted ({where}, restart "
                        f"{crashes[j]} of {restart}); see {name}")
                _write_processes(out, world, agents, restarts)
            if code:
                break
            if timeout is not None and time.monotonic() - t0 > timeout:
                printer(f"error: timeout after {timeout:.0f} s at step {done}/{scenario.run.steps}")
                code = EXIT_TIMEOUT
                break
            time.sleep(0.1)
        if code == 0:
            deadline = time.monotonic() + 15.0
            waiting = [*agents, *([viewer] if viewer is not None else [])]
            while time.monotonic() < deadline and any(a.poll() is None for a in waiting):
                sample_memory()
                time.sleep(0.05)
            if viewer is not None and viewer.poll() is not None and viewer.returncode != 0:
                # a viewer that failed while the (short) run was already ending: said too
                printer(f"error: the viewer exited with {_exit_text(viewer.returncode)} (see "
                        f"{logs / 'viewer.log'}); the run goes on without a live view")
    except KeyboardInterrupt:
        printer("interrupted: stopping every process")
        code = EXIT_INTERRUPT
    except ClusterError as exc:        # the Dask cluster failed: its scheduler gone, say
        try:                            # (the agents may have run on: did the world finish?)
            world.wait(5.0)
        except subprocess.TimeoutExpired:
            pass
        lines, _ = tail_jsonl(out / "steps.jsonl")
        if world.returncode == 0 and len(lines) == scenario.run.steps:
            printer(f"warning: {exc}, at the run's end: its log is complete")
        else:
            printer(f"error: {exc}; the run stops after {len(lines)} of {scenario.run.steps} "
                    f"steps, its log complete up to there. Continue it with: searchtrack run "
                    f"--resume {out} --executor {executor}")
            code = EXIT_CHILD
    finally:
        _teardown(procs)
        if pool is not None:
            pool.close()            # the tasks' last log lines, then leave the cluster
            for j, a in enumerate(agents):
                if getattr(a, "peak_mb", None) is not None:
                    memory.record(f"agent{j}", a.peak_mb, a.anon_mb)
            _write_processes(out, world, agents, restarts)
        for fh in files:
            fh.close()
    summary = None
    if code == 0 and resume:
        (out / RESUME_LOG).unlink(missing_ok=True)   # the new log holds all of it now
    if (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
        summary["wall_s"] = time.monotonic() - t_start
        summary.update(memory.summary(m))
        _rejoin_steps(out / "steps.jsonl", restarts)
        summary["restarts"] = [{"agent": r["agent"], "step": r["step"],
                                **({"exit": r["exit"]} if "exit" in r else {})}
                               for r in restarts]
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return code, summary


def prepare_resume(run_dir: str | Path) -> tuple[Scenario, int | None]:
    """Make an interrupted run directory ready to go on: its scenario (its own config.toml)
    and how many steps its log completed (None: it is complete, nothing to do). The longest
    log written so far (a resume may itself be interrupted) is kept as ``steps.interrupted.
    jsonl``, which the re-run must equal line for line; ``steps.jsonl`` starts afresh."""
    run_dir = Path(run_dir)
    config = run_dir / "config.toml"
    if not config.exists():
        raise ConfigError(f"--resume {run_dir}: no config.toml there, so it is not a run "
                          f"directory")
    scenario = load_scenario(config)
    log, kept = run_dir / "steps.jsonl", run_dir / RESUME_LOG
    lines, old = read_complete_lines(log), read_complete_lines(kept)
    done = max(len(lines), len(old))
    if done >= scenario.run.steps or (not kept.exists() and (run_dir / "summary.json").exists()
                                      and lines):
        return scenario, None
    if len(lines) >= len(old):
        kept.write_bytes(b"".join(x + b"\n" for x in lines))
    log.unlink(missing_ok=True)
    for stale in ("timings.jsonl", "summary.json"):
        (run_dir / stale).unlink(missing_ok=True)
    return scenario, done


def _exit_text(rc: int) -> str:
    if rc < 0:
        try:
            return f"signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"signal {-rc}"
    return f"code {rc}"


def _rejoin_steps(steps: Path, restarts: list[dict]) -> None:
    """Fill in the step each crash restart rejoined at (the world chose it; the log's records
    say ``rejoined``), in order per agent; None if the run ended first."""
    lines, _ = tail_jsonl(steps)
    seen: dict[int, list[int]] = {}
    for line in lines:
        for rec in line["agents"]:
            if rec.get("rejoined"):
                seen.setdefault(rec["agent"], []).append(line["step"])
    for r in restarts:
        got = seen.get(r["agent"], [])
        step = got.pop(0) if got else None
        if r["step"] is None:
            r["step"] = step


def _write_processes(out: Path, world: subprocess.Popen, agents: list,
                     restarts: list[dict]) -> None:
    """``processes.json``: role -> pid of the run's processes now (an agent on a Dask
    worker: its pid on its host, None until it reported it), ``hosts``: role -> its pid, its
    host and the Dask worker it runs on (None for a child of this process), and the
    restarts so far (rewritten whole, atomically, on every change)."""
    here = socket.gethostname()
    doc = {"world": world.pid, **{f"agent{j}": a.pid for j, a in enumerate(agents)},
           "hosts": {"world": {"pid": world.pid, "host": here, "worker": None},
                     **{f"agent{j}": a.where() if hasattr(a, "where") else
                        {"pid": a.pid, "host": here, "worker": None}
                        for j, a in enumerate(agents)}},
           "restarts": restarts}
    tmp = out / "processes.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(out / "processes.json")


def child_alive() -> bool:
    """In a child: is the orchestrator that started it still there?"""
    parent = os.environ.get(PARENT_ENV)
    return parent is None or os.getppid() == int(parent)


def run_start() -> float | None:
    """In a child: the orchestrator's start (time.monotonic()), if it gave one."""
    value = os.environ.get(T0_ENV)
    try:
        return float(value) if value else None
    except ValueError:
        return None


def run_key(key_file: str | Path | None = None):
    """In a child: its keys, from ``key_file`` (an agent on another host: the run directory's
    ``agent<j>.key`` or ``run.key``) or the environment (the orchestrator's children): its
    :class:`comms.keys.Keyring` (``comms.auth = "ed25519"``) or the run's HMAC key (bytes)."""
    if key_file is not None:
        try:
            value = Path(key_file).read_text().strip()
        except OSError as exc:
            raise SystemExit(f"error: --key-file {key_file}: {exc.strerror}") from None
    else:
        value = os.environ.get(KEY_ENV)
    if not value:
        raise SystemExit(f"error: {KEY_ENV} is not set and no --key-file was given: the run's "
                         f"key comes from the orchestrator (searchtrack run), or from its "
                         f"run.key for an agent on another host")
    if value.startswith("{"):
        from comms.keys import Keyring

        try:
            return Keyring.from_text(value)
        except ValueError as exc:
            raise SystemExit(f"error: the key ({key_file or KEY_ENV}): {exc}") from None
    try:
        return bytes.fromhex(value)
    except ValueError:
        raise SystemExit(f"error: the key ({key_file or KEY_ENV}) must be hex or a "
                         f"searchtrack keyring") from None
