"""Typed tables: node parameters and launch-file sections declared once as msgspec Structs.

A table is a frozen ``msgspec.Struct`` with ``forbid_unknown_fields=True``; its constraints are
in the field types, where msgspec checks them::

    class Params(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
        rate_hz: Annotated[float, Meta(ge=1, le=5000, description="loop rate (Hz)")] = 100.0
        mode: Literal["fifo", "latest"] = "fifo"            # choices, in this order
        arms: list[Literal["right", "left"]] = ["right"]    # choices of every item
        offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # exactly three numbers
        model: Annotated[str, Meta(extra={"path": "file"})] = ""

- ``Meta(ge=..., gt=..., le=..., lt=...)``: bounds of a number (or of each item of a list);
  ``Meta(min_length=1)`` on a ``str``: not empty;
- ``Meta(description=...)``: the one line of ``lfd`` listings (:func:`describe`);
- ``Meta(extra={"path": "file"|"dir"|"output"})`` (``output``: a folder the node writes,
  relative to the system's output folder) and ``Meta(extra={"planner": True})``: checked by
  :mod:`runtime.launch.config`, which knows the launch file's folder and the planners;
  ``Meta(extra={"expected": "an endpoint like ..."})``: what an error says was expected;
- ``pathlib.Path`` fields take a non-empty string; ``Any`` takes any TOML/JSON value;
- ``__post_init__`` may raise ``ValueError`` for checks across fields; a message that starts
  with a field's name (``"keys[0]: ..."``) is reported at that key (``WHERE.keys[0]: ...``).

:func:`convert` runs ``msgspec.convert`` (strict: no string to number, no float to integer; an
integer is a valid float) after refusing NaN and infinity anywhere, and rewords msgspec's error
for people: ``WHERE.KEY[i]: expected ..., got ...`` with the value as it was written, in the
:class:`Wording` of the caller. :func:`convert_each` reports every bad key, not only the first.
"""

from __future__ import annotations

import difflib
import functools
import math
import operator
import re
import sys
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, get_args, get_origin

import msgspec

__all__ = [
    "TableError",
    "Wording",
    "convert",
    "convert_each",
    "describe",
    "field_meta",
    "field_names",
    "is_table",
    "show_value",
    "suggest",
    "to_builtins",
]

T = TypeVar("T")

_ERROR_RE = re.compile(r"^(?P<reason>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_SEGMENT_RE = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_BOUND_RE = re.compile(r"^Expected `\w+` (?P<op>[<>]=?) \S+$")
_LENGTH_RE = re.compile(r"^Expected `array` of length (\d+), got (\d+)$")
_FIELD_RE = re.compile(r"^Object (?P<what>contains unknown|missing required) field `(?P<name>.+)`$")
_BOUND_KEYS = {">=": "ge", ">": "gt", "<=": "le", "<": "lt"}
_PHRASES: dict[Any, str] = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    Path: "a path string",
    list: "an array",
    tuple: "an array",
    dict: "a table",
    type(None): "nothing (null)",
    Any: "a number, string, array or table",
}


class TableError(ValueError):
    """A table is invalid; ``field`` is the top-level key the message is about (or None)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def show_value(value: Any) -> str:
    """A value in an error message: strings quoted, booleans as in TOML, tables not spelled."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a table"
    return repr(value) if isinstance(value, str) else f"{value!r} ({type(value).__name__})"


@dataclass(frozen=True)
class Wording:
    """How :func:`convert` words its errors.

    Attributes
    ----------
    show : callable
        A value as shown after ``got``.
    bounds_in_type : bool
        False: ``expected a number, got 'x'`` and ``expected a value >= 1, got 0.5``; True:
        ``expected a number >= 1, got "x"`` for both.
    choices : callable
        The allowed values of a ``Literal`` as shown after ``one of``.
    suggest : bool
        Add ``(did you mean 'x'?)`` after a misspelt choice.
    phrases : mapping
        Replacements of the type phrases (``dict: "a dict"``).
    """

    show: Callable[[Any], str] = show_value
    bounds_in_type: bool = False
    choices: Callable[[Sequence[Any]], str] = lambda values: str(list(values))
    suggest: bool = False
    phrases: Mapping[Any, str] = field(default_factory=dict)


PLAIN = Wording()


def is_table(cls: Any) -> bool:
    """True if ``cls`` is a ``msgspec.Struct`` type."""
    return isinstance(cls, type) and issubclass(cls, msgspec.Struct)


def field_names(cls: type) -> tuple[str, ...]:
    """The keys of the table ``cls``, in declaration order."""
    return cls.__struct_fields__


def convert(raw: Any, cls: type[T], where: str, wording: Wording = PLAIN) -> T:
    """``raw`` (a TOML table or JSON object) validated into an instance of ``cls``.

    Raises
    ------
    TableError
        ``"{where}.{key}: expected ..., got ..."`` for the first bad value (``field`` is its
        top-level key), or ``"{where}: {message}"`` when ``__post_init__`` refused the table.
    """
    _check_finite(raw, where, "")
    try:
        return msgspec.convert(raw, cls, strict=True, dec_hook=_dec_hook)
    except msgspec.ValidationError as exc:
        raise _reword(str(exc), raw, cls, where, wording) from None


