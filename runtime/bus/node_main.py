"""Process entry point of one node: ``python -m runtime.bus.node_main --spec SPEC.json``.

The launcher writes one spec file per node::

    {
      "name": "slave",                       # node name (one key chunk)
      "kind": "slave",                       # entry point of lfd.nodes, or "module:Class"
      "params": {"rate_hz": 1000},           # validated again with runtime.bus.node.build_params
      "prefix": "lfd",                       # key-expression prefix
      "zenoh": {"connect": ["tcp/127.0.0.1:41234"]},   # ZenohSection fields (all optional)
      "output_dir": "out/teleop",
      "log_level": "INFO",
      "system_name": "teleop",               # optional
      "config_path": "configs/teleop.toml",  # optional
      "heartbeat_hz": 1.0,                   # optional
      "clock": {"step_ns": 1000000, "exchange_ticks": 50, "realtime_factor": 0.0,
                "guard_s": 5.0, "owner": "slave", "participants": ["master", ...]}
                                             # optional: the sim clock (runtime.control.simclock)
    }

Exit codes: 0 after a clean shutdown (SIGINT, SIGTERM, or ``run`` returned), 1 when the node
raised (logged with its traceback), 2 when the spec itself is invalid (nothing started).

A SIGINT or SIGTERM that arrives while the process is still importing and building the node
is remembered and makes the node stop right after its setup (exit 0), so a launcher that
stops a node it has just started still gets a clean exit. Heavy imports (Zenoh, numpy) are
therefore done inside :func:`main`, after the provisional signal handlers are installed.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from runtime.bus.node import Node

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")  # as runtime.bus.node.LOG_LEVELS

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_SPEC = 2

REQUIRED_KEYS = ("name", "kind")
OPTIONAL_KEYS = (
    "params",
    "prefix",
    "zenoh",
    "output_dir",
    "log_level",
    "system_name",
    "config_path",
    "heartbeat_hz",
    "clock",
)


class SpecError(ValueError):
    """An invalid spec file; the message names the file and the key."""


def load_spec(path: Path) -> dict[str, Any]:
    """Read and check the shape of a spec file (types of the top-level keys)."""
    try:
        spec = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SpecError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"{path}: not JSON: {exc}") from None
    if not isinstance(spec, dict):
        raise SpecError(f"{path}: expected a JSON object, got {type(spec).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in spec]
    if missing:
        raise SpecError(f"{path}: missing key(s) {', '.join(missing)}")
    unknown = sorted(set(spec) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
    if unknown:
        allowed = ", ".join((*REQUIRED_KEYS, *OPTIONAL_KEYS))
        raise SpecError(f"{path}: unknown key(s) {', '.join(unknown)}; allowed: {allowed}")
    for key in ("name", "kind", "prefix", "output_dir", "log_level", "system_name"):
        if key in spec and not isinstance(spec[key], str):
            raise SpecError(f"{path}: {key}: expected a string, got {spec[key]!r}")
    if spec.get("log_level", "INFO") not in LOG_LEVELS:
        raise SpecError(
            f"{path}: log_level: expected one of {LOG_LEVELS}, got {spec['log_level']!r}"
        )
    for key in ("params", "zenoh", "clock"):
        if key in spec and not isinstance(spec[key], dict):
            raise SpecError(f"{path}: {key}: expected an object, got {spec[key]!r}")
    return spec


def build_node(spec: dict[str, Any], where: str = "spec") -> Node:
    """Resolve the kind, validate the parameters and the context, and build the node.

    Raises
    ------
    SpecError
        For anything wrong in the spec, with ``where`` and the key in the message.
    """
    import msgspec

    from runtime.bus.node import NodeContext, build_params, get_node_kind
    from runtime.bus.zenoh_config import ZenohSection
    from runtime.control.simclock import ClockSpec

    try:
        cls = get_node_kind(spec["kind"])
        params = build_params(cls.Params, spec.get("params") or {}, f"{where}: params")
        zenoh_section = ZenohSection.from_dict(spec.get("zenoh") or {}, f"{where}: zenoh")
        clock = None
        if spec.get("clock") is not None:
            try:
                clock = msgspec.convert(spec["clock"], ClockSpec)
            except msgspec.ValidationError as exc:
                raise SpecError(f"{where}: clock: {exc}") from None
        context = NodeContext(
            prefix=spec.get("prefix", "lfd"),
            zenoh=zenoh_section,
            output_dir=Path(spec.get("output_dir", ".")),
            system_name=spec.get("system_name", ""),
            config_path=Path(spec["config_path"]) if spec.get("config_path") else None,
            log_level=spec.get("log_level", "INFO"),
            heartbeat_hz=spec.get("heartbeat_hz", 1.0),
            clock=clock,
        )
        return cls(spec["name"], params, context)
    except SpecError:
        raise
    except (ValueError, TypeError) as exc:
        text = str(exc)
        raise SpecError(text if text.startswith(where) else f"{where}: {text}") from None


def main(argv: list[str] | None = None) -> int:
    """Run the node described by ``--spec``; return the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m runtime.bus.node_main", description="Run one node from a spec file."
    )
    parser.add_argument("--spec", required=True, type=Path, help="the node's spec JSON file")
    args = parser.parse_args(argv)
    faulthandler.enable()  # a crash in native code (PyBullet, Ruckig, Zenoh) leaves its stack
    early: list[int] = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, _frame: early.append(signum))
    try:
        from runtime.bus.node import configure_logging

        spec = load_spec(args.spec)
        configure_logging(spec["name"], spec.get("log_level", "INFO"))
        node = build_node(spec, str(args.spec))
    except SpecError as exc:
        logging.basicConfig(format="%(asctime)s node_main %(levelname)s %(message)s")
        logging.getLogger("node_main").error("%s", exc)
        return EXIT_BAD_SPEC
    # The provisional handlers stay until Node.main() installs its own (no gap for a signal).
    if early:
        node.request_stop(signal.Signals(early[0]).name)
    try:
        return node.main()
    except Exception:  # main() already catches; this is the last line of defence
        node.log.exception("unhandled error")
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
