"""Declared learned state of a planner: what :meth:`Planner.load` accepts from a model file.

A planner class declares ``state_spec``, one entry per learned attribute (trailing
underscore), so that a model file can only set those attributes, with those types and
consistent shapes::

    state_spec = {
        "initial_conditions_": "float[M,K]",
        "states_": "float[M,n_steps,D]",
        "n_features_": "int=K",
        "paths_": "arrays[int[*,2]]",
        "dropped_": "list[str]",
    }

Grammar of one entry:

- ``float[DIMS]``, ``int[DIMS]``, ``bool[DIMS]``: an ndarray of float64, of a signed integer
  dtype, of bools; ``DIMS`` is a comma-separated list of dimensions (``float[]`` is 0-d).
- ``arrays[ARRAY]``: a list of ndarrays, each matching ``ARRAY`` (stored one array each).
- ``float``, ``int``, ``bool``, ``str``: a JSON scalar; ``int=NAME`` also binds the dimension
  ``NAME`` to the value (``n_dims_`` is the ``D`` of the arrays).
- ``list[float]``, ``list[int]``, ``list[str]``: a JSON list of scalars.

A dimension is an integer, ``*`` (any length), a name, a product ``NAME*NAME`` /
``2*NAME``, or a sum of those (``1+K``, ``n_steps*D+M``). A name that is a parameter of the
planner (``n_steps``) is that parameter's value; any other name is bound by its first use and
must agree everywhere else, so a model whose states are 5 wide but whose initial conditions,
flattened slopes or ``n_dims_`` say 3 is refused. :func:`check_state` raises
:class:`StateSpecError` naming the attribute.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["StateSpecError", "check_state", "parse_spec"]

_ARRAY_RE = re.compile(r"^(float|int|bool)\[([^\[\]]*)\]$")
_ARRAYS_RE = re.compile(r"^arrays\[(.*)\]$")
_SCALAR_RE = re.compile(r"^(float|int|bool|str)(?:=([A-Za-z_][A-Za-z0-9_]*))?$")
_LIST_RE = re.compile(r"^list\[(float|int|str)\]$")
_TERM = r"(?:[0-9]+|[A-Za-z_][A-Za-z0-9_]*)(?:\*(?:[0-9]+|[A-Za-z_][A-Za-z0-9_]*))*"
_DIM_RE = re.compile(rf"^(\*|{_TERM}(?:\+{_TERM})*)$")
_DTYPE_KINDS = {"float": "f", "int": "i", "bool": "b"}


class StateSpecError(ValueError):
    """A learned attribute does not match the planner's declared state (or a bad spec)."""


@dataclass(frozen=True)
class Spec:
    """One parsed entry: ``kind`` is ``array``, ``arrays``, ``scalar`` or ``list``."""

    kind: str
    dtype: str
    dims: tuple[str, ...] = ()
    binds: str | None = None


def parse_spec(text: str) -> Spec:
    """Parse one entry of a ``state_spec`` (see the module docstring)."""
    text = text.replace(" ", "")
    arrays = _ARRAYS_RE.match(text)
    if arrays:
        inner = parse_spec(arrays.group(1))
        if inner.kind != "array":
            raise StateSpecError(f"state spec {text!r}: arrays[...] holds an array spec")
        return Spec("arrays", inner.dtype, inner.dims)
    array = _ARRAY_RE.match(text)
    if array:
        dims = tuple(d for d in array.group(2).split(",") if d) if array.group(2) else ()
        for dim in dims:
            if _DIM_RE.match(dim) is None:
                raise StateSpecError(f"state spec {text!r}: bad dimension {dim!r}")
        return Spec("array", array.group(1), dims)
    scalar = _SCALAR_RE.match(text)
    if scalar:
        return Spec("scalar", scalar.group(1), binds=scalar.group(2))
    listed = _LIST_RE.match(text)
    if listed:
        return Spec("list", listed.group(1))
    raise StateSpecError(f"state spec {text!r}: not one of float[...], arrays[...], int, list[...]")


def _scalar_ok(dtype: str, value: Any) -> bool:
    if dtype == "bool":
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if dtype == "int":
        return isinstance(value, int)
    if dtype == "float":
        return isinstance(value, int | float)
    return isinstance(value, str)


