"""The launch-file schema: a TOML file validated as a whole before any process starts.

A launch file names the nodes of one system, their parameters, the Zenoh section and what the
launcher does when a node fails::

    [system]
    name = "teleop"           # default: the file name without ".toml"
    prefix = "lfd"            # key-expression prefix, so two systems can share one network
    output = "out/teleop"     # output folder, relative to the CURRENT directory
                              # (default: "out/<name>")
    log_level = "INFO"        # DEBUG, INFO, WARNING, ERROR or CRITICAL

    [zenoh]                   # see runtime.bus.zenoh_config (default: loopback peer, no multicast)
    mode = "peer"
    listen = ["tcp/127.0.0.1:0"]
    allow_remote = false      # true: allow non-loopback listen / multicast (docs/security.md)

    [launch]
    start_timeout_s = 10.0    # every node must be alive (liveliness token) within this time
    stop_timeout_s = 5.0      # SIGINT, wait this long, then SIGTERM, then SIGKILL
    on_failure = "stop"       # or "restart"
    max_restarts = 3          # per node, with on_failure = "restart"
    restart_delay_s = 0.5     # pause before a restart
    sequential_start = false  # true: wait for each node to be alive before starting the next
    realtime_cpus = []        # pin the real-time nodes (kinds with a fixed-rate loop) to these
                              # cores, e.g. [1]; [] = no pinning (os.sched_setaffinity)
    hang_timeout_s = 10.0     # a running node without a heartbeat this long is hung: killed,
                              # then on_failure (0 = not watched; else at least 2 s)

    [clock]                   # the clock of the whole launch (runtime.control.simclock)
    mode = "real"             # or "sim": simulated time in lock-step with the slave
    realtime_factor = 0.0     # sim: 0 = as fast as possible, 1 = real time, r = r times

    [nodes.slave]             # one table per node, named by the table; start order = file order
    kind = "slave"            # a node kind of the entry-point group lfd.nodes, or "module:Class"
    rate_hz = 1000            # the kind's parameters, flat in the table

Every section but ``[nodes]`` is optional. Node names are one key-expression chunk
(``[A-Za-z0-9][A-Za-z0-9_-]*``, see :func:`runtime.bus.keys.check_node_name`). Parameters whose
field is marked ``path = "file"|"dir"`` must name an existing file or folder (each item of a
list of paths); a relative
path is resolved against the folder of the launch file (not the current directory) and the
node receives the absolute path. Parameters marked
``planner = True`` must name a registered planner (``lfd planners``).

Overrides (``lfd launch x.toml --set slave.rate_hz=500``): ``KEY=VALUE`` where ``KEY`` is a
TOML dotted key: ``system.*``, ``zenoh.*``, ``launch.*``, ``clock.*``, or ``NODE.PARAM`` (short for
``nodes.NODE.PARAM``), and ``VALUE`` is parsed as a TOML value (``500``, ``true``,
``["tcp/127.0.0.1:7447"]``), falling back to a plain string (``--set planner.name=nearest``).
An override cannot create a node.

Checked before any process starts, too: the file is a regular UTF-8 file of at most
:data:`MAX_LAUNCH_BYTES`; ``system.output`` and parameters marked ``path = "output"`` (a
recorder's ``out_dir``) must be writable folders (or creatable); fixed ports of
``zenoh.listen`` must be free (:func:`runtime.bus.zenoh_config.port_in_use`).

Errors: :func:`load_config` collects every problem it finds (unknown key with the closest
match, wrong type, out-of-range value, unknown node kind or planner, missing file, TOML syntax
with line and column, duplicated node name) and raises one :class:`ConfigError` listing them,
each line as ``FILE: KEY: what was expected, got what``.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec
from msgspec import Meta

from runtime.bus import tables
from runtime.bus.keys import MAX_NODE_NAME, KeyExprError, check_node_name, check_prefix
from runtime.bus.tables import Wording
from runtime.bus.zenoh_config import ZENOH_WORDING, ZenohSection, port_in_use
from runtime.control.simclock import ClockSection, ClockSpec, rate_divisor
from runtime.launch.paths import output_dir_problem

SECTIONS = ("system", "zenoh", "launch", "clock", "nodes")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
FAILURE_POLICIES = ("stop", "restart")
_NODE_RESERVED = ("kind",)
MAX_LAUNCH_BYTES = 1 * 2**20
"""Largest launch file :func:`load_config` reads."""
T = TypeVar("T")
_TOML_POS_RE = re.compile(r"\s*\(at line (\d+), column (\d+)\)$")
_NODE_HEADER_RE = re.compile(
    r'^\s*\[\s*nodes\s*\.\s*("(?:[^"\\]|\\.)*"|\'[^\']*\'|[A-Za-z0-9_-]+)\s*\]'
)


class ConfigError(ValueError):
    """A launch file is invalid; ``errors`` lists every problem, one line each.

    Each line reads ``FILE: KEY: what was expected, got what``.
    """

    def __init__(self, errors: Sequence[str]) -> None:
        self.errors = list(errors)
        super().__init__("\n".join(self.errors))


class SystemSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """``[system]``: the name, key prefix, output folder and log level of one launch.

    Parameters
    ----------
    name : str
        Name of the system (default: the launch file's stem).
    prefix : str
        Key-expression prefix of every key (``{prefix}/alive/{node}``, ...).
    output : Path
        Absolute output folder (given relative to the current directory; default
        ``out/<name>``).
    log_level : str
        Python logging level name passed to every node.
    """

    name: Annotated[str, Meta(min_length=1)] = ""
    prefix: str = "lfd"
    output: Path = Path("out")
    log_level: Literal[LOG_LEVELS] = "INFO"


class LaunchSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """``[launch]``: start, stop and failure policy of the launcher (times in seconds)."""

    start_timeout_s: Annotated[float, Meta(gt=0)] = 10.0
    stop_timeout_s: Annotated[float, Meta(gt=0)] = 5.0
    on_failure: Literal[FAILURE_POLICIES] = "stop"
    max_restarts: Annotated[int, Meta(ge=0)] = 3
    restart_delay_s: Annotated[float, Meta(ge=0)] = 0.5
    sequential_start: bool = False
    realtime_cpus: tuple[Annotated[int, Meta(ge=0, le=4095)], ...] = ()
    hang_timeout_s: Annotated[float, Meta(ge=0)] = 10.0
    """A running node without a heartbeat for longer than this is hung: killed and handled by
    ``on_failure`` (0: not watched). Nodes beat at 1 Hz."""

    def __post_init__(self) -> None:
        if 0 < self.hang_timeout_s < 2.0:
            raise ValueError(
                f"hang_timeout_s: expected 0 (not watched) or at least 2 s (nodes beat at "
                f"1 Hz), got {self.hang_timeout_s:g}"
            )


@dataclass(frozen=True)
class NodeConfig:
    """One ``[nodes.NAME]`` table, validated.

    Parameters
    ----------
    name : str
        The node's name (its table name), unique in the launch file.
    kind : str
        The node kind as written in the file (an ``lfd.nodes`` name or ``module:Class``).
    params : object
        The node kind's validated ``Params`` dataclass instance (paths made absolute).
    """

    name: str
    kind: str
    params: Any
    clock_role: str = "none"

    def params_dict(self) -> dict[str, Any]:
        """Every parameter (defaults included) as JSON-able data, for the node's spec."""
        from runtime.bus.node import params_as_dict

        return params_as_dict(self.params)


@dataclass(frozen=True)
class LaunchConfig:
    """A whole validated launch file.

    Parameters
    ----------
    path : Path
        The launch file (absolute).
    system, zenoh, launch : sections
        The validated sections.
    nodes : tuple of NodeConfig
        The nodes in start order (file order).
    overrides : tuple of str
        The ``--set`` overrides that were applied.
    """

    path: Path
    system: SystemSection
    zenoh: ZenohSection
    launch: LaunchSection
    nodes: tuple[NodeConfig, ...]
    overrides: tuple[str, ...] = ()
    clock: ClockSection = field(default_factory=ClockSection)

    @property
    def sim(self) -> bool:
        """Whether the launch runs in simulated time."""
        return self.clock.mode == "sim"

    def clock_spec(self) -> ClockSpec | None:
        """What every node of a sim-clock launch receives (None with the real clock)."""
        if not self.sim:
            return None
        owner = _clock_owner(self.clock, self.nodes)
        assert owner is not None  # validated
        takers = [n.name for n in self.nodes if n.clock_role != "none" and n.name != owner]
        return ClockSpec(
            step_ns=self.clock.step_ns,
            exchange_ticks=self.clock.exchange_ticks,
            realtime_factor=self.clock.realtime_factor,
            guard_s=self.clock.guard_s,
            owner=owner,
            participants=tuple(sorted({*takers, *self.clock.clients})),
        )

    def node(self, name: str) -> NodeConfig:
        """The node called ``name`` (``KeyError`` if there is none)."""
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as JSON-able data (written next to the logs)."""
        return {
            "path": str(self.path),
            "overrides": list(self.overrides),
            "system": tables.to_builtins(self.system),
            "zenoh": self.zenoh.to_dict(),
            "launch": tables.to_builtins(self.launch),
            "clock": tables.to_builtins(self.clock),
            "nodes": {n.name: {"kind": n.kind, **n.params_dict()} for n in self.nodes},
        }


# -- loading --------------------------------------------------------------------------------
def load_config(path: str | Path, overrides: Iterable[str] = ()) -> LaunchConfig:
    """Read, override and validate a launch file.

    Parameters
    ----------
    path : str or Path
        The TOML launch file.
    overrides : iterable of str
        ``KEY=VALUE`` overrides (see the module docstring).

    Raises
    ------
    ConfigError
        Listing every problem found (nothing is started by the caller then).
    """
    path = Path(path)
    data = parse_toml(read_launch_text(path), str(path))
    return validate(data, path, list(overrides))


def read_launch_text(path: Path) -> str:
    """The text of a launch file: a regular file of at most :data:`MAX_LAUNCH_BYTES` bytes
    of UTF-8 (``/dev/zero``, a folder or a 1 GB file is refused without reading it whole)."""
    where = str(path)
    try:
        if not path.is_file():
            problem = "no such file" if not path.exists() else "not a regular file"
            raise ConfigError([f"{where}: cannot read the launch file: {problem}"])
        with path.open("rb") as fh:
            raw = fh.read(MAX_LAUNCH_BYTES + 1)
        if len(raw) > MAX_LAUNCH_BYTES:
            raise ConfigError(
                [f"{where}: larger than a launch file may be ({MAX_LAUNCH_BYTES} bytes)"]
            )
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"{where}: cannot read the launch file: {exc}"]) from None
    if "\x00" in text:
        raise ConfigError([f"{where}: cannot read the launch file: not text (NUL bytes)"])
    return text


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """Parse TOML text; syntax errors and duplicated node tables become a :class:`ConfigError`."""
    duplicates = _duplicate_node_tables(text, where)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        if duplicates and ("Cannot declare" in message or "Cannot overwrite" in message):
            raise ConfigError(duplicates) from None
        raise ConfigError([*duplicates, _format_toml_error(message, text, where)]) from None


def _format_toml_error(message: str, text: str, where: str) -> str:
    match = _TOML_POS_RE.search(message)
    if not match:
        return f"{where}: TOML syntax error: {message}"
    line, column = int(match.group(1)), int(match.group(2))
    reason = message[: match.start()]
    lines = text.splitlines()
    source = lines[line - 1] if 0 < line <= len(lines) else ""
    caret = " " * max(column - 1, 0) + "^"
    return f"{where}:{line}:{column}: TOML syntax error: {reason}\n    {source}\n    {caret}"


def _duplicate_node_tables(text: str, where: str) -> list[str]:
    """``[nodes.X]`` headers that appear twice (TOML refuses them; we say which node)."""
    first_line: dict[str, int] = {}
    errors = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        match = _NODE_HEADER_RE.match(line)
        if not match:
            continue
        raw = match.group(1)
        name = raw[1:-1] if raw[0] in "\"'" else raw
        if name in first_line:
            errors.append(
                f"{where}:{lineno}: nodes.{name}: duplicated node name (already defined at line "
                f"{first_line[name]}); every node needs its own name"
            )
        else:
            first_line[name] = lineno
    return errors


def validate(
    data: Mapping[str, Any], path: str | Path, overrides: Sequence[str] = ()
) -> LaunchConfig:
    """Validate parsed launch-file ``data`` (after applying ``overrides``).

    ``path`` names the file in messages and anchors relative paths of node parameters.

    Raises
    ------
    ConfigError
        Listing every problem found.
    """
    path = Path(path)
    where = str(path)
    errors: list[str] = []
    data = _copy_tables(data)
    applied = _apply_overrides(data, overrides, where, errors)
    check = _Checker(where, errors)

    check.unknown_keys(data, SECTIONS, "")
    system = _system_section(data.get("system", {}), path, check)
    zenoh = _zenoh_section(data.get("zenoh", {}), check)
    launch = _launch_section(data.get("launch", {}), check)
    clock = _clock_section(data.get("clock", {}), check)
    nodes = _node_sections(
        data.get("nodes"), path, check, system.output if system is not None else None
    )
    if clock is not None and launch is not None and not errors:
        _check_clock(clock, launch, nodes, check)
    if zenoh is not None and not errors:
        _probe_ports(zenoh, check)
    if errors:
        raise ConfigError(_annotate(errors, applied))
    assert system is not None and zenoh is not None and launch is not None and clock is not None
    return LaunchConfig(
        path=path.resolve(),
        system=system,
        zenoh=zenoh,
        launch=launch,
        nodes=tuple(nodes),
        overrides=tuple(overrides),
        clock=clock,
    )


# -- overrides ------------------------------------------------------------------------------
def format_override(key: str, value: Any) -> str:
    """``KEY=VALUE`` with ``value`` written as TOML (the inverse of :func:`parse_override`):
    strings quoted and escaped, so that a path with ``"``, ``\\`` or ``=`` stays one string.

    Raises
    ------
    TypeError
        If ``value`` is not a str, bool, int, float, Path or a list of them.
    """
    return f"{key}={_toml_value(value)}"


def _toml_value(value: Any) -> str:
    if isinstance(value, Path):
        value = str(value)
    if isinstance(value, str):  # JSON's escapes are TOML basic-string escapes (BMP, no \/)
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__} {value!r}")


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``KEY=VALUE`` into the key path and the value (TOML value, else a string).

    Raises
    ------
    ValueError
        If there is no ``=`` or the key is not a TOML dotted key.
    """
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise ValueError("expected KEY=VALUE, e.g. slave.rate_hz=500")
    try:
        parsed = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        raise ValueError(f"{key!r} is not a dotted key like node.param") from None
    keys = []
    node: Any = parsed
    while isinstance(node, dict):
        (name, node), *_ = node.items()
        keys.append(name)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return keys, value


def _apply_overrides(
    data: dict[str, Any], overrides: Sequence[str], where: str, errors: list[str]
) -> dict[str, str]:
    """Apply each override in place; returns {dotted key: override text} of those applied."""
    applied: dict[str, str] = {}
    for text in overrides:
        try:
            keys, value = parse_override(text)
        except ValueError as exc:
            errors.append(f"{where}: --set {text!r}: {exc}")
            continue
        if keys[0] not in SECTIONS:
            keys = ["nodes", *keys]
        if keys[0] == "nodes":
            problem = _check_node_override(data.get("nodes"), keys)
            if problem:
                errors.append(f"{where}: --set {text!r}: {problem}")
                continue
        problem = _set_path(data, keys, value)
        if problem:
            errors.append(f"{where}: --set {text!r}: {problem}")
            continue
        applied[".".join(keys)] = text
    return applied


def _check_node_override(nodes: Any, keys: list[str]) -> str | None:
    if len(keys) < 3:
        return "expected NODE.PARAM=VALUE (or system.*, zenoh.*, launch.*, clock.*)"
    names = list(nodes) if isinstance(nodes, dict) else []
    if keys[1] not in names:
        return f"no node {keys[1]!r} in the launch file{_suggest(keys[1], names)}" + (
            f"; nodes: {', '.join(names)}" if names else ""
        )
    return None


def _set_path(data: dict[str, Any], keys: list[str], value: Any) -> str | None:
    table = data
    for i, key in enumerate(keys[:-1]):
        child = table.setdefault(key, {})
        if not isinstance(child, dict):
            return f"{'.'.join(keys[: i + 1])} is not a table"
        table = child
    table[keys[-1]] = value
    return None


def _annotate(errors: list[str], applied: dict[str, str]) -> list[str]:
    out = []
    for error in errors:
        for dotted, text in applied.items():
            if f" {dotted}:" in error or f" {dotted}[" in error:
                error = f"{error} (from --set {text})"
                break
        out.append(error)
    return out


# -- sections -------------------------------------------------------------------------------
class _Checker:
    """Collects errors as ``FILE: KEY: message`` and checks simple typed values."""

    def __init__(self, where: str, errors: list[str]) -> None:
        self.where = where
        self.errors = errors

    def error(self, key: str, message: str) -> None:
        self.errors.append(f"{self.where}: {key}: {message}" if key else f"{self.where}: {message}")

    def table(self, value: Any, key: str) -> dict[str, Any] | None:
        if isinstance(value, dict):
            return value
        self.error(key, f"expected a table, got {_show(value)}")
        return None

    def unknown_keys(self, table: Mapping[str, Any], known: Sequence[str], key: str) -> None:
        for name in table:
            if name not in known:
                full = f"{key}.{name}" if key else name
                self.error(full, f"unknown key{_suggest(name, known)}; allowed: {', '.join(known)}")

    def convert(
        self, table: Mapping[str, Any], cls: type[T], key: str, wording: Wording
    ) -> T | None:
        """``table`` validated into ``cls``, every bad key reported (None if any)."""
        converted, _, errors = tables.convert_each(table, cls, f"{self.where}: {key}", wording)
        self.errors += errors
        return converted


def _expect_prefix(value: Any) -> str:
    try:
        return check_prefix(value)
    except KeyExprError as exc:
        raise ValueError(f"expected a key prefix like 'lfd' or 'lab/teleop': {exc}") from None


def _system_section(raw: Any, path: Path, check: _Checker) -> SystemSection | None:
    table = check.table(raw, "system")
    if table is None:
        return None
    fields = tables.field_names(SystemSection)
    check.unknown_keys(table, fields, "system")
    n_errors = len(check.errors)
    known = {k: v for k, v in table.items() if k in fields}
    if "prefix" in known:
        try:
            _expect_prefix(known["prefix"])
        except ValueError as exc:
            check.error("system.prefix", str(exc))
            del known["prefix"]
    section = check.convert(known, SystemSection, "system", SECTION_WORDING)
    if section is None or len(check.errors) > n_errors:
        return None
    name = section.name or path.stem
    output = (section.output if "output" in known else Path("out") / name).expanduser().resolve()
    problem = output_dir_problem(output)
    if problem is not None:
        check.error("system.output", f"expected a folder to write into: {problem}")
        return None
    return msgspec.structs.replace(section, name=name, output=output)


def _plain_section(raw: Any, cls: type[T], name: str, check: _Checker) -> T | None:
    """A section that is one Struct of its own keys (``[launch]``, ``[clock]``)."""
    table = check.table(raw, name)
    if table is None:
        return None
    fields = tables.field_names(cls)
    check.unknown_keys(table, fields, name)
    known = {k: v for k, v in table.items() if k in fields}
    return check.convert(known, cls, name, SECTION_WORDING)


def _launch_section(raw: Any, check: _Checker) -> LaunchSection | None:
    return _plain_section(raw, LaunchSection, "launch", check)


def _clock_section(raw: Any, check: _Checker) -> ClockSection | None:
    return _plain_section(raw, ClockSection, "clock", check)


def _clock_owner(clock: ClockSection, nodes: Sequence[NodeConfig]) -> str | None:
    if clock.owner:
        return clock.owner if any(n.name == clock.owner for n in nodes) else None
    owners = [n.name for n in nodes if n.clock_role == "owner"]
    return owners[0] if len(owners) == 1 else None


def _check_clock(
    clock: ClockSection, launch: LaunchSection, nodes: Sequence[NodeConfig], check: _Checker
) -> None:
    """A sim-clock launch: one owner, loop rates on the step, no restarts."""
    if clock.mode != "sim":
        return
    if _clock_owner(clock, nodes) is None:
        owners = [n.name for n in nodes if n.clock_role == "owner"]
        if clock.owner:
            found = f"no node is called {clock.owner!r}"
        elif owners:
            found = f"{len(owners)} nodes could ({', '.join(owners)}): name one in clock.owner"
        else:
            found = "no node of the launch owns clocks (a slave)"
        check.error("clock.owner", f'mode = "sim" needs one node that owns the clock: {found}')
    if launch.on_failure == "restart":
        check.error(
            "launch.on_failure",
            '"restart" cannot rejoin a sim-clock run (clock.mode = "sim"): use "stop"',
        )
    for node in nodes:
        rate = getattr(node.params, "rate_hz", None)
        if node.clock_role == "none" or not isinstance(rate, int | float):
            continue
        if rate_divisor(float(rate), clock.step_ns) is None:
            check.error(
                f"nodes.{node.name}.rate_hz",
                f"{rate:g} Hz is not a whole number of sim-clock steps of {clock.step_s:g} s "
                "(clock.step_s)",
            )


def _zenoh_section(raw: Any, check: _Checker) -> ZenohSection | None:
    table = check.table(raw, "zenoh")
    if table is None:
        return None
    known = tables.field_names(ZenohSection)
    check.unknown_keys(table, known, "zenoh")
    n_errors = len(check.errors)
    values = {k: v for k, v in table.items() if k in known}
    section = check.convert(values, ZenohSection, "zenoh", ZENOH_WORDING)
    if section is None or len(check.errors) > n_errors:
        return None
    try:
        section.to_zenoh_config(where=f"{check.where}: zenoh")  # what Zenoh itself refuses
    except ValueError as exc:
        check.errors.append(str(exc))
        return None
    if section.mode == "client" and not section.connect and not section.multicast_scouting:
        check.error(
            "zenoh.connect",
            'mode "client" needs the endpoint of at least one router (e.g. '
            '["tcp/127.0.0.1:7447"], see `lfd router`) or multicast_scouting = true',
        )
        return None
    return section


def _node_sections(
    raw: Any, path: Path, check: _Checker, output: Path | None = None
) -> list[NodeConfig]:
    if raw is None:
        check.error("nodes", "no [nodes.NAME] table: nothing to launch")
        return []
    table = check.table(raw, "nodes")
    if table is None:
        return []
    if not table:
        check.error("nodes", "no [nodes.NAME] table: nothing to launch")
    context = _NodeContext(path, output)
    nodes = []
    for name, node_table in table.items():
        node = _node_section(name, node_table, context, check)
        if node is not None:
            nodes.append(node)
    return nodes


class _NodeContext:
    """What validating a node needs from the whole config: kinds, planners, the base folder."""

    def __init__(self, path: Path, output: Path | None = None) -> None:
        self.base = path.resolve().parent
        self.output = output  # the system's output folder, None when [system] is invalid
        self._kinds: dict[str, type] | None = None
        self._planners: list[str] | None = None

    def kinds(self) -> dict[str, type]:
        if self._kinds is None:
            from runtime.bus.node import available_node_kinds

            self._kinds = dict(available_node_kinds())
        return self._kinds

    def planners(self) -> list[str]:
        if self._planners is None:
            try:
                from runtime.planning import available_planners

                self._planners = sorted(available_planners())
            except Exception:  # a broken plugin: fall back to the registered names
                self._planners = sorted(ep.name for ep in entry_points(group="lfd.planners"))
        return self._planners


def _node_section(name: str, raw: Any, context: _NodeContext, check: _Checker) -> NodeConfig | None:
    shown = name if len(name) <= MAX_NODE_NAME else f"{name[:20]}..."  # one readable line
    key = f"nodes.{shown}"
    n_errors = len(check.errors)
    try:
        check_node_name(name)
    except KeyExprError as exc:
        check.error(key, f"bad node name: {exc}")
    table = check.table(raw, key)
    if table is None:
        return None
    if "kind" not in table:
        check.error(f"{key}.kind", f"missing; known kinds: {', '.join(context.kinds())}")
        return None
    kind = table["kind"]
    cls = _resolve_kind(kind, f"{key}.kind", context, check)
    if cls is None:
        return None
    if "clock" in table and "clock" not in tables.field_names(cls.Params):  # type: ignore[attr-defined]
        check.error(
            f"{key}.clock",
            "the clock is one table for the whole launch: set [clock] mode (or --set "
            "clock.mode=sim), not a node's own clock",
        )
        return None
    params_raw = {k: v for k, v in table.items() if k not in _NODE_RESERVED}
    params = _node_params(cls, params_raw, key, context, check)
    if params is None or len(check.errors) > n_errors:
        return None
    role = getattr(cls, "clock_role", "none")
    return NodeConfig(name=name, kind=kind, params=params, clock_role=role)


def _resolve_kind(kind: Any, key: str, context: _NodeContext, check: _Checker) -> type | None:
    from runtime.bus.node import get_node_kind

    if not isinstance(kind, str) or not kind:
        check.error(key, f"expected a node kind name, got {_show(kind)}")
        return None
    if ":" not in kind and any(True for _ in entry_points(group="lfd.nodes", name=kind)):
        try:  # load only the kinds the config names (a node kind may import pybullet...)
            return get_node_kind(kind)
        except ValueError as exc:
            check.error(key, str(exc))
            return None
    known = list(context.kinds())
    if ":" not in kind:
        check.error(
            key,
            f"unknown node kind {kind!r}{_suggest(kind, known)}; known kinds: "
            f"{', '.join(known) or 'none'} (or 'module:Class')",
        )
        return None
    try:
        return get_node_kind(kind)
    except Exception as exc:
        check.error(key, f"cannot load node kind {kind!r}: {exc}")
        return None


def _node_params(
    cls: type, raw: dict[str, Any], key: str, context: _NodeContext, check: _Checker
) -> Any:
    """Validate one node's parameters, reporting every bad one (not only the first)."""
    from runtime.bus.node import build_params

    params_cls = cls.Params  # type: ignore[attr-defined]
    fields = tables.field_names(params_cls)
    n_errors = len(check.errors)
    check.unknown_keys(
        {k: v for k, v in raw.items() if k not in fields}, [*_NODE_RESERVED, *fields], key
    )
    values = {k: v for k, v in raw.items() if k in fields}
    _, good, errors = tables.convert_each(values, params_cls, f"{check.where}: {key}")
    check.errors += errors
    for name, value in good.items():
        meta = tables.field_meta(params_cls, name)
        good[name] = _whole_config_check(meta, value, f"{key}.{name}", context, check)
    if len(check.errors) > n_errors:
        return None
    try:
        return build_params(params_cls, good, f"{check.where}: {key}")
    except ValueError as exc:
        check.errors.append(str(exc))
        return None


def _whole_config_check(
    meta: Mapping[str, Any], value: Any, key: str, context: _NodeContext, check: _Checker
) -> Any:
    """Checks that need more than the node kind: planner names and file-system paths."""
    if meta.get("planner") and isinstance(value, str):
        known = context.planners()
        if value not in known:
            check.error(
                key,
                f"unknown planner {value!r}{_suggest(value, known)}; available planners: "
                f"{', '.join(known) or 'none'} (see `lfd planners`)",
            )
    kind = meta.get("path")
    if kind == "output":
        _check_output(value, key, context, check)
        return value
    if kind not in ("file", "dir"):
        return value
    if isinstance(value, list | tuple):  # a list of paths: each is checked and resolved
        return [_checked_path(v, kind, f"{key}[{i}]", context, check) for i, v in enumerate(value)]
    return _checked_path(value, kind, key, context, check)


def _checked_path(value: Any, kind: str, key: str, context: _NodeContext, check: _Checker) -> Any:
    """``value`` resolved against the launch file's folder, reported when it does not exist."""
    if not isinstance(value, str | Path) or not str(value):
        return value
    resolved = (context.base / Path(value).expanduser()).resolve()
    exists = resolved.is_file() if kind == "file" else resolved.is_dir()
    if not exists:
        what = "file" if kind == "file" else "folder"
        problem = "is not a " + what if resolved.exists() else "not found"
        check.error(
            key,
            f"expected an existing {what}, {resolved} {problem} (relative paths are "
            f"resolved against the launch file's folder {context.base})",
        )
    return str(resolved)


def _check_output(value: Any, key: str, context: _NodeContext, check: _Checker) -> None:
    """A folder a node will write, relative to the system's output folder: not a file, and
    creatable and writable now (found here, not by the node after it started)."""
    if context.output is None or not isinstance(value, str | Path) or not str(value):
        return
    resolved = (context.output / Path(value).expanduser()).resolve()
    problem = output_dir_problem(resolved)
    if problem is not None:
        check.error(key, f"expected a folder to write into: {problem}")


def _probe_ports(section: ZenohSection, check: _Checker) -> None:
    """Each fixed TCP/UDP port the nodes would listen on must be free now."""
    for i, endpoint in enumerate(section.listen):
        problem = port_in_use(endpoint)
        if problem is not None:
            check.error(f"zenoh.listen[{i}]", problem)


# -- helpers --------------------------------------------------------------------------------
_suggest = tables.suggest


def _show(value: Any) -> str:
    """A value as the user wrote it (strings in double quotes, like TOML)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a table"
    return repr(value)


SECTION_WORDING = Wording(show=_show, bounds_in_type=True, choices=", ".join, suggest=True)
"""``[system]`` and ``[launch]``: ``expected an integer >= 0, got "3"``."""


def _copy_tables(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _copy_tables(v) if isinstance(v, Mapping) else v for k, v in data.items()}
