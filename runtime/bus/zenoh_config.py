"""The ``[zenoh]`` section of a launch file and the :class:`zenoh.Config` built from it.

Embedded default
----------------
Without a ``[zenoh]`` section every node opens a session in **peer** mode that listens on
``tcp/127.0.0.1:0`` (loopback, a free port chosen by the OS), with **multicast scouting off**
and gossip scouting on. Nothing listens on another interface unless the launch file names
such an endpoint explicitly. Zenoh's own defaults are never relied upon for anything that
opens a socket: :meth:`ZenohSection.to_zenoh_config` always writes ``mode``,
``listen/endpoints``, ``connect/endpoints``, ``scouting/multicast/enabled`` and
``scouting/gossip/enabled`` (Zenoh's built-in default would listen on ``tcp/[::]:0``, i.e.
every interface, and scout by UDP multicast).

Discovery without multicast (peer mode)
---------------------------------------
The launcher opens its own session listening on a *rendezvous* endpoint, a free loopback port
it picks (``tcp/127.0.0.1:<port>``), and adds that endpoint to the ``connect`` list of every
node. Each node listens on ``tcp/127.0.0.1:0``. When a node connects to the rendezvous peer,
gossip scouting tells it the locators of the other peers the rendezvous knows, and the node
opens a direct TCP link to each of them (``session.info.peers_zid()`` lists every node, and
``session.info.links()`` shows one link per pair). Samples therefore flow directly between
two nodes, not through the launcher; the launcher's session only has to exist while nodes
are joining. ``tests/integration/test_node_messaging.py`` checks the direct links, and
``tools/bench_roundtrip.py`` measures the round-trip latency over them.

Opening the bus
---------------
Listening on an address other than loopback, or multicast scouting, is refused unless
``allow_remote = true`` (checked by :class:`ZenohSection` itself, so at config check time);
with it, :func:`open_bus_warnings` says what is open without TLS, and the launcher prints it.
Locator schemes outside :data:`PROTOCOLS` are refused, and :func:`port_in_use` probes a fixed
port. See docs/security.md.

Several machines
----------------
Name the endpoints (``listen = ["tcp/192.168.1.10:7447"]``, ``connect = [...]``) or use
``mode = "client"`` with a router. Everything else Zenoh can do (TLS, user/password
authentication, QoS, ...) goes in ``[zenoh.extra]``: each key is a Zenoh configuration path
(``"transport/auth/usrpwd/user"``) and its value is written verbatim as JSON5 with
:meth:`zenoh.Config.insert_json5`, before the section's own fields, so that the fields above
always win. Keys that would duplicate a field (``mode``, ``listen/endpoints``, ...) are
rejected with an error that names the field to use instead.
"""

from __future__ import annotations

import json
import re
import socket
from typing import Annotated, Any, Literal

import msgspec
import zenoh
from msgspec import Meta

from runtime.bus import tables

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)