class _Dims:
    """The dimension names bound so far (parameters first, then first uses)."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.bound: dict[str, int] = {
            k: int(v) for k, v in params.items() if isinstance(v, int) and not isinstance(v, bool)
        }
        self.fixed = frozenset(self.bound)
        self.products: list[tuple[str, str, int]] = []  # (where, product, length)

    def bind(self, where: str, name: str, length: int) -> None:
        have = self.bound.get(name)
        if have is None:
            self.bound[name] = length
        elif have != length:
            origin = "the parameter" if name in self.fixed else "the model's"
            raise StateSpecError(f"{where}: {name} = {length}, but {origin} {name} is {have}")

    def check(self, where: str, dims: tuple[str, ...], shape: tuple[int, ...]) -> None:
        if len(dims) != len(shape):
            raise StateSpecError(
                f"{where}: expected {len(dims)} dimension(s) [{', '.join(dims)}], got shape {shape}"
            )
        for dim, length in zip(dims, shape, strict=True):
            if dim == "*":
                continue
            if dim.isdigit():
                if int(dim) != length:
                    raise StateSpecError(f"{where}: shape {shape}, expected {dim} for [{dim}]")
            elif "*" in dim or "+" in dim:
                self.products.append((where, dim, length))
            else:
                self.bind(where, dim, length)

    def check_products(self) -> None:
        for where, expression, length in self.products:
            factors = [f for term in expression.split("+") for f in term.split("*")]
            values = {f: int(f) if f.isdigit() else self.bound.get(f) for f in factors}
            unbound = [f for f, v in values.items() if v is None]
            if unbound:
                raise StateSpecError(f"{where}: dimension {expression}: {unbound} never bound")
            total = sum(
                math.prod(values[f] for f in term.split("*"))  # type: ignore[misc]
                for term in expression.split("+")
            )
            if total != length:
                shown = ", ".join(f"{f}={v}" for f, v in values.items() if not f.isdigit())
                raise StateSpecError(f"{where}: length {length}, expected {expression} ({shown})")


def _check_array(where: str, spec: Spec, value: Any, dims: _Dims) -> None:
    if not isinstance(value, np.ndarray):
        raise StateSpecError(f"{where}: expected an array, got {type(value).__name__}")
    if value.dtype.kind != _DTYPE_KINDS[spec.dtype] or (
        spec.dtype == "float" and value.dtype != np.float64
    ):
        raise StateSpecError(f"{where}: dtype {value.dtype}, expected {spec.dtype}")
    dims.check(where, spec.dims, value.shape)


def check_state(
    owner: str, spec: Mapping[str, str], state: Mapping[str, Any], params: Mapping[str, Any]
) -> None:
    """Check learned ``state`` (attribute -> value) against a planner's ``spec``.

    Parameters
    ----------
    owner : str
        Prefix of error messages (the model file).
    spec : mapping of str to str
        The planner class's ``state_spec``.
    state : mapping of str to value
        Every learned attribute read from the file (arrays, JSON values, lists of arrays).
    params : mapping of str to value
        The planner's parameters (integer ones are dimension names).

    Raises
    ------
    StateSpecError
        A missing or undeclared attribute, a wrong type, dtype or shape, or dimensions that
        disagree, naming the attribute.
    """
    undeclared = sorted(set(state) - set(spec))
    if undeclared:
        raise StateSpecError(
            f"{owner}: undeclared learned state {', '.join(undeclared)} "
            f"(declared: {', '.join(spec)})"
        )
    missing = [k for k in spec if k not in state]
    if missing:
        raise StateSpecError(f"{owner}: missing learned state {', '.join(missing)}")
    dims = _Dims(params)
    for name, text in spec.items():
        where, parsed, value = f"{owner}: {name}", parse_spec(text), state[name]
        if parsed.kind == "array":
            _check_array(where, parsed, value, dims)
        elif parsed.kind == "arrays":
            if not isinstance(value, list):
                raise StateSpecError(f"{where}: expected a list of arrays")
            for i, item in enumerate(value):
                _check_array(f"{where}[{i}]", parsed, item, dims)
        elif parsed.kind == "list":
            if not isinstance(value, list) or not all(_scalar_ok(parsed.dtype, v) for v in value):
                raise StateSpecError(f"{where}: expected a list of {parsed.dtype}")
        else:
            if not _scalar_ok(parsed.dtype, value):
                raise StateSpecError(f"{where}: expected {parsed.dtype}, got {value!r:.60}")
            if parsed.binds is not None:
                dims.bind(where, parsed.binds, int(value))
    dims.check_products()
