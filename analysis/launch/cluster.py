"""Agents on Dask workers: ``searchtrack run --executor dask://HOST:PORT``.

The orchestrator (analysis/launch/orchestrator.py) runs the world on the launching host and
hands each agent to :class:`DaskAgents`, which starts it on a worker of an existing Dask
cluster as a Dask task, :func:`agent_task`, that runs ``searchtrack agent`` there as its own
OS process and stays with it until it ends. What the orchestrator holds for it is a
:class:`RemoteAgent`, which answers ``poll``, ``wait``, ``kill`` and ``send_signal`` like the
``subprocess.Popen`` of a local agent, so that one supervision loop serves both.

- **Placement**: round-robin over the workers (sorted by address), each agent a task pinned
  to its worker (``workers=[address]``, no other worker allowed: Dask must not re-run an
  agent elsewhere on its own, as a fresh agent would not rejoin). A task holds one of its
  worker's threads for the whole run, so the workers' threads must be at least the agents
  placed on them (refused with the numbers otherwise).
- **Secrets**: the agent's key (and, with ``--tls``, the run's CA and the agent's certificate
  and private key) reach the worker as :class:`Sealed` data scattered straight from this
  client to that worker (``direct=True``: the scheduler holds only its key; through the
  scheduler, which does not log it, if this host cannot reach the worker), whose ``repr`` is
  ``<sealed ...>``, so neither a task's arguments in the dashboard nor a log shows them. The
  task writes them with mode 600 into a private folder (mode 700); the agent reads its key
  with ``--key-file``, never from its command line, and removes key and certificates as it
  ends (also when its worker died first: it then gets SIGTERM); the task removes the folder,
  and every run sweeps the workers' folders whose worker process is gone.
- **Supervision**: the task reports the agent's pid, host and worker, streams its log back
  (Dask events on the run's topic, about once a second; the orchestrator writes them to the
  run directory's ``logs/``) and returns its exit code. A worker that leaves the cluster
  takes its agents down with it (they die with their worker process); the orchestrator sees
  it gone, the world declares them down by liveliness, and with restarts left they are
  started again, with ``--resync``, on a worker still there.
- **Stopping**: every agent has a Dask ``Event``; setting it (``kill`` / ``send_signal``, on
  Ctrl-C or a dead world) makes its task end the process (SIGTERM, then SIGKILL after 5 s).
  An agent whose orchestrator vanished without a word ends by itself once the world is gone
  (the world dies with its orchestrator; agents abort on the world's death).
"""

from __future__ import annotations

import codecs
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from analysis.launch.children import PARENT_ENV, die_with_parent, status_mb
from world.scenario import ConfigError

__all__ = ["DaskAgents", "RemoteAgent", "Sealed", "agent_task", "parse_executor",
           "route_to"]

WORKER_LOST = -int(signal.SIGKILL)      # the exit a lost worker's agent is given
CONNECT_TIMEOUT = 30.0                    # [s] for the scheduler to answer
PRIVATE_ENV = "SEARCHTRACK_PRIVATE_DIR"   # the agent removes its private folder as it ends
PREFIX = "searchtrack-agent-"             # private folders: PREFIX<run>-<name>-<random>
OWNER = ".owner"                          # in each: the pid of the worker process it is for


def parse_executor(executor: str) -> str:
    """The scheduler's ``tcp://HOST:PORT`` of ``--executor dask://HOST:PORT``; ConfigError
    naming the value and the form otherwise."""
    host, _, port = executor.removeprefix("dask://").rpartition(":")
    if not executor.startswith("dask://") or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise ConfigError(f"--executor = {executor!r}: must be dask://HOST:PORT, the address "
                          f"of a Dask scheduler (dask scheduler prints it)")
    return f"tcp://{host}:{port}"


def route_to(address: str) -> str:
    """This host's address on the route to ``address`` (tcp://HOST:PORT): the one a worker
    that reaches the scheduler can most likely reach this host at (no packet is sent)."""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.connect((host, int(port)))
        return s.getsockname()[0]