def convert_each(
    raw: Mapping[str, Any], cls: type[T], where: str, wording: Wording = PLAIN
) -> tuple[T | None, dict[str, Any], list[str]]:
    """Like :func:`convert`, but find every bad key: drop each one reported and try again.

    Returns
    -------
    table : cls instance or None
        None if any key was bad.
    good : dict
        The keys of ``raw`` that passed.
    errors : list of str
        One message per bad key (and the cross-field message, if any).
    """
    good = dict(raw)
    errors: list[str] = []
    while True:
        try:
            table = convert(good, cls, where, wording)
        except TableError as exc:
            errors.append(str(exc))
            if exc.field is None or exc.field not in good:
                return None, good, errors
            del good[exc.field]
            continue
        return (None if errors else table), good, errors


def to_builtins(table: Any) -> dict[str, Any]:
    """The table as JSON-able data (tuples become lists, paths strings)."""
    return msgspec.json.decode(msgspec.json.encode(table, enc_hook=str))


def field_meta(cls: type, name: str) -> dict[str, Any]:
    """What the type of field ``name`` declares: ``min``, ``max``, ``choices``, ``help`` and the
    ``extra`` keys (``path``, ``planner``), of the value or of its items."""
    out: dict[str, Any] = {}
    for tp, metas in _layers(_hints(cls)[name]):
        if get_origin(tp) is Literal:
            out.setdefault("choices", list(get_args(tp)))
        for meta in metas:
            low = meta.ge if meta.ge is not None else meta.gt
            high = meta.le if meta.le is not None else meta.lt
            for key, value in (("min", low), ("max", high), ("help", meta.description)):
                if value is not None:
                    out.setdefault(key, value)
            for key, value in (meta.extra or {}).items():
                out.setdefault(key, value)
    return out


def describe(cls: type) -> list[dict[str, Any]]:
    """One row per field: ``name``, ``type``, ``default`` and what :func:`field_meta` finds."""
    hints = _hints(cls)
    rows = []
    for f in msgspec.structs.fields(cls):
        default = f.default_factory() if f.default_factory is not msgspec.NODEFAULT else f.default
        row: dict[str, Any] = {
            "name": f.name,
            "type": _type_name(_unannotated(hints[f.name])),
            "default": None if default is msgspec.NODEFAULT else to_builtins([default])[0],
        }
        row.update(field_meta(cls, f.name))
        rows.append(row)
    return rows


