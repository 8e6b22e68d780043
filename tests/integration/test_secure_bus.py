"""configs/secure (docs/security.md) on loopback: mutual TLS and Zenoh's access control.

A real router process (``lfd router --config configs/secure/router.toml``) with test
certificates made by ``configs/secure/make-certs.sh``; the subscriber and the publishers are
client sessions of this test process. Only the identity "interpolator" gets setpoints through;
another identity of the same CA cannot publish them, and a session without a certificate, with
a certificate of another CA or over plain TCP cannot connect at all.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
import zenoh
from node_procs import free_port, stop_process, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import Setpoint, encode
from runtime.bus.zenoh_config import ZenohSection
from runtime.launch.config import load_config

REPO = Path(__file__).resolve().parents[2]
SECURE = REPO / "configs" / "secure"

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certs"),
]


def _certs(folder: Path, identities: str, name: str = "certs") -> Path:
    env = {"PATH": "/usr/bin:/bin", "IDENTITIES": identities, "ROUTER_HOST": "127.0.0.1"}
    subprocess.run(
        ["bash", str(SECURE / "make-certs.sh")], cwd=folder, env=env, check=True, timeout=60
    )
    if name != "certs":
        (folder / "certs").rename(folder / name)
    return folder / name


def _client(endpoint: str, certs: Path | None, identity: str | None) -> zenoh.Config:
    extra: dict[str, Any] = {
        "transport/link/protocols": [endpoint.partition("/")[0]],
        "transport/link/tls/root_ca_certificate": str(certs / "ca.pem") if certs else "",
    }
    if identity is not None and certs is not None:
        extra |= {
            "transport/link/tls/enable_mtls": True,
            "transport/link/tls/connect_certificate": str(certs / f"{identity}.pem"),
            "transport/link/tls/connect_private_key": str(certs / f"{identity}.key"),
        }
    if certs is None:
        extra = {}
    section = ZenohSection(mode="client", listen=[], connect=[endpoint], extra=extra)
    return section.to_zenoh_config()


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """One router process and one set of certificates for the module."""
    tmp_path = tmp_path_factory.mktemp("secure")
    _certs(tmp_path, "interpolator planner robot")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    args = ["--config", str(SECURE / "router.toml"), "--listen", endpoint, "--quiet"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "runtime.cli.router", *args],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "listening on " + endpoint in line, line
        yield endpoint, tmp_path / "certs"
    finally:
        stop_process(proc)


def test_only_the_interpolator_identity_publishes_setpoints(router: Any, tmp_path: Path) -> None:
    endpoint, certs = router
    key = Keys("lfd").slave_servo_cp("right")
    got: list[bytes] = []
    with zenoh.open(_client(endpoint, certs, "robot")) as slave:
        slave.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
        intruders = {}
        for identity in ("robot", "planner"):  # valid certificates of the CA, other identities
            with zenoh.open(_client(endpoint, certs, identity)) as other:
                pub = other.declare_publisher(key)
                time.sleep(0.3)  # let the subscriber's declaration reach it
                payload = encode(Setpoint(arm="right", position=(0.1, 0.0, 0.0), source=identity))
                intruders[identity] = payload
                for _ in range(20):
                    pub.put(payload)
        with zenoh.open(_client(endpoint, certs, "interpolator")) as interpolator:
            pub = interpolator.declare_publisher(key)
            good = encode(Setpoint(arm="right", position=(0.0, 0.0, 0.0), source="teleop"))
            wait_until(lambda: pub.put(good) or good in got, 10, "the interpolator's setpoint")
        time.sleep(0.3)
    assert not [p for p in got if p in intruders.values()], "another identity published"


def test_no_certificate_another_ca_or_plain_tcp_cannot_connect(router: Any, tmp_path: Path) -> None:
    endpoint, certs = router
    (tmp_path / "rogue").mkdir()
    rogue = _certs(tmp_path / "rogue", "interpolator")  # same CN, another CA
    attempts = {
        "no client certificate": _client(endpoint, certs, None),
        "another CA": _client(endpoint, rogue, "interpolator"),
        "plain TCP": _client(endpoint.replace("tls/", "tcp/"), None, None),
    }
    for what, conf in attempts.items():
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
            pytest.fail(f"{what}: connected")


def test_the_secure_configs_pass_the_config_check(tmp_path: Path) -> None:
    config = load_config(SECURE / "client.toml")
    assert config.zenoh.mode == "client" and config.zenoh.extra["transport/link/tls/enable_mtls"]
    section = ZenohSection.from_dict(tomllib.loads((SECURE / "router.toml").read_text())["zenoh"])
    acl = section.extra["access_control"]
    assert acl["default_permission"] == "deny" and acl["enabled"]
