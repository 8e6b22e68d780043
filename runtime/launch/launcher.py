"""Start the nodes of a launch file, watch them and stop them (``lfd launch CONFIG.toml``).

What it does, in order:

1. Validates the whole launch file (:mod:`runtime.launch.config`); on any error it prints every
   problem and exits 2 without creating anything.
2. Writes into the output folder ``[system].output``: ``config.resolved.json``, one
   ``NODE.spec.json`` per node (the input of ``python -m runtime.bus.node_main --spec``), and
   later ``NODE.log`` (everything the node printed), ``NODE.pid`` and ``summary.json``;
   ``endpoint.json`` (``prefix``, ``connect``: where a client joins the running system) from
   the moment the rendezvous is open until the launcher stops.
3. Opens its own Zenoh session on a free loopback *rendezvous* port, added to every node's
   ``connect`` list (peer and router modes; in client mode the nodes and the launcher all
   connect to the configured routers instead), and watches the liveliness tokens
   ``{prefix}/alive/*`` and the statistics ``{prefix}/stats/*``.
4. Starts one process per node in file order, each in its own process group (so a Ctrl-C in
   the terminal reaches the launcher only) and, on Linux, with ``PR_SET_PDEATHSIG`` so that a
   node gets SIGTERM if the launcher is killed. Every line a node prints is copied to its log
   file and echoed as ``[NODE] line``; the last lines are kept for error reports.
5. Waits until every node is alive within ``start_timeout_s`` (all at once, or one after the
   other with ``sequential_start = true``). A node that exits or stays silent is reported with
   its last log lines; the others are stopped; exit code 3.
6. Watches: a node that exits by itself with a non-zero code (or a signal) has failed, and so
   has a node that is *hung*: still running but without a Heartbeat (``{prefix}/heartbeat/
   NODE``, 1 Hz) or Stats for longer than ``[launch] hang_timeout_s`` (default 10 s; 0 = not
   watched), e.g. SIGSTOPped or deadlocked, which keeps its liveliness token until its lease
   ends; the launcher reports it, kills it (SIGKILL) and applies the failure policy:
   ``on_failure = "stop"`` stops the others and exits 1; ``"restart"`` restarts it, at most
   ``max_restarts`` times, then stops. A node that exits with 0 by itself has *finished*:
   the others are stopped and the launcher exits 0.
7. Stops on SIGINT/SIGTERM/SIGHUP, at the end of ``--duration`` (counted from the moment every
   node is alive), or after a failure: nodes in reverse start order, each with SIGINT, then
   SIGTERM after ``stop_timeout_s``, then SIGKILL after one more second; a second Ctrl-C skips
   the waits. Then prints a summary (uptime, restarts, exit code, the last statistics of each
   node) and writes it to ``summary.json``.

Exit codes: 0 clean stop (duration, signal, or a node finished), 1 a node failed while running
or did not stop cleanly, 2 invalid launch file or an output folder held by another launch
(its holder named), 3 a node did not come up.

One owner per folder: the launcher holds an exclusive lock (``flock``) on
``.lfd-launch.lock`` in the output folder from before anything is written until the end; the
file names the holder (pid, host, command, since), which a second launch into the same folder
prints when it is refused.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import msgspec

from runtime.bus.zenoh_config import open_bus_warnings

if TYPE_CHECKING:
    from runtime.launch.config import LaunchConfig, NodeConfig

ENDPOINT_FILE = "endpoint.json"
"""Written into the output folder once the rendezvous is open, removed at the end."""
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2
EXIT_START = 3

TAIL_LINES = 40  # log lines kept per node for error reports
REPORT_LINES = 20  # of which printed when a node fails
KILL_GRACE_S = 1.0  # between SIGTERM and SIGKILL
POLL_S = 0.05  # main-loop period: process polling, deadlines
CLASH_SETTLE_S = 1.0  # with remote endpoints: look for our node names before starting
_PR_SET_PDEATHSIG = 1


# -- one node's process ---------------------------------------------------------------------
@dataclass
class NodeRun:
    """A node and its process(es) across restarts (only the main thread mutates it)."""

    config: NodeConfig
    spec_path: Path
    log_path: Path
    pid_path: Path
    proc: subprocess.Popen[bytes] | None = None
    state: str = "pending"  # pending, starting, alive, restarting, exited, stopped
    deadline: float = 0.0  # start deadline, or restart time, in time.monotonic()
    spawned_at: float = 0.0
    alive_at: float | None = None
    uptime_s: float = 0.0  # finished generations
    restarts: int = 0
    exit_code: int | None = None
    stopped_by: str = ""  # how the last process ended: "", SIGINT, SIGTERM, SIGKILL, exited
    pids: list[int] = field(default_factory=list)
    pinned: tuple[int, ...] = ()
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=TAIL_LINES))
    reader: threading.Thread | None = None

    @property
    def name(self) -> str:
        return self.config.name

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def current_uptime(self) -> float:
        if self.proc is not None and self.proc.returncode is None:
            return self.uptime_s + time.monotonic() - self.spawned_at
        return self.uptime_s


class _Output:
    """Serialised printing for the launcher and the log-reader threads."""

    def __init__(self, echo: bool) -> None:
        self.echo = echo
        self.lock = threading.Lock()
        # (node name, line) -> echo it? Every line is logged to the node's file regardless.
        self.line_filter: Callable[[str, str], bool] | None = None

    def node_line(self, name: str, line: str) -> None:
        if self.echo and (self.line_filter is None or self.line_filter(name, line)):
            self._write(sys.stdout, f"[{name}] {line}")

    def info(self, message: str) -> None:
        self._write(sys.stderr, f"[launch] {message}")

    def out(self, message: str) -> None:
        self._write(sys.stdout, message)

    def _write(self, stream: IO[str], text: str) -> None:
        with self.lock, contextlib.suppress(ValueError, OSError):
            print(text, file=stream, flush=True)


def _read_output(run: NodeRun, stream: IO[bytes], log: IO[str], output: _Output) -> None:
    """Thread body: copy every line of a node's stdout+stderr to its log, tail and console."""
    try:
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\r\n")
            run.tail.append(line)
            log.write(line + "\n")
            output.node_line(run.name, line)
    except (OSError, ValueError):
        pass
    finally:
        with contextlib.suppress(OSError):
            stream.close()
        with contextlib.suppress(OSError):
            log.close()