# Zenoh configuration paths written from the section's own fields; ``extra`` may not set them.
_MANAGED_PATHS = {
    "mode": "mode",
    "listen/endpoints": "listen",
    "connect/endpoints": "connect",
    "scouting/multicast/enabled": "multicast_scouting",
    "scouting/gossip/enabled": "gossip_scouting",
}
# <protocol>/<address>[?<metadata>][#<config>] (Zenoh's endpoint syntax).
_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9+-]*/[^\s?#]+(\?[^\s#]*)?(#\S*)?$")
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PROTOCOLS = (*_HOST_PORT_PROTOCOLS, "unixsock-stream", "unixpipe", "serial", "vsock")
"""Locator schemes Zenoh 1.x knows; any other is refused when the config is checked."""
ENCRYPTED_PROTOCOLS = ("tls", "quic")


def _default_listen() -> list[str]:
    return list(DEFAULT_LISTEN)


Endpoints = Annotated[list[str], Meta(extra={"expected": "a list of endpoints"})]
"""Checked one by one by :func:`check_endpoint` (``__post_init__``)."""
ZENOH_WORDING = tables.Wording(show=repr, choices=", ".join)
"""``[zenoh].mode: expected one of peer, client, router, got 'server'``."""


class ZenohSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Validated Zenoh settings shared by every node of one launch.

    Parameters
    ----------
    mode : {"peer", "client", "router"}
        Zenoh's node mode.
    listen : list of str
        Endpoints the session listens on (``tcp/127.0.0.1:0`` by default: loopback only).
    connect : list of str
        Endpoints the session connects to (the launcher adds its rendezvous endpoint).
    multicast_scouting : bool
        UDP multicast discovery (off by default; it would send to the LAN).
    gossip_scouting : bool
        Learn other peers' locators from the peers one is connected to (on by default).
    extra : dict
        Further Zenoh configuration, ``{"config/path": json_value}``, inserted verbatim.
    allow_remote : bool
        Off by default: listening on a non-loopback address or scouting by multicast is
        refused. On: allowed, and :func:`open_bus_warnings` says loudly what is open.
    """

    mode: Literal[MODES] = "peer"
    listen: Endpoints = msgspec.field(default_factory=_default_listen)
    connect: Endpoints = msgspec.field(default_factory=list)
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    extra: dict[str, Any] = msgspec.field(default_factory=dict)
    allow_remote: bool = False

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            for i, endpoint in enumerate(getattr(self, name)):
                check_endpoint(endpoint, f"{name}[{i}]")
        _check_extra(self.extra, "extra")
        if self.allow_remote:
            return
        if self.multicast_scouting:
            raise ValueError(
                "multicast_scouting: multicast announces the bus to the whole LAN; set "
                "[zenoh] allow_remote = true to allow it (see docs/security.md)"
            )
        for i, endpoint in enumerate(self.listen):
            if not is_loopback_endpoint(endpoint):
                raise ValueError(
                    f"listen[{i}]: {endpoint!r} listens beyond this machine (not 127.0.0.1 "
                    "or [::1]); set [zenoh] allow_remote = true to allow it, with TLS "
                    "(see docs/security.md)"
                )

    @classmethod
    def from_dict(cls, d: Any, where: str = "[zenoh]") -> ZenohSection:
        """Validate a mapping (a parsed TOML table or the spec JSON) into a section.

        Raises
        ------
        ValueError
            On an unknown key, a value of the wrong type, an unknown mode, a malformed
            endpoint or an ``extra`` entry that Zenoh refuses; the message names the key.
        """
        if d is None:
            d = {}
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected a table, got {type(d).__name__}")
        known = tables.field_names(cls)
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(sorted(known))}"
            )
        section = tables.convert(d, cls, where, ZENOH_WORDING)
        section.to_zenoh_config(where=where)  # let Zenoh itself reject what it cannot use
        return section

    def to_dict(self) -> dict[str, Any]:
        """The section as plain JSON-able data (``from_dict(s.to_dict()) == s``)."""
        return {
            "mode": self.mode,
            "listen": list(self.listen),
            "connect": list(self.connect),
            "multicast_scouting": self.multicast_scouting,
            "gossip_scouting": self.gossip_scouting,
            "extra": json.loads(json.dumps(self.extra)),
            "allow_remote": self.allow_remote,
        }

    def with_connect(self, *endpoints: str) -> ZenohSection:
        """A copy that also connects to ``endpoints`` (e.g. the launcher's rendezvous)."""
        added = [e for e in endpoints if e not in self.connect]
        return msgspec.structs.replace(self, connect=[*self.connect, *added])

    def to_zenoh_config(self, where: str = "[zenoh]") -> zenoh.Config:
        """Build the :class:`zenoh.Config` (``extra`` first, then the section's own fields).

        Raises
        ------
        ValueError
            If Zenoh refuses a value; the message names the key.
        """
        conf = zenoh.Config()
        for path, value in self.extra.items():
            _insert(conf, path, value, f"{where}.extra[{path!r}]")
        _insert(conf, "mode", self.mode, f"{where}.mode")
        _insert(conf, "listen/endpoints", list(self.listen), f"{where}.listen")
        _insert(conf, "connect/endpoints", list(self.connect), f"{where}.connect")
        _insert(
            conf,
            "scouting/multicast/enabled",
            self.multicast_scouting,
            f"{where}.multicast_scouting",
        )
        _insert(conf, "scouting/gossip/enabled", self.gossip_scouting, f"{where}.gossip_scouting")
        return conf


def zenoh_config(section: ZenohSection | None = None) -> zenoh.Config:
    """The :class:`zenoh.Config` of ``section`` (the embedded loopback default if ``None``)."""
    return (section or ZenohSection()).to_zenoh_config()


def _insert(conf: zenoh.Config, path: str, value: Any, where: str) -> None:
    try:
        conf.insert_json5(path, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"{where}: Zenoh rejects {value!r}: {_short_zerror(exc)}") from None


def _short_zerror(exc: Exception) -> str:
    """Zenoh's message without the Rust source location."""
    text = str(exc)
    match = re.search(r'msg: "(.*?)(?: at /[^"]*)?"', text) or re.search(r'Str\("(.*?)"\)', text)
    if match:
        return match.group(1)
    return re.sub(r"\s+at /\S+$", "", text)


def check_endpoint(value: Any, where: str = "endpoint") -> str:
    """Check one Zenoh endpoint ``<protocol>/<address>[?<metadata>][#<config>]``.

    For ``tcp``, ``udp``, ``tls``, ``quic`` and ``ws`` the address must be ``host:port`` with
    ``port`` in 0..65535 (IPv6 hosts in brackets).
    """
    if not isinstance(value, str) or not _ENDPOINT_RE.match(value):
        raise ValueError(
            f"{where}: expected an endpoint like 'tcp/127.0.0.1:7447', got {value!r:.100}"
        )
    protocol, _, rest = value.partition("/")
    if protocol not in PROTOCOLS:
        raise ValueError(
            f"{where}: unknown locator scheme {protocol!r} in {value!r:.100}; Zenoh knows "
            f"{', '.join(PROTOCOLS)}"
        )
    if protocol in _HOST_PORT_PROTOCOLS:
        address = re.split(r"[?#]", rest, maxsplit=1)[0]
        host, sep, port = address.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"{where}: expected host:port with port 0..65535 in {value!r}")
    return value


def _check_extra(value: dict[str, Any], where: str) -> None:
    for path in value:
        normal = path.strip("/")
        if not normal:
            raise ValueError(f"{where}: keys must be non-empty Zenoh config paths, got {path!r}")
        if normal in _MANAGED_PATHS:
            raise ValueError(
                f"{where}[{path!r}]: set by the section itself; use "
                f"[zenoh].{_MANAGED_PATHS[normal]} instead"
            )
    try:
        json.dumps(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: values must be JSON-compatible ({exc})") from None


def is_loopback_endpoint(endpoint: str) -> bool:
    """True if ``endpoint`` stays on this machine: a host:port endpoint on 127.0.0.0/8,
    ``[::1]`` or ``localhost``, or a Unix socket or pipe."""
    protocol, _, rest = endpoint.partition("/")
    if protocol in ("unixsock-stream", "unixpipe"):
        return True
    host = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")[0]
    return host.startswith("127.") or host in ("[::1]", "localhost")


def open_bus_warnings(section: ZenohSection) -> list[str]:
    """What is open to the network with ``allow_remote``: one line per problem (empty when
    every non-loopback endpoint is TLS or QUIC and multicast scouting is off)."""
    lines = []
    plain = [
        e
        for e in section.listen
        if not is_loopback_endpoint(e) and e.partition("/")[0] not in ENCRYPTED_PROTOCOLS
    ]
    if plain:
        lines.append(
            f"THE BUS IS OPEN: listening on {', '.join(plain)} without TLS: anyone who reaches "
            "this port can publish setpoints and trajectories, unauthenticated "
            "(see docs/security.md for mutual TLS and access control)"
        )
    if section.multicast_scouting:
        lines.append(
            "multicast scouting is on: this bus is announced to, and joins, every Zenoh "
            "session on the LAN"
        )
    return lines


def port_in_use(endpoint: str) -> str | None:
    """Why a fixed TCP/UDP/TLS/QUIC port of ``endpoint`` cannot be listened on now, or None
    (port 0, another scheme, or free). The socket is closed again at once."""
    protocol, _, rest = endpoint.partition("/")
    if protocol not in _HOST_PORT_PROTOCOLS:
        return None
    host, _, port = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")
    if int(port) == 0:
        return None
    host = host.strip("[]")
    kind = socket.SOCK_DGRAM if protocol in ("udp", "quic") else socket.SOCK_STREAM
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, kind) as sock:
            if kind == socket.SOCK_STREAM:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, int(port)))
    except OSError as exc:
        return f"cannot listen on {endpoint}: {exc.strerror or exc}"
    return None