class Sealed:
    """Files that must not be shown: name -> bytes, with a ``repr`` that says only how many
    (a Dask dashboard or log that prints it shows ``<sealed: 3 files>``)."""

    __slots__ = ("files",)

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = files

    def __repr__(self) -> str:
        return f"<sealed: {len(self.files)} files>"

    __str__ = __repr__

    def __getstate__(self) -> dict:
        return {"files": self.files}

    def __setstate__(self, state: dict) -> None:
        self.files = state["files"]


def _write_private(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)


SECRETS = ("agent.key", "certs")          # what of a private folder is secret


def _private(folder: str | Path | None) -> Path | None:
    """``folder`` if it is an agent's private folder (a directory named PREFIX... in the
    temporary directory), else None: nothing else is ever removed."""
    if not folder:
        return None
    path = Path(folder)
    ok = path.name.startswith(PREFIX) and path.parent == Path(tempfile.gettempdir())
    return path if ok else None


def remove_secrets(folder: str | Path | None) -> None:
    """Remove the secrets (key, certificates) from an agent's private folder: the agent
    does so as it ends, also when its worker died first (it then gets SIGTERM); its task
    removes the rest once it has sent the log's last lines."""
    path = _private(folder)
    if path is not None:
        (path / SECRETS[0]).unlink(missing_ok=True)
        shutil.rmtree(path / SECRETS[1], ignore_errors=True)


def remove_private(folder: str | Path | None) -> None:
    """Remove an agent's private folder whole (if ``folder`` is one)."""
    path = _private(folder)
    if path is not None:
        shutil.rmtree(path, ignore_errors=True)


def sweep_private() -> int:
    """On a worker: remove the private folders whose worker process is gone (one SIGKILLed
    together with its agent can clean up after neither); the number removed."""
    removed = 0
    for path in Path(tempfile.gettempdir()).glob(PREFIX + "*"):
        try:
            owner = int((path / OWNER).read_text())
            os.kill(owner, 0)
            continue                 # its worker is alive: still in use
        except ProcessLookupError:
            pass
        except (OSError, ValueError):
            if time.time() - path.stat().st_mtime < 60:    # being written now
                continue
        remove_private(path)
        removed += 1
    return removed


def agent_task(spec: dict, sealed: Sealed) -> dict:
    """On a Dask worker: run one agent (``searchtrack agent`` with ``spec["args"]``, in a
    private folder holding ``spec["files"]`` and the ``sealed`` ones) as its own process
    until it ends or its stop event is set; report its start and stream its log on the
    run's event topic. Returns ``{"exit": code, "peak_mb": ..., "anon_mb": ...}``."""
    from distributed import Event, get_worker

    worker = get_worker()
    topic, name = spec["topic"], spec["name"]
    folder = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{spec['run_id']}-{name}-"))
    proc = None
    peak = anon = 0.0
    try:
        _write_private(folder, {OWNER: str(os.getpid()).encode(), **spec["files"],
                                **sealed.files})
        log = folder / "agent.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("SEARCHTRACK_")}
        env[PARENT_ENV] = str(os.getpid())       # the agent dies with this worker process
        env[PRIVATE_ENV] = str(folder)           # and removes its secrets as it ends
        with log.open("wb") as fh:
            proc = subprocess.Popen([sys.executable, "-P", "-m", "analysis.launch.cli",
                                     *spec["args"]], cwd=folder, env=env, stdout=fh,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    preexec_fn=die_with_parent)
        worker.log_event(topic, {"kind": "started", "name": name, "agent": spec["agent"],
                                 "pid": proc.pid, "host": socket.gethostname(),
                                 "worker": worker.address})
        stop = Event(spec["stop"])
        sent, stopping = 0, None
        text = codecs.getincrementaldecoder("utf-8")(errors="replace")   # (split characters)
        while True:
            rc = proc.poll()
            got = status_mb(proc.pid) if rc is None else None
            if got is not None:
                peak, anon = max(peak, got[0]), max(anon, got[1])
            try:
                with log.open("rb") as fh:
                    fh.seek(sent)
                    chunk = fh.read()
            except FileNotFoundError:    # (a sweep of a cluster that lost this worker)
                chunk = b""
            if chunk:
                sent += len(chunk)
                worker.log_event(topic, {"kind": "log", "name": name,
                                         "text": text.decode(chunk)})
            if rc is not None:
                return {"exit": rc, "peak_mb": peak, "anon_mb": anon}
            if stopping is None and stop.is_set():
                proc.send_signal(signal.SIGTERM)
                stopping = time.monotonic()
            elif stopping is not None and time.monotonic() - stopping > 5.0:
                proc.kill()
            try:          # woken at once when the agent ends (its exit is then reported)
                proc.wait(0.5 if stopping is None else 0.1)
            except subprocess.TimeoutExpired:
                pass
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        remove_private(folder)


