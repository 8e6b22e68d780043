"""``lfd launch`` and ``lfd router`` with real processes and real Zenoh on loopback.

Every launcher runs in its own process group with a timeout; the ``launches`` fixture kills
whatever is left (launchers and the node pids they wrote) even when a test fails. Waits are on
conditions with deadlines.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, ClassVar, Literal

import msgspec
import pytest
import zenoh

from runtime.bus.node import Node
from runtime.bus.zenoh_config import ZenohSection

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
BAD_KIND = f"{Path(__file__).stem}:BadSetupNode"  # importable by the nodes via PYTHONPATH
TIMEOUT_S = 60.0


# -- a node kind that never comes alive -----------------------------------------------------
class BadSetupParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """``raise``: setup raises (exit 1); ``hang``: setup never returns and ignores SIGINT."""

    mode: Literal["raise", "hang"] = "raise"


class BadSetupNode(Node):
    """Fails in setup, so it never declares its liveliness token."""

    kind: ClassVar[str] = "bad_setup"
    Params: ClassVar[type] = BadSetupParams

    def setup(self) -> None:
        self.log.info("bad_setup: setting up in mode %s", self.params.mode)
        if self.params.mode == "raise":
            raise RuntimeError("deliberate failure in setup")
        while True:  # SIGINT only sets self.stopping; SIGTERM (a second signal) exits
            time.sleep(0.05)


# -- helpers --------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | Path):
        return json.dumps(str(value))
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def write_config(
    tmp_path: Path,
    nodes: dict[str, dict[str, Any]],
    launch: dict[str, Any] | None = None,
    zenoh: dict[str, Any] | None = None,
    name: str = "sys",
) -> Path:
    """A launch file in ``tmp_path`` whose output folder is ``tmp_path / "out"``."""
    lines = [
        "[system]",
        f'name = "{name}"',
        f'prefix = "test/{name}"',
        f"output = {toml_value(tmp_path / 'out')}",
    ]
    sections = {"launch": {"start_timeout_s": 20.0, "stop_timeout_s": 3.0, **(launch or {})}}
    if zenoh:
        sections["zenoh"] = zenoh
    for title, table in sections.items():
        lines.append(f"[{title}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    for node, table in nodes.items():
        lines.append(f"[nodes.{node}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def is_running(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def processes_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line contains ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmdline and is_running(int(entry.name)):
            found.append(int(entry.name))
    return found


def wait_until(condition: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = condition()
        if result:
            return result
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def tls_available() -> bool:
    return shutil.which("openssl") is not None


class Proc:
    """A child process (launcher or router) with its output collected line by line."""

    def __init__(self, args: list[str], cwd: Path, env: dict[str, str] | None = None) -> None:
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=cwd,
            env={**os.environ, **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = TIMEOUT_S) -> re.Match[str]:
        def found() -> re.Match[str] | None:
            match = re.search(pattern, self.text)
            if match is None and self.proc.poll() is not None:
                self._reader.join(timeout=2)
                match = re.search(pattern, self.text)
                if match is None:
                    raise AssertionError(f"exited ({self.proc.returncode}) before {pattern!r}")
            return match

        try:
            return wait_until(found, timeout, repr(pattern))
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n--- output ---\n{self.text}") from None

    def wait(self, timeout: float = TIMEOUT_S) -> int:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"still running after {timeout} s:\n{self.text}") from None
        self._reader.join(timeout=5)
        return code

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)


@pytest.fixture
def launches(tmp_path: Path) -> Iterator[Callable[..., Proc]]:
    """Start ``python -m runtime.cli.launch ...`` or ``runtime.cli.router``; all killed after."""
    started: list[Proc] = []

    def start(*args: str, module: str = "runtime.cli.launch") -> Proc:
        env = {"PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
        proc = Proc(["-m", module, *args], cwd=tmp_path, env=env)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.kill()
    for pid_file in tmp_path.rglob("*.pid"):
        pid = int(pid_file.read_text())
        if is_running(pid):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)


def summary(tmp_path: Path) -> dict[str, Any]:
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    data["by_name"] = {n["name"]: n for n in data["nodes"]}
    return data


def node_pids(tmp_path: Path, names: list[str]) -> dict[str, int]:
    return {n: int((tmp_path / "out" / f"{n}.pid").read_text()) for n in names}


# -- launch ---------------------------------------------------------------------------------
def test_two_tickers_run_for_the_duration_and_stop_cleanly(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path,
        {"fast": {"kind": "ticker", "rate_hz": 1000}, "slow": {"kind": "ticker", "rate_hz": 50}},
    )
    launcher = launches(str(path), "--duration", "2.5")
    assert launcher.wait() == 0, launcher.text
    text = launcher.text
    assert "all 2 node(s) alive: fast, slow" in text
    assert re.search(r"^\[fast\] .*alive on test/sys/alive/fast", text, re.M)  # prefixed lines
    # reverse start order on stop
    assert text.index("stopped slow (SIGINT)") < text.index("stopped fast (SIGINT)")
    assert "lfd launch summary: sys (duration of 2.5 s elapsed), exit code 0" in text
    result = summary(tmp_path)
    assert result["exit_code"] == 0
    for name, rate in (("fast", 1000.0), ("slow", 50.0)):
        node = result["by_name"][name]
        assert node["exit_code"] == 0 and node["stopped_by"] == "SIGINT", node
        assert node["restarts"] == 0
        assert node["uptime_s"] >= 2.5
        assert node["stats"]["rate_hz"] == rate  # the last Stats message of the node
        assert node["stats"]["ticks"] > 0
    out = tmp_path / "out"
    spec = json.loads((out / "fast.spec.json").read_text())
    assert spec["name"] == "fast" and spec["prefix"] == "test/sys"
    assert spec["zenoh"]["connect"] == [result["rendezvous"]]
    assert "alive on test/sys/alive/fast" in (out / "fast.log").read_text()


def test_a_failing_node_stops_the_others(tmp_path: Path, launches: Callable[..., Proc]) -> None:
    path = write_config(
        tmp_path,
        {
            "steady": {"kind": "ticker", "rate_hz": 100},
            "flaky": {"kind": "ticker", "rate_hz": 100, "fail_after_s": 0.5},
        },
    )
    launcher = launches(str(path))
    assert launcher.wait() == 1, launcher.text
    text = launcher.text
    assert "node 'flaky' (ticker) failed: it exited with exit code 1" in text
    assert "deliberate failure" in text  # the node's last log lines are shown
    result = summary(tmp_path)
    assert result["by_name"]["flaky"]["exit_code"] == 1
    assert result["by_name"]["steady"]["stopped_by"] == "SIGINT"
    assert result["by_name"]["steady"]["exit_code"] == 0
    assert not any(is_running(p) for n in result["nodes"] for p in n["pids"])


def test_a_node_killed_with_sigkill_is_detected(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path, {"a": {"kind": "ticker", "rate_hz": 100}, "b": {"kind": "ticker"}}
    )
    launcher = launches(str(path))
    launcher.wait_for("all 2 node[(]s[)] alive")
    pids = node_pids(tmp_path, ["a", "b"])
    os.kill(pids["b"], signal.SIGKILL)
    assert launcher.wait() == 1, launcher.text
    assert "node 'b' (ticker) failed: it exited with signal SIGKILL" in launcher.text
    result = summary(tmp_path)
    assert result["by_name"]["b"]["exit_code"] == -9
    assert result["by_name"]["a"]["stopped_by"] == "SIGINT"
    assert not is_running(pids["a"])


def test_a_node_that_finishes_ends_the_launch_cleanly(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path,
        {
            "steady": {"kind": "ticker", "rate_hz": 100},
            "done": {"kind": "ticker", "stop_after_s": 0.5},
        },
        launch={"on_failure": "restart"},  # a clean exit is not a failure: no restart
    )
    launcher = launches(str(path), "--quiet")
    assert launcher.wait() == 0, launcher.text
    assert "done finished (exit code 0); stopping the others" in launcher.text
    result = summary(tmp_path)
    assert result["reason"] == "done finished"
    assert result["by_name"]["done"]["restarts"] == 0
    assert result["by_name"]["done"]["stopped_by"] == "exited"
    assert result["by_name"]["steady"]["stopped_by"] == "SIGINT"


def test_restart_policy_restarts_up_to_the_limit(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path,
        {
            "steady": {"kind": "ticker", "rate_hz": 100},
            "flaky": {"kind": "ticker", "rate_hz": 100, "fail_after_s": 0.3},
        },
        launch={"on_failure": "restart", "max_restarts": 2, "restart_delay_s": 0.1},
    )
    launcher = launches(str(path))
    assert launcher.wait() == 1, launcher.text
    text = launcher.text
    assert "restarting flaky (1/2)" in text and "restarting flaky (2/2)" in text
    assert "gave up after 2 restart(s)" in text
    result = summary(tmp_path)
    flaky, steady = result["by_name"]["flaky"], result["by_name"]["steady"]
    assert flaky["restarts"] == 2
    assert len(set(flaky["pids"])) == 3  # the first process and two restarts
    assert flaky["exit_code"] == 1
    assert steady["restarts"] == 0 and len(steady["pids"]) == 1
    assert steady["stopped_by"] == "SIGINT"
    assert (tmp_path / "out" / "flaky.log").read_text().count("--- restart") == 2


def test_sigint_to_the_launcher_leaves_no_process(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path,
        {"a": {"kind": "ticker"}, "b": {"kind": "echo"}, "c": {"kind": "ticker"}},
        launch={"sequential_start": True},
    )
    launcher = launches(str(path), "--quiet")
    launcher.wait_for("all 3 node[(]s[)] alive")
    text = launcher.text  # sequential start: each node is alive before the next starts
    assert text.index("a is alive") < text.index("started b") < text.index("b is alive")
    assert text.index("b is alive") < text.index("started c")
    pids = node_pids(tmp_path, ["a", "b", "c"])
    assert all(is_running(p) for p in pids.values())
    # While it runs, endpoint.json says where a client joins; a session connecting there sees
    # every node.
    endpoint = json.loads((tmp_path / "out" / "endpoint.json").read_text())
    assert endpoint["prefix"] == "test/sys" and endpoint["pid"] == launcher.proc.pid
    with zenoh.open(ZenohSection(connect=endpoint["connect"]).to_zenoh_config()) as session:

        def alive() -> bool:  # the tokens reach a session a moment after it connects
            replies = session.liveliness().get("test/sys/alive/*", timeout=2.0)
            names = sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok)
            return names == ["a", "b", "c"]

        wait_until(alive, 15, "the three nodes' liveliness tokens through endpoint.json")
    launcher.signal(signal.SIGINT)
    assert launcher.wait() == 0, launcher.text
    assert "stopped by SIGINT" in launcher.text
    assert not (tmp_path / "out" / "endpoint.json").exists()  # nothing listens there now
    assert summary(tmp_path)["rendezvous"] == endpoint["connect"][0]
    assert not [p for p in pids.values() if is_running(p)]
    assert processes_mentioning(str(tmp_path / "out")) == []
    assert "[a]" not in launcher.text  # --quiet: node output only in the log files
    assert "alive on test/sys/alive/a" in (tmp_path / "out" / "a.log").read_text()


def test_nodes_die_with_a_killed_launcher(tmp_path: Path, launches: Callable[..., Proc]) -> None:
    path = write_config(tmp_path, {"a": {"kind": "ticker"}, "b": {"kind": "ticker"}})
    launcher = launches(str(path), "--quiet")
    launcher.wait_for("all 2 node[(]s[)] alive")
    pids = node_pids(tmp_path, ["a", "b"])
    os.kill(launcher.proc.pid, signal.SIGKILL)  # no clean-up possible: PR_SET_PDEATHSIG
    launcher.wait()
    wait_until(lambda: not any(is_running(p) for p in pids.values()), 20, "orphans to exit")


def test_a_node_failing_in_setup_is_reported_with_its_log(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path, {"good": {"kind": "ticker"}, "broken": {"kind": BAD_KIND, "mode": "raise"}}
    )
    launcher = launches(str(path))
    assert launcher.wait() == 3, launcher.text
    text = launcher.text
    assert "node 'broken'" in text and "exited with code 1 before becoming alive" in text
    report = text[text.index("node 'broken'") :]
    assert "deliberate failure in setup" in report  # its last log lines
    assert "bad_setup: setting up in mode raise" in report
    result = summary(tmp_path)
    assert result["by_name"]["good"]["stopped_by"] == "SIGINT"
    assert "broken did not come up" in result["reason"]


def test_a_node_that_never_comes_alive_times_out(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    path = write_config(
        tmp_path,
        {"good": {"kind": "ticker"}, "stuck": {"kind": BAD_KIND, "mode": "hang"}},
        launch={"start_timeout_s": 4.0, "stop_timeout_s": 1.5},  # > node.FORCE_EXIT_AFTER_S
    )
    launcher = launches(str(path))
    assert launcher.wait() == 3, launcher.text
    text = launcher.text
    assert "node 'stuck'" in text and "not alive within start_timeout_s = 4 s" in text
    assert "bad_setup: setting up in mode hang" in text[text.index("node 'stuck'") :]
    result = summary(tmp_path)
    assert result["by_name"]["stuck"]["stopped_by"] == "SIGTERM"  # SIGINT was ignored
    assert result["by_name"]["good"]["stopped_by"] == "SIGINT"
    assert not any(is_running(p) for n in result["nodes"] for p in n["pids"])


# -- router ---------------------------------------------------------------------------------
def client_session(endpoint: str, extra: dict[str, Any] | None = None) -> Any:
    from runtime.bus.zenoh_config import ZenohSection

    section = ZenohSection(mode="client", listen=[], connect=[endpoint], extra=extra or {})
    import zenoh

    return zenoh.open(section.to_zenoh_config())


def test_two_clients_reach_each_other_through_lfd_router(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = launches("--listen", endpoint, module="runtime.cli.router")
    router.wait_for("listening on " + re.escape(endpoint))
    received: list[bytes] = []
    alice = client_session(endpoint)
    bob = client_session(endpoint)
    try:
        sub = bob.declare_subscriber(
            "test/router/**", lambda s: received.append(s.payload.to_bytes())
        )

        def delivered() -> bool:
            alice.put("test/router/x", b"hello")
            return bool(received)

        wait_until(delivered, 10, "a sample through the router")
        assert received[0] == b"hello"
        assert len(alice.info.routers_zid()) == 1
        router.wait_for("client [0-9a-f]+ connected")
        sub.undeclare()
    finally:
        alice.close()
        bob.close()
    router.wait_for("client [0-9a-f]+ left")
    router.signal(signal.SIGINT)
    assert router.wait() == 0
    assert "lfd router: closed" in router.text


def test_launch_in_client_mode_through_the_router(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = launches("--listen", endpoint, module="runtime.cli.router")
    router.wait_for("listening on")
    path = write_config(
        tmp_path,
        {"a": {"kind": "ticker", "rate_hz": 100}, "b": {"kind": "ticker", "rate_hz": 100}},
        zenoh={"mode": "client", "listen": [], "connect": [endpoint]},
    )
    launcher = launches(str(path), "--quiet")
    launcher.wait_for("all 2 node[(]s[)] alive")
    # the same nodes launched again on the same network: refused before starting anything
    (tmp_path / "second").mkdir()
    second = launches(str(path), "--set", f"system.output='{tmp_path / 'second'}'")
    assert second.wait() == 3, second.text
    assert "node(s) a, b already alive under prefix 'test/sys'" in second.text
    assert not list((tmp_path / "second").glob("*.spec.json"))
    launcher.signal(signal.SIGINT)
    assert launcher.wait() == 0, launcher.text
    result = summary(tmp_path)
    assert result["rendezvous"] is None  # in client mode the router is the meeting point
    # each node's last Stats (published as it stops) reached the launcher through the router
    assert all(n["stats"].get("ticks", 0) > 0 for n in result["nodes"])


def doc_block(name: str) -> str:
    """The code block of docs/networking.md that follows ``<!-- file: NAME -->``."""
    text = (REPO / "docs" / "networking.md").read_text()
    match = re.search(rf"<!-- file: {re.escape(name)} -->\s*```\w*\n(.*?)```", text, re.S)
    assert match, f"docs/networking.md has no block for {name}"
    return match.group(1)


@pytest.mark.skipif(not tls_available(), reason="openssl is needed to make test certificates")
def test_tls_and_password_example_of_the_docs(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    """docs/networking.md's certificates, router and client files, as written there."""
    script = tmp_path / "make-certs.sh"
    script.write_text(doc_block("make-certs.sh"))
    subprocess.run(["bash", str(script)], cwd=tmp_path, check=True, timeout=60, capture_output=True)
    (tmp_path / "router.toml").write_text(doc_block("router.toml"))
    (tmp_path / "users.txt").write_text(doc_block("users.txt"))
    (tmp_path / "teleop.toml").write_text(doc_block("teleop.toml"))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = launches("--config", "router.toml", "--listen", endpoint, module="runtime.cli.router")
    router.wait_for("listening on " + re.escape(endpoint))
    common = [f"--set=zenoh.connect=['{endpoint}']", f"--set=system.output='{tmp_path / 'out'}'"]
    launcher = launches("teleop.toml", *common, "--duration", "1", "--quiet")
    assert launcher.wait() == 0, launcher.text
    assert summary(tmp_path)["exit_code"] == 0
    bad = launches(
        "teleop.toml", *common, '--set=zenoh.extra."transport/auth/usrpwd/password"=wrong'
    )
    assert bad.wait() == 3, bad.text  # the router refuses the session
    assert "cannot open the launcher's Zenoh session" in bad.text


