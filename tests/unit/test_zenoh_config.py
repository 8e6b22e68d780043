"""The [zenoh] section: loopback-only defaults, validation errors, the built zenoh.Config."""

from __future__ import annotations

import json

import pytest
import zenoh

from runtime.bus.zenoh_config import (
    ZenohSection,
    check_endpoint,
    is_loopback_endpoint,
    zenoh_config,
)


def _get(conf: zenoh.Config, path: str) -> object:
    return json.loads(conf.get_json(path))


def _own_locators(session: zenoh.Session, whatami: str) -> list[str]:
    """The locators the session advertises, read from its admin space."""
    zid = session.info.zid()
    for reply in session.get(f"@/{zid}/{whatami}", timeout=5.0):
        if reply.ok is not None:
            return list(json.loads(reply.ok.payload.to_bytes())["locators"])
    raise AssertionError(f"no admin-space reply for @/{zid}/{whatami}")


def test_default_section_is_loopback_peer_without_multicast() -> None:
    conf = ZenohSection().to_zenoh_config()
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(conf, "connect/endpoints") == []
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is True


def test_zenohs_own_default_would_listen_everywhere() -> None:
    """Guard: the reason every field is written explicitly (Zenoh's default is tcp/[::]:0)."""
    endpoints = _get(zenoh.Config(), "listen/endpoints")
    assert "[::]" in json.dumps(endpoints)
    assert _get(zenoh_config(), "listen/endpoints") == ["tcp/127.0.0.1:0"]


@pytest.mark.parametrize("mode", ["peer", "router"])
def test_session_locators_are_loopback_only(mode: str) -> None:
    section = ZenohSection(mode=mode)
    conf = section.to_zenoh_config()
    conf.insert_json5("adminspace/enabled", "true")
    with zenoh.open(conf) as session:
        locators = _own_locators(session, mode)
    assert locators, "the session should listen somewhere"
    for loc in locators:
        assert loc.startswith("tcp/127.0.0.1:"), loc
        assert not loc.endswith(":0"), f"port 0 should be resolved: {loc}"


def test_from_dict_round_trip_and_defaults() -> None:
    assert ZenohSection.from_dict({}) == ZenohSection()
    assert ZenohSection.from_dict(None) == ZenohSection()
    section = ZenohSection.from_dict(
        {
            "mode": "client",
            "listen": [],
            "connect": ["tcp/127.0.0.1:7447"],
            "multicast_scouting": False,
            "gossip_scouting": False,
            "extra": {"transport/auth/usrpwd/user": "alice"},
        }
    )
    assert ZenohSection.from_dict(section.to_dict()) == section
    conf = section.to_zenoh_config()
    assert _get(conf, "mode") == "client"
    assert _get(conf, "transport/auth/usrpwd/user") == "alice"
    assert _get(conf, "scouting/gossip/enabled") is False


def test_with_connect_adds_once() -> None:
    section = ZenohSection().with_connect("tcp/127.0.0.1:4000")
    assert section.connect == ["tcp/127.0.0.1:4000"]
    assert section.with_connect("tcp/127.0.0.1:4000").connect == ["tcp/127.0.0.1:4000"]
    assert ZenohSection().connect == []


def test_extra_applied_before_fields_cannot_reenable_multicast() -> None:
    section = ZenohSection.from_dict({"extra": {"scouting": {"gossip": {"multihop": True}}}})
    conf = section.to_zenoh_config()
    assert _get(conf, "scouting/gossip/multihop") is True
    assert _get(conf, "scouting/multicast/enabled") is False


@pytest.mark.parametrize(
    ("mapping", "fragment"),
    [
        ({"lsten": []}, "unknown key(s) 'lsten'"),
        ({"mode": "server"}, "[zenoh].mode"),
        ({"listen": "tcp/127.0.0.1:0"}, "[zenoh].listen: expected a list"),
        ({"listen": ["127.0.0.1:7447"]}, "[zenoh].listen[0]"),
        ({"connect": ["tcp/127.0.0.1:99999"]}, "[zenoh].connect[0]"),
        ({"connect": ["tcp/127.0.0.1:x"]}, "port 0..65535"),
        ({"multicast_scouting": "no"}, "[zenoh].multicast_scouting"),
        ({"gossip_scouting": 1}, "[zenoh].gossip_scouting"),
        ({"extra": ["x"]}, "[zenoh].extra: expected a table"),
        ({"extra": {"mode": "peer"}}, "use [zenoh].mode"),
        ({"extra": {"listen/endpoints": []}}, "use [zenoh].listen"),
        ({"extra": {"scouting/multicast/enabled": True}}, "use [zenoh].multicast_scouting"),
        ({"extra": {"no/such/key": 1}}, "[zenoh].extra['no/such/key']"),
        ({"extra": {"transport/link/tx/lease": "soon"}}, "transport/link/tx/lease"),
    ],
)
def test_bad_section_gives_clear_error(mapping: dict, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        ZenohSection.from_dict(mapping)
    assert fragment in str(info.value)


def test_where_prefix_is_used() -> None:
    with pytest.raises(ValueError, match=r"^launch\.toml \[zenoh\]\.mode"):
        ZenohSection.from_dict({"mode": 3}, where="launch.toml [zenoh]")


def test_not_a_table() -> None:
    with pytest.raises(ValueError, match="expected a table"):
        ZenohSection.from_dict(["peer"])


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:0", "tcp/[::1]:7447", "tls/host.example:7447", "unixsock-stream/x"]
)
def test_check_endpoint_accepts(endpoint: str) -> None:
    assert check_endpoint(endpoint) == endpoint


def test_is_loopback_endpoint() -> None:
    assert is_loopback_endpoint("tcp/127.0.0.1:0")
    assert is_loopback_endpoint("tcp/[::1]:7447")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447")
    assert not is_loopback_endpoint("tcp/[::]:0")