class RemoteAgent:
    """An agent process on a Dask worker, as the orchestrator sees it: ``pid`` (on its host,
    once the task reported it), ``host``, ``worker``, ``returncode``; ``poll``, ``wait``,
    ``kill``, ``send_signal`` as a local ``Popen``'s."""

    def __init__(self, pool: DaskAgents, name: str, worker: str, future, stop) -> None:
        self.pool, self.name, self.worker = pool, name, worker
        self.future, self.stop = future, stop
        self.pid: int | None = None
        self.host: str | None = None
        self.returncode: int | None = None
        self.lost = False           # its worker left the cluster
        self.error: str | None = None     # why its task failed, if it did
        self.peak_mb = self.anon_mb = None

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        if self.future.done():
            try:
                result = self.future.result()
                self.returncode = result["exit"]
                self.peak_mb, self.anon_mb = result["peak_mb"], result["anon_mb"]
            except Exception as exc:  # the task failed: a crash, or its worker
                self.error = f"{type(exc).__name__}: {exc}"     # left (KilledWorker, ...)
                self.lost = self.worker not in self.pool.workers(fresh=True)
                self.returncode = WORKER_LOST if self.lost else 1
        elif self.worker not in self.pool.workers():
            self.lost, self.returncode = True, WORKER_LOST
            self.future.cancel()
        return self.returncode

    def send_signal(self, _sig: int) -> None:
        if self.poll() is None:
            self.stop.set()

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    terminate = kill

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the task to end (``timeout`` s: TimeoutExpired as ``Popen.wait``; none:
        20 s, then the agent is given up as its worker's, WORKER_LOST, and its task
        cancelled, so that a scheduler gone silent cannot hold the run's end)."""
        limit = 20.0 if timeout is None else timeout
        deadline = time.monotonic() + limit
        while self.poll() is None:
            if time.monotonic() > deadline:
                if timeout is not None:
                    raise subprocess.TimeoutExpired(self.name, timeout)
                self.future.cancel()
                self.lost, self.returncode = True, WORKER_LOST
                break
            time.sleep(0.05)
        return self.returncode

    def where(self) -> dict:
        return {"pid": self.pid, "host": self.host, "worker": self.worker}


class DaskAgents:
    """The run's agents on the Dask cluster at ``address`` (tcp://HOST:PORT): ``spawn`` one
    on the next worker; ``events()`` the reports that arrived; ``close`` when the run ends."""

    def __init__(self, address: str, run_id: str, agents: int, logs: Path) -> None:
        from distributed import Client

        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--executor: no Dask scheduler answered at {address} within "
                              f"{CONNECT_TIMEOUT:g} s ({exc})") from None
        self.run_id, self.logs = run_id, logs
        self.topic = f"searchtrack-{run_id}"
        self._lock = threading.Lock()
        self._events: list[dict] = []
        self.client.subscribe_topic(self.topic, self._on_event)
        self._next = 0
        self._placed: dict[str, int] = {}
        self._live_checked, self._live = 0.0, set(self._workers_now())
        self.by_name: dict[str, RemoteAgent] = {}
        threads = self._threads()
        if not threads:
            self.close()
            raise ConfigError(f"--executor: the Dask cluster at {address} has no workers: "
                              f"start some (dask worker {address})")
        if sum(threads.values()) < agents:
            self.close()
            raise ConfigError(f"--executor: the Dask cluster at {address} has "
                              f"{sum(threads.values())} threads on {len(threads)} workers; "
                              f"each agent holds one for the whole run, so a team of {agents} "
                              f"needs {agents}: start the workers with --nthreads "
                              f"{-(-agents // len(threads))}, or more workers")
        self._check_versions()
        self.client.run(sweep_private)      # what agents SIGKILLed with their worker left

    def _on_event(self, event) -> None:
        _, msg = event
        with self._lock:
            self._events.append(msg)

    def _workers_now(self) -> list[str]:
        return sorted(self.client.scheduler_info(n_workers=-1)["workers"])

    def _threads(self) -> dict[str, int]:
        return dict(self.client.nthreads())

    def _check_versions(self) -> None:
        from analysis.launch.provenance import package_version

        here = package_version()
        there = self.client.run(package_version)
        wrong = {w: v for w, v in there.items() if v != here}
        if wrong:
            self.close()
            raise ConfigError(f"--executor: the workers must run searchtrack {here}, as here; "
                              + ", ".join(f"{w} has {v}" for w, v in sorted(wrong.items())))

    def workers(self, fresh: bool = False) -> set[str]:
        """The workers in the cluster now (asked of the scheduler at most every 0.5 s, or
        now if ``fresh``)."""
        now = time.monotonic()
        if fresh or now - self._live_checked > 0.5:
            try:
                self._live = set(self._workers_now())
            except (OSError, TimeoutError):
                pass         # the scheduler did not answer: keep what we knew
            self._live_checked = now
        return self._live

    def _pick(self) -> str:
        threads = self._threads()
        live = [w for w in sorted(threads) if w in self.workers()]
        busy = {w: 0 for w in live}
        for agent in self.by_name.values():
            if agent.poll() is None and agent.worker in busy:
                busy[agent.worker] += 1
        for i in range(len(live)):
            w = live[(self._next + i) % len(live)]
            if busy[w] < threads[w]:
                self._next = (self._next + i + 1) % len(live)
                return w
        raise RuntimeError(f"no Dask worker has a thread free for another agent (workers: "
                           f"{', '.join(live) or 'none'})")

    def spawn(self, name: str, agent: int, args: list[str], files: dict[str, bytes],
              secret: dict[str, bytes]) -> RemoteAgent:
        """Start agent ``agent`` (``name`` its log's) on the next worker with a free thread:
        ``args`` its ``searchtrack agent`` arguments (paths relative to its private folder),
        ``files`` written there, ``secret`` too but sealed (see the module's docstring)."""
        from distributed import Event

        worker = self._pick()
        try:          # straight to the worker: the scheduler never holds the bytes
            sealed = self.client.scatter(Sealed(secret), workers=[worker], direct=True,
                                         hash=False)
        except (OSError, TimeoutError):    # the worker not reachable from here: through the
            sealed = self.client.scatter(Sealed(secret), workers=[worker], direct=False,
                                         hash=False)      # scheduler, which does not log it
        stop_name = f"{self.topic}-stop-{name}-{uuid.uuid4().hex[:8]}"
        stop = Event(stop_name, client=self.client)
        spec = {"run_id": self.run_id, "topic": self.topic, "name": name, "agent": agent,
                "args": args, "files": files, "stop": stop_name}
        future = self.client.submit(agent_task, spec, sealed, workers=[worker],
                                    allow_other_workers=False, pure=False, retries=0,
                                    key=f"searchtrack-{name}-{uuid.uuid4().hex[:8]}")
        handle = RemoteAgent(self, name, worker, future, stop)
        handle.sealed = sealed       # released once the task has read it (it started)
        self.by_name[name] = handle
        return handle

    def events(self) -> list[dict]:
        """The reports that arrived since the last call: each agent's start (its pid, host
        and worker, set on its handle) and its log's new text (written to ``logs/``)."""
        with self._lock:
            got, self._events = self._events, []
        for msg in got:
            handle = self.by_name.get(msg.get("name"))
            if msg["kind"] == "started" and handle is not None:
                handle.pid, handle.host = msg["pid"], msg["host"]
                handle.sealed = None         # the task has written the files: let it go
            elif msg["kind"] == "log":
                with (self.logs / f"{msg['name']}.log").open("a") as fh:
                    fh.write(msg["text"])
        return got

    def close(self) -> None:
        """Stop every agent still running (their events), wait for their tasks (10 s at
        most), write the last of their logs and leave the cluster."""
        handles = list(getattr(self, "by_name", {}).values())
        for h in handles:
            h.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10.0
        for h in handles:
            try:
                h.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                h.future.cancel()
        time.sleep(0.2)           # the tasks' last log events
        self.events()
        self.client.close()