def _child_setup_factory() -> Callable[[], None] | None:
    """A ``preexec_fn`` asking Linux to SIGTERM the child when the launcher dies.

    ``PR_SET_PDEATHSIG`` fires when the *thread* that forked the child ends, so nodes are
    only ever spawned from the launcher's main thread. Resolved before forking, so that the
    child only calls an already loaded C function.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def setup() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os._exit(1)

    return setup


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


# -- the launcher ---------------------------------------------------------------------------
class Launcher:
    """Start, watch and stop the nodes of one validated :class:`LaunchConfig`.

    Parameters
    ----------
    config : LaunchConfig
        The validated launch file.
    echo : bool
        Echo every node's output as ``[NODE] line`` on stdout.
    """

    def __init__(self, config: LaunchConfig, echo: bool = True) -> None:
        from runtime.bus.keys import Keys

        self.config = config
        self.keys = Keys(config.system.prefix)
        self.output = _Output(echo)
        self.out_dir = config.system.output
        self.events: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.runs = [
            NodeRun(
                config=node,
                spec_path=self.out_dir / f"{node.name}.spec.json",
                log_path=self.out_dir / f"{node.name}.log",
                pid_path=self.out_dir / f"{node.name}.pid",
            )
            for node in config.nodes
        ]
        self.by_name = {r.name: r for r in self.runs}
        spec = config.clock_spec()
        self._clock = None if spec is None else msgspec.to_builtins(spec)
        self.stats: dict[str, dict[str, Any]] = {}
        self.last_beat: dict[str, float] = {}  # node -> time.monotonic() of its last heartbeat
        self.first_stats: dict[str, dict[str, Any]] = {}
        self.signals: list[int] = []
        self.rendezvous: str | None = None
        self.session: Any = None
        self._subscribers: list[Any] = []
        self._child_setup = _child_setup_factory()
        self.notes: list[str] = []
        self.started_at = time.monotonic()
        self.reason = ""
        self.before_stop: Callable[[Launcher], None] | None = None
        """Called with the launcher (its Zenoh session still open) before the nodes are
        stopped, e.g. to bring the arms to rest first (``lfd run``)."""

    # -- top level -------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> int:
        """Launch, watch until the end condition, stop; returns the exit code.

        The output folder is locked first (:class:`runtime.bus.folder_lock.FolderLock`): if
        another launch holds it, nothing is written or started and the exit code is 2."""
        from runtime.bus.folder_lock import LAUNCH_LOCK, FolderBusy, FolderLock

        try:
            lock = FolderLock(self.out_dir, LAUNCH_LOCK, f"launch {self.config.system.name}")
        except FolderBusy as exc:
            self.reason = f"output folder refused: {exc}"
            print(f"lfd launch: {self.reason}", file=sys.stderr)
            return EXIT_CONFIG
        except OSError as exc:
            self.reason = f"cannot write to the output folder {self.out_dir}: {exc}"
            print(f"lfd launch: {self.reason}", file=sys.stderr)
            return EXIT_START
        previous = self._install_signal_handlers()
        code = EXIT_FAILURE
        try:
            code = self._run(duration_s)
        finally:
            code = self._shutdown(code)
            self._restore_signal_handlers(previous)
            lock.release()
        return code

    def _run(self, duration_s: float | None) -> int:
        for line in open_bus_warnings(self.config.zenoh):  # allow_remote without TLS
            self.output.info(f"WARNING: {line}")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "summary.json").unlink(missing_ok=True)  # from an earlier run
            self._write_json(self.out_dir / "config.resolved.json", self.config.to_dict())
        except OSError as exc:
            self.reason = f"cannot write to the output folder {self.out_dir}: {exc}"
            self.output.info(self.reason)
            return EXIT_START
        try:
            self._open_session()
        except Exception as exc:
            detail = re.sub(r"\s+at /\S+$", "", str(exc).strip())  # no Rust source location
            self.reason = f"cannot open the launcher's Zenoh session: {detail}"
            self.output.info(self.reason)
            return EXIT_START
        clash = self._already_alive()
        if clash:
            self.reason = (
                f"node(s) {', '.join(clash)} already alive under prefix "
                f"{self.config.system.prefix!r} (another launch on the same network?)"
            )
            self.output.info(self.reason)
            return EXIT_START
        self._write_json(self.out_dir / ENDPOINT_FILE, self.endpoint_info())
        for r in self.runs:
            self._write_json(r.spec_path, self._spec(r.config))
        code = self._start_all()
        if code is not None:
            return code
        names = ", ".join(r.name for r in self.runs)
        self.output.info(f"all {len(self.runs)} node(s) alive: {names}")
        return self._watch(duration_s)

    def _shutdown(self, code: int) -> int:
        """Stop every node in reverse start order, close Zenoh, print and save the summary."""
        if self.before_stop is not None and self.session is not None:
            try:
                self.before_stop(self)
            except Exception as exc:  # stopping the nodes must go on
                self.output.info(f"before_stop failed: {type(exc).__name__}: {exc}")
        unclean = self._stop_all()
        if unclean and code == EXIT_OK:
            self.output.info(f"node(s) {', '.join(unclean)} did not stop cleanly")
            code = EXIT_FAILURE
        for r in self.runs:
            if r.reader is not None:
                r.reader.join(timeout=2.0)
        self._close_session()
        (self.out_dir / ENDPOINT_FILE).unlink(missing_ok=True)  # nothing listens there now
        summary = self.summary(code)
        if self.out_dir.is_dir():
            self._write_json(self.out_dir / "summary.json", summary)
        self.output.out(format_summary(summary))
        return code

    # -- Zenoh -----------------------------------------------------------------------------
    def endpoint_info(self) -> dict[str, Any]:
        """What a client needs to join the running system (written to ``endpoint.json``).

        ``connect``: the endpoints to connect to (the rendezvous, else the configured
        routers), ``prefix``, ``mode`` of the nodes, and the launcher's ``pid``.
        """
        section = self.config.zenoh
        connect = [self.rendezvous] if self.rendezvous else list(section.connect)
        return {
            "prefix": self.config.system.prefix,
            "connect": connect,
            "rendezvous": self.rendezvous,
            "mode": section.mode,
            "pid": os.getpid(),
            "system": self.config.system.name,
        }

    def _launcher_section(self) -> Any:
        """The launcher's own Zenoh section: the rendezvous peer (or a client of the routers)."""
        import msgspec

        section = self.config.zenoh
        if section.mode == "client":
            return msgspec.structs.replace(section, listen=[])
        self.rendezvous = f"tcp/127.0.0.1:{free_loopback_port()}"
        return msgspec.structs.replace(section, mode="peer", listen=[self.rendezvous])

    def _open_session(self) -> None:
        import zenoh

        from runtime.bus.messages import MessageError, Stats, decode

        last_error: Exception | None = None
        for _ in range(3):  # the free port may be taken between choosing and binding it
            try:
                self.session = zenoh.open(self._launcher_section().to_zenoh_config())
                break
            except zenoh.ZError as exc:
                last_error = exc
        if self.session is None:
            raise RuntimeError(str(last_error))

        def on_alive(sample: Any) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            self.events.put(("alive", name, sample.kind == zenoh.SampleKind.PUT))

        def on_beat(sample: Any) -> None:  # any heartbeat or Stats is a sign of life
            self.last_beat[str(sample.key_expr).rsplit("/", 1)[-1]] = time.monotonic()

        def on_stats(sample: Any) -> None:
            on_beat(sample)
            try:
                msg = decode(sample.payload.to_bytes(), Stats)
            except MessageError:
                return
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            entry = {**_message_fields(msg), "received_at": time.monotonic()}
            self.first_stats.setdefault(name, entry)
            self.stats[name] = entry

        liveliness = self.session.liveliness()
        self._subscribers.append(
            liveliness.declare_subscriber(self.keys.alive_all(), on_alive, history=True)
        )
        self._subscribers.append(self.session.declare_subscriber(self.keys.stats_all(), on_stats))
        self._subscribers.append(
            self.session.declare_subscriber(self.keys.heartbeat_all(), on_beat)
        )

    def _already_alive(self) -> list[str]:
        """Our node names that already hold a liveliness token (only with remote endpoints).

        Right after the session opens, a liveliness query may find no route yet and the
        subscriber's history may come up to half a second later (peer mode), so both are
        watched for ``CLASH_SETTLE_S`` before any node is started.
        """
        section = self.config.zenoh
        if not (section.connect or section.multicast_scouting):
            return []
        seen: set[str] = set()
        deadline = time.monotonic() + CLASH_SETTLE_S
        while not self.signals:
            for reply in self.session.liveliness().get(self.keys.alive_all(), timeout=0.5):
                with contextlib.suppress(Exception):
                    seen.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            while True:  # history of the liveliness subscriber (no node is started yet)
                try:
                    event = self.events.get_nowait()
                except queue.Empty:
                    break
                if event[0] == "alive" and event[2]:
                    seen.add(event[1])
            if time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        return sorted(seen & set(self.by_name))

    def _close_session(self) -> None:
        for sub in self._subscribers:
            with contextlib.suppress(Exception):
                sub.undeclare()
        self._subscribers.clear()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None

    def _spec(self, node: NodeConfig) -> dict[str, Any]:
        """The node's spec JSON (the input of ``runtime.bus.node_main``)."""
        section = self.config.zenoh
        if self.rendezvous is not None:
            section = section.with_connect(self.rendezvous)
        return {
            "name": node.name,
            "kind": node.kind,
            "params": node.params_dict(),
            "prefix": self.config.system.prefix,
            "zenoh": section.to_dict(),
            "output_dir": str(self.out_dir),
            "log_level": self.config.system.log_level,
            "system_name": self.config.system.name,
            "config_path": str(self.config.path),
            **({"clock": self._clock} if self._clock is not None else {}),
        }

    # -- processes -------------------------------------------------------------------------
    def _spawn(self, r: NodeRun) -> None:
        """Start the node's process (main thread only, see :func:`_child_setup_factory`)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # a fresh log per launch; restarts append to it
        log = r.log_path.open("a" if r.pids else "w", encoding="utf-8", buffering=1)
        if r.pids:
            log.write(f"--- restart {r.restarts} ---\n")
        cmd = [sys.executable, "-m", "runtime.bus.node_main", "--spec", str(r.spec_path)]
        try:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=self._child_setup,
                env=env,
            )
        except OSError:
            log.close()
            raise
        r.proc = proc
        self._pin(r, proc.pid)
        r.spawned_at = time.monotonic()
        r.alive_at = None
        r.exit_code = None
        r.stopped_by = ""
        r.pids.append(proc.pid)
        _write_atomically(r.pid_path, f"{proc.pid}\n")  # a reader never sees it half written
        assert proc.stdout is not None
        r.reader = threading.Thread(
            target=_read_output,
            args=(r, proc.stdout, log, self.output),
            name=f"log-{r.name}",
            daemon=True,
        )
        r.reader.start()
        r.state = "starting"
        r.deadline = r.spawned_at + self.config.launch.start_timeout_s
        self.output.info(f"started {r.name} ({r.config.kind}), pid {proc.pid}")

    def _pin(self, r: NodeRun, pid: int) -> None:
        """``[launch] realtime_cpus``: pin a node with a fixed-rate loop to those cores.

        Set on the new process's only thread before Python starts: the threads it creates
        (Zenoh's, the loop's) inherit the affinity. A refusal is said and kept in the notes.
        """
        from runtime.control.loop import LoopParams

        cpus = self.config.launch.realtime_cpus
        if not cpus or not isinstance(r.config.params, LoopParams):
            return
        try:
            os.sched_setaffinity(pid, set(cpus))
        except (OSError, AttributeError) as exc:
            note = f"{r.name}: pinning to cores {list(cpus)} refused ({exc})"
            self.output.info(note)
            self.notes.append(note)
            return
        r.pinned = tuple(cpus)

    def _reap(self, r: NodeRun) -> None:
        """Bookkeeping after the node's process ended."""
        assert r.proc is not None and r.proc.returncode is not None
        r.uptime_s += time.monotonic() - r.spawned_at
        r.exit_code = r.proc.returncode
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(r.proc.pid, signal.SIGKILL)  # whatever the node itself left behind
        if r.reader is not None:
            r.reader.join(timeout=1.0)

    def _signal(self, r: NodeRun, sig: signal.Signals) -> None:
        assert r.proc is not None
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(r.proc.pid, sig)

    def _wait_exit(self, r: NodeRun, timeout_s: float, hurry_at: int) -> bool:
        """Wait for the process to end; False on timeout or when another signal arrived."""
        assert r.proc is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if r.proc.poll() is not None:
                return True
            if len(self.signals) > hurry_at:
                return False
            time.sleep(0.01)
        return r.proc.poll() is not None

    def _stop_node(self, r: NodeRun) -> None:
        """SIGINT, then SIGTERM after ``stop_timeout_s``, then SIGKILL after one more second."""
        if r.proc is None or r.proc.returncode is not None:
            return
        hurry_at = len(self.signals)
        if hurry_at < 2:
            self._signal(r, signal.SIGINT)
            r.stopped_by = "SIGINT"
            if not self._wait_exit(r, self.config.launch.stop_timeout_s, hurry_at):
                self._signal(r, signal.SIGTERM)
                r.stopped_by = "SIGTERM"
                if not self._wait_exit(r, KILL_GRACE_S, hurry_at):
                    r.stopped_by = "SIGKILL"
        else:
            r.stopped_by = "SIGKILL"
        if r.stopped_by == "SIGKILL":
            self._signal(r, signal.SIGKILL)
        r.proc.wait()
        self._reap(r)
        r.state = "stopped"
        self.output.info(f"stopped {r.name} ({r.stopped_by}), exit code {r.exit_code}")

    def _stop_all(self) -> list[str]:
        """Stop every running node in reverse start order; the names that did not stop cleanly."""
        unclean = []
        for r in reversed(self.runs):
            if r.proc is not None and r.proc.returncode is None:
                self._stop_node(r)
                if r.stopped_by != "SIGINT" or r.exit_code != 0:
                    unclean.append(r.name)
            elif r.proc is not None and r.state not in ("exited", "stopped"):
                self._reap(r)
                r.state = "exited"
        return unclean

    # -- start and watch -------------------------------------------------------------------
    def _start_all(self) -> int | None:
        """Start every node; None once all are alive, else the exit code."""
        sequential = self.config.launch.sequential_start
        for r in self.runs:
            self._spawn(r)
            if sequential:
                code = self._wait_alive([r])
                if code is not None:
                    return code
        return None if sequential else self._wait_alive(self.runs)

    def _wait_alive(self, runs: list[NodeRun]) -> int | None:
        """Handle events until every node of ``runs`` is alive; None, or the exit code."""
        while True:
            self._drain_events(timeout=POLL_S)
            if self.signals:
                self.reason = f"stopped by {_signal_name(self.signals[0])} during start"
                return EXIT_OK
            for r in runs:
                if r.state == "starting":
                    problem = self._start_problem(r)
                    if problem:
                        self._report_failure(r, problem)
                        self.reason = f"{r.name} did not come up: {problem}"
                        return EXIT_START
            if all(r.state == "alive" for r in runs):
                return None

    def _start_problem(self, r: NodeRun) -> str | None:
        """Why a starting node failed (exited, or not alive by its deadline), or None."""
        assert r.proc is not None
        if r.proc.poll() is not None:
            self._reap(r)
            r.state = "exited"
            return f"it exited with code {r.exit_code} before becoming alive"
        if time.monotonic() > r.deadline:
            timeout = self.config.launch.start_timeout_s
            return f"not alive within start_timeout_s = {timeout:g} s"
        return None

    def _drain_events(self, timeout: float) -> None:
        """Apply the queued liveliness events and signals (waits up to ``timeout``)."""
        try:
            event = self.events.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            self._apply_event(event)
            try:
                event = self.events.get_nowait()
            except queue.Empty:
                return

    def _apply_event(self, event: tuple[Any, ...]) -> None:
        if event[0] != "alive":
            return
        _, name, present = event
        r = self.by_name.get(name)
        if r is None or r.proc is None:
            return
        if present and r.state == "starting" and r.proc.poll() is None:
            r.state = "alive"
            r.alive_at = time.monotonic()
            took = r.alive_at - r.spawned_at
            self.output.info(f"{r.name} is alive ({took:.2f} s after start)")
        elif not present and r.state == "alive" and r.proc.poll() is None:
            self.output.info(f"{r.name} lost its liveliness token (process still running)")

    def _watch(self, duration_s: float | None) -> int:
        """Run until the duration ends, a signal arrives or a node fails; the exit code."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while True:
            self._drain_events(timeout=POLL_S)
            if self.signals:
                self.reason = f"stopped by {_signal_name(self.signals[0])}"
                return EXIT_OK
            if end is not None and time.monotonic() >= end:
                self.reason = f"duration of {duration_s:g} s elapsed"
                return EXIT_OK
            for r in self.runs:
                code = self._check_node(r)
                if code is not None:
                    return code

    def _check_node(self, r: NodeRun) -> int | None:
        """Apply the failure policy to one node; an exit code when the launch must end."""
        if r.state == "restarting":
            if time.monotonic() >= r.deadline:
                self._spawn(r)
            return None
        if r.state == "starting":
            problem = self._start_problem(r)
            return None if problem is None else self._failed(r, f"restart failed: {problem}")
        if r.state != "alive" or r.proc is None:
            return None
        if r.proc.poll() is None:
            return self._check_hang(r)
        self._reap(r)
        r.state = "exited"
        r.stopped_by = "exited"
        if r.exit_code == 0:
            self.output.info(f"{r.name} finished (exit code 0); stopping the others")
            self.reason = f"{r.name} finished"
            return EXIT_OK
        return self._failed(r, f"it exited with {_describe_exit(r.exit_code)}")

    def _check_hang(self, r: NodeRun) -> int | None:
        """A running node silent (no Heartbeat nor Stats) for longer than ``hang_timeout_s``
        is hung (stopped, deadlocked, starved): killed at once (SIGKILL to its group, a stopped
        process cannot do anything else) and handled as a failure."""
        timeout = self.config.launch.hang_timeout_s
        if timeout <= 0 or r.alive_at is None or r.proc is None:
            return None
        last = max(self.last_beat.get(r.name, 0.0), r.alive_at)
        silent = time.monotonic() - last
        if silent <= timeout:
            return None
        self.output.info(
            f"{r.name} is hung: no heartbeat for {silent:.1f} s (hang_timeout_s = {timeout:g}); "
            "killing it"
        )
        self._signal(r, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            r.proc.wait(timeout=5.0)
        if r.proc.returncode is not None:
            self._reap(r)
        r.state = "exited"
        r.stopped_by = "SIGKILL"
        return self._failed(r, f"hung: no heartbeat for {silent:.1f} s, killed")

    def _failed(self, r: NodeRun, problem: str) -> int | None:
        """A node failed while running: restart it or end the launch (exit code 1)."""
        launch = self.config.launch
        self._report_failure(r, problem)
        if launch.on_failure == "restart" and r.restarts < launch.max_restarts:
            r.restarts += 1
            r.state = "restarting"
            r.deadline = time.monotonic() + launch.restart_delay_s
            self.output.info(f"restarting {r.name} ({r.restarts}/{launch.max_restarts})")
            return None
        if launch.on_failure == "restart":
            problem += f"; gave up after {r.restarts} restart(s)"
        self.reason = f"{r.name} failed: {problem}"
        self.output.info(f"stopping the other nodes: {self.reason}")
        return EXIT_FAILURE

    def _report_failure(self, r: NodeRun, problem: str) -> None:
        if r.proc is not None and r.proc.poll() is None:  # e.g. a start timeout: kill it first
            self._stop_node(r)
            r.state = "exited"
        if r.reader is not None:
            r.reader.join(timeout=1.0)
        lines = list(r.tail)[-REPORT_LINES:]
        text = "\n".join(f"    {line}" for line in lines) if lines else "    (no output)"
        self.output.info(
            f"node {r.name!r} ({r.config.kind}) failed: {problem}\n"
            f"  last {len(lines)} line(s) of {r.log_path}:\n{text}"
        )

    # -- signals ---------------------------------------------------------------------------
    def _install_signal_handlers(self) -> dict[int, Any]:
        previous: dict[int, Any] = {}
        if threading.current_thread() is not threading.main_thread():
            return previous

        def handler(signum: int, _frame: Any) -> None:
            self.signals.append(signum)
            self.events.put(("signal", signum))  # SimpleQueue.put is reentrant
            if len(self.signals) == 2:
                os.write(2, b"[launch] second signal: killing the nodes now\n")

        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, handler)
        return previous

    def _restore_signal_handlers(self, previous: dict[int, Any]) -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    # -- summary ---------------------------------------------------------------------------
    def summary(self, code: int) -> dict[str, Any]:
        """What happened: per node uptime, restarts, exit code, last statistics."""
        nodes = []
        for r in self.runs:
            nodes.append(
                {
                    "name": r.name,
                    "kind": r.config.kind,
                    "pids": list(r.pids),
                    "uptime_s": round(r.current_uptime(), 3),
                    "restarts": r.restarts,
                    "exit_code": r.exit_code,
                    "stopped_by": r.stopped_by,
                    "state": r.state,
                    "pinned": list(r.pinned),
                    "stats": _stats_summary(self.first_stats.get(r.name), self.stats.get(r.name)),
                }
            )
        return {
            "system": self.config.system.name,
            "config": str(self.config.path),
            "prefix": self.config.system.prefix,
            "exit_code": code,
            "reason": self.reason,
            "wall_s": round(time.monotonic() - self.started_at, 3),
            "rendezvous": self.rendezvous,
            "nodes": nodes,
            "notes": [*self.notes, *_realtime_notes(nodes)],
        }

    @staticmethod
    def _write_json(path: Path, data: Any) -> None:
        _write_atomically(path, json.dumps(data, indent=2) + "\n")


# -- helpers --------------------------------------------------------------------------------
def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _message_fields(msg: Any) -> dict[str, Any]:
    import msgspec

    return msgspec.structs.asdict(msg)


def _stats_summary(first: dict[str, Any] | None, last: dict[str, Any] | None) -> dict[str, Any]:
    """The last Stats message of a node, with the tick rate measured between first and last."""
    if last is None:
        return {}
    out = {
        k: last[k]
        for k in (
            "rate_hz",
            "ticks",
            "overruns",
            "skipped",
            "late_ticks",
            "lateness_p50_ns",
            "lateness_p99_ns",
            "lateness_max_ns",
            "jitter_p99_ns",
            "tick_p50_ns",
            "tick_p99_ns",
            "tick_max_ns",
        )
        if k in last
    }
    gauges = last.get("gauges") or {}
    out.update({k: v for k, v in gauges.items() if k.startswith("sim.")})
    if "rt_priority_requested" in gauges:
        out["rt_priority_requested"] = int(gauges["rt_priority_requested"])
        out["rt_priority"] = int(gauges.get("rt_priority", 0))
    out["measured_rate_hz"] = None
    if (
        first is not None
        and last["stamp_ns"] > first["stamp_ns"]
        and last["ticks"] >= first["ticks"]
    ):
        dt = (last["stamp_ns"] - first["stamp_ns"]) * 1e-9
        out["measured_rate_hz"] = round((last["ticks"] - first["ticks"]) / dt, 2)
    return out


def _realtime_notes(nodes: list[dict[str, Any]]) -> list[str]:
    """What the summary says of SCHED_FIFO: one line per node whose ``rt_priority`` was
    refused (from its last Stats)."""
    notes = []
    for n in nodes:
        s = n["stats"]
        if s.get("rt_priority_requested") and not s.get("rt_priority"):
            notes.append(
                f"{n['name']}: rt_priority {s['rt_priority_requested']} refused by the system "
                f"(needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO): ran under the normal policy"
            )
        elif s.get("rt_priority"):
            notes.append(f"{n['name']}: SCHED_FIFO {s['rt_priority']} (every thread)")
    return notes


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as a text table."""
    header = (
        f"{'node':<14} {'kind':<10} {'uptime s':>9} {'restarts':>8} {'exit':>5} "
        f"{'stop':<8} {'rate Hz':>8} {'meas Hz':>8} {'overruns':>8} "
        f"{'late p50 us':>11} {'p99 us':>8} {'max us':>8} {'tick p99 us':>11}"
    )
    lines = [
        f"== lfd launch summary: {summary['system']} ({summary['reason'] or 'ended'}), "
        f"exit code {summary['exit_code']} ==",
        header,
    ]
    for n in summary["nodes"]:
        s = n["stats"]

        def us(key: str, s: dict[str, Any] = s) -> str:
            return f"{s[key] / 1000:.1f}" if key in s else "-"

        exit_code = "-" if n["exit_code"] is None else str(n["exit_code"])
        rate = f"{s['rate_hz']:g}" if "rate_hz" in s else "-"
        measured = s.get("measured_rate_hz")
        lines.append(
            f"{n['name']:<14} {n['kind']:<10} {n['uptime_s']:>9.2f} {n['restarts']:>8} "
            f"{exit_code:>5} {n['stopped_by'] or '-':<8} {rate:>8} "
            f"{'-' if measured is None else f'{measured:.1f}':>8} "
            f"{s.get('overruns', '-')!s:>8} {us('lateness_p50_ns'):>11} "
            f"{us('lateness_p99_ns'):>8} {us('lateness_max_ns'):>8} {us('tick_p99_ns'):>11}"
        )
    lines.extend(summary.get("notes", []))
    return "\n".join(lines)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "no exit code"
    if code < 0:
        return f"signal {_signal_name(-code)} (exit code {code})"
    return f"exit code {code}"


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)