def test_a_second_launch_into_a_held_output_folder_is_refused_naming_the_holder(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    """Issue 12: two launches sharing an output folder took over each other's nodes."""
    first = write_config(tmp_path, {"a": {"kind": "ticker", "rate_hz": 50}}, name="one")
    second = write_config(tmp_path, {"a": {"kind": "ticker", "rate_hz": 7}}, name="two")
    holder = launches(str(first))
    holder.wait_for("all 1 node[(]s[)] alive")
    spec = (tmp_path / "out" / "a.spec.json").read_text()
    pid = int((tmp_path / "out" / "a.pid").read_text())
    other = launches(str(second))
    assert other.wait(30) == 2, other.text
    assert f"is in use by launch one: pid {holder.proc.pid} on host" in other.text
    assert "one.toml" in other.text  # the holder's command
    assert (tmp_path / "out" / "a.spec.json").read_text() == spec  # nothing taken over
    assert int((tmp_path / "out" / "a.pid").read_text()) == pid and is_running(pid)
    holder.signal(signal.SIGINT)
    assert holder.wait() == 0, holder.text
    from runtime.bus.folder_lock import LAUNCH_LOCK, FolderLock

    FolderLock(tmp_path / "out", LAUNCH_LOCK).release()  # free again once the holder is gone


def test_a_stopped_node_is_reported_hung_killed_and_fails_the_launch(
    tmp_path: Path, launches: Callable[..., Proc]
) -> None:
    """Issue 12: a SIGSTOPped node kept its liveliness token and went unnoticed."""
    path = write_config(
        tmp_path,
        {"a": {"kind": "ticker", "rate_hz": 50}, "b": {"kind": "ticker", "rate_hz": 50}},
        launch={"hang_timeout_s": 2.0},
    )
    launcher = launches(str(path))
    launcher.wait_for("all 2 node[(]s[)] alive")
    pids = node_pids(tmp_path, ["a", "b"])
    stopped_at = time.monotonic()
    os.kill(pids["b"], signal.SIGSTOP)
    assert launcher.wait() == 1, launcher.text
    took = time.monotonic() - stopped_at
    text = launcher.text
    assert re.search(r"b is hung: no heartbeat for [\d.]+ s \(hang_timeout_s = 2\)", text), text
    assert "node 'b' (ticker) failed: hung: no heartbeat for" in text
    assert "a is hung" not in text
    assert took < 2.0 + 1.0 + 5.0, took  # timeout, one heartbeat period, stopping a
    result = summary(tmp_path)
    assert result["by_name"]["b"]["exit_code"] == -9
    assert result["by_name"]["a"]["stopped_by"] == "SIGINT"
    assert not is_running(pids["a"]) and not is_running(pids["b"])