def suggest(name: Any, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``known``, or an empty string."""
    if not isinstance(name, str):
        return ""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


# -- rewording msgspec's errors --------------------------------------------------------------
def _reword(message: str, raw: Any, cls: type, where: str, wording: Wording) -> TableError:
    match = _ERROR_RE.match(message)
    assert match is not None  # the pattern matches every string
    reason, path = match.group("reason"), match.group("path")
    segments = _SEGMENT_RE.findall(path or "")
    top = segments[0][0] if segments and segments[0][0] else None
    field_match = _FIELD_RE.match(reason)
    if path is None and field_match is None and not reason.startswith("Expected `"):
        return _post_init_error(reason, cls, where)
    value, tp, at = _locate(raw, cls, segments)
    key = f"{where}{at}"
    if field_match is not None:
        name = field_match.group("name")
        missing = "missing" in field_match.group("what")
        problem = "missing (no default)" if missing else "unknown key"
        return TableError(f"{key}.{name}: {problem}", top or name)
    return TableError(f"{key}: {_expected(reason, value, tp, wording)}", top)


def _post_init_error(reason: str, cls: type, where: str) -> TableError:
    """``__post_init__`` refused the table; ``"KEY: ..."`` or ``"KEY[i]: ..."`` names a field."""
    match = re.match(r"([A-Za-z_]\w*)[:\[]", reason)
    if match and match.group(1) in field_names(cls):
        return TableError(f"{where}.{reason}", match.group(1))
    return TableError(f"{where}: {reason}")


def _locate(raw: Any, cls: type, segments: list[tuple[str, str]]) -> tuple[Any, Any, str]:
    """The value, its declared type and its key path at msgspec's error path."""
    value, tp, at = raw, cls, ""
    for name, index in segments:
        tp = _container(tp)
        if name:
            tp = _hints(tp).get(name, Any) if is_table(tp) else Any
            value = value.get(name) if isinstance(value, Mapping) else None
            at += f".{name}"
            continue
        args = get_args(tp)
        if index == "...":  # a dict value: msgspec does not say which key
            item = args[1] if len(args) == 2 else Any
            name = next((k for k, v in value.items() if not _valid(v, item)), "?")
            value, tp, at = value.get(name), item, f"{at}.{name}"
            continue
        i = int(index)
        fixed = get_origin(tp) is tuple and not (len(args) == 2 and args[1] is Ellipsis)
        tp = (args[i] if fixed else args[0]) if args else Any
        value = value[i] if isinstance(value, list | tuple) and i < len(value) else None
        at += f"[{i}]"
    return value, tp, at


def _expected(reason: str, value: Any, tp: Any, wording: Wording) -> str:
    base, metas = _unwrap(_arm(tp))
    length = _LENGTH_RE.match(reason)
    if length and get_origin(base) is tuple:
        return f"expected an array of {length.group(1)} items, got {length.group(2)}"
    bound = _BOUND_RE.match(reason)
    if bound and not wording.bounds_in_type:
        limit = _bound(metas, _BOUND_KEYS[bound.group("op")])
        return f"expected a value {bound.group('op')} {limit}, got {value!r}"
    hint = ""
    if wording.suggest and get_origin(base) is Literal:
        hint = suggest(value, [str(c) for c in get_args(base)])
    bounds = _bounds_text(metas) if wording.bounds_in_type else ""
    phrase = _phrase(*_unwrap(tp), wording)
    return f"expected {phrase}{bounds}, got {wording.show(value)}{hint}"


def _phrase(tp: Any, metas: list[msgspec.Meta], wording: Wording) -> str:
    declared = next((m.extra["expected"] for m in metas if "expected" in (m.extra or {})), None)
    if declared is not None:
        return declared
    origin = get_origin(tp) or tp
    if origin is Literal:
        return f"one of {wording.choices(get_args(tp))}"
    if origin in (typing.Union, types.UnionType):
        arms = [_unwrap(a) for a in get_args(tp) if a is not type(None)]
        return " or ".join(_phrase(a, m, wording) for a, m in arms)
    if is_table(origin):
        return wording.phrases.get(dict, _PHRASES[dict])
    if origin is str and any(m.min_length for m in metas):
        return "a non-empty string"
    return wording.phrases.get(origin, _PHRASES.get(origin, f"a {_type_name(tp)}"))


def _bounds_text(metas: list[msgspec.Meta]) -> str:
    parts = [
        f" {op} {_bound(metas, key)}"
        for op, key in _BOUND_KEYS.items()
        if _bound(metas, key) is not None
    ]
    return " and".join(parts)


def _bound(metas: list[msgspec.Meta], key: str) -> Any:
    return next((getattr(m, key) for m in metas if getattr(m, key) is not None), None)


def _valid(value: Any, tp: Any) -> bool:
    try:
        msgspec.convert(value, tp, strict=True, dec_hook=_dec_hook)
    except msgspec.ValidationError:
        return False
    return True


def _check_finite(value: Any, where: str, at: str) -> None:
    """NaN and infinity are refused everywhere, as the protocol refuses them."""
    if isinstance(value, float) and not math.isfinite(value):
        top = _SEGMENT_RE.match(at)
        raise TableError(
            f"{where}{at}: expected a finite number, got {value!r}", top and top.group(1)
        )
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(v, where, f"{at}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, where, f"{at}[{i}]")


def _dec_hook(tp: type, obj: Any) -> Any:
    if tp is Path and isinstance(obj, str | Path) and str(obj):
        return Path(obj)
    raise ValueError(f"expected {_PHRASES.get(tp, tp.__name__)}")


# -- reading the declared types --------------------------------------------------------------
def _hints(cls: type) -> dict[str, Any]:
    module = sys.modules.get(cls.__module__)
    return typing.get_type_hints(
        cls, globalns=vars(module) if module else None, include_extras=True
    )


def _unwrap(tp: Any) -> tuple[Any, list[msgspec.Meta]]:
    """``Annotated[T, Meta...]`` -> (T, [Meta, ...]), nested Annotated included."""
    metas: list[msgspec.Meta] = []
    while get_origin(tp) is Annotated:
        tp, *extras = get_args(tp)
        metas += [m for m in extras if isinstance(m, msgspec.Meta)]
    return tp, metas


def _unannotated(tp: Any) -> Any:
    tp, _ = _unwrap(tp)
    args = get_args(tp)
    if not args or get_origin(tp) is Literal:
        return tp
    origin = get_origin(tp)
    stripped = tuple(a if a is Ellipsis else _unannotated(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(operator.or_, stripped)
    return origin[stripped]


def _arm(tp: Any) -> Any:
    """The first arm of a union that is not None (``tp`` itself if not a union)."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        return next((a for a in get_args(tp) if a is not type(None)), tp)
    return tp


def _container(tp: Any) -> Any:
    """The type to descend into: Annotated removed, the non-None arm of an optional."""
    tp, _ = _unwrap(tp)
    arm = _arm(tp)
    return tp if arm is tp else _container(arm)


def _layers(tp: Any) -> list[tuple[Any, list[msgspec.Meta]]]:
    """The type and its items (of a list, tuple or optional), each with its Metas."""
    base, metas = _unwrap(tp)
    out = [(base, metas)]
    origin = get_origin(base)
    if origin in (list, tuple, typing.Union, types.UnionType):
        for arg in get_args(base):
            if arg is not Ellipsis and arg is not type(None):
                out += _layers(arg)
    return out


def _type_name(tp: Any) -> str:
    if isinstance(tp, type) and get_origin(tp) is None:
        return tp.__name__
    return str(tp).replace("typing.", "").replace("pathlib.", "")
