"""runtime.bus.tables: msgspec's errors reworded with the key path and the value as written."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import pytest
from msgspec import Meta

from runtime.bus import tables
from runtime.bus.tables import TableError, Wording


class T(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    gains: dict[str, Annotated[float, Meta(ge=0)]] = msgspec.field(default_factory=dict)
    margin: Annotated[float, Meta(ge=0.0, description="margin (us)")] | None = None
    priority: Annotated[int, Meta(ge=1, le=99)] | None = None
    mode: Literal["b", "a"] = "b"
    folder: Path = Path(".")
    label: Annotated[str, Meta(min_length=1)] = "x"
    nested: list[tuple[float, float]] = msgspec.field(default_factory=list)
    any_value: Any = None

    def __post_init__(self) -> None:
        if self.label == "bad":
            raise ValueError("label and mode disagree")


@pytest.mark.parametrize(
    ("raw", "message", "field"),
    [
        ({"gains": {"x": 1.0, "y": "z"}}, "w.gains.y: expected a number, got 'z'", "gains"),
        ({"gains": {"x": -1.0}}, "w.gains.x: expected a value >= 0, got -1.0", "gains"),
        ({"margin": -1}, "w.margin: expected a value >= 0.0, got -1", "margin"),
        ({"margin": "x"}, "w.margin: expected a number, got 'x'", "margin"),
        ({"priority": 100}, "w.priority: expected a value <= 99, got 100", "priority"),
        ({"priority": 2.0}, "w.priority: expected an integer, got 2.0 (float)", "priority"),
        ({"mode": "c"}, "w.mode: expected one of ['b', 'a'], got 'c'", "mode"),  # declared order
        ({"folder": ""}, "w.folder: expected a path string, got ''", "folder"),
        ({"label": ""}, "w.label: expected a non-empty string, got ''", "label"),
        ({"nested": [[1, 2], [1]]}, "w.nested[1]: expected an array of 2 items, got 1", "nested"),
        ({"nested": [[1, 2], [1, "q"]]}, "w.nested[1][1]: expected a number", "nested"),
        (
            {"any_value": {"k": [1.0, float("inf")]}},
            "w.any_value.k[1]: expected a finite",
            "any_value",
        ),
        ({"label": "bad"}, "w: label and mode disagree", None),
    ],
)
def test_errors_name_the_key_path(raw: dict, message: str, field: str | None) -> None:
    with pytest.raises(TableError) as info:
        tables.convert(raw, T, "w")
    assert str(info.value).startswith(message)
    assert info.value.field == field


def test_convert_each_reports_every_bad_key_and_keeps_the_good_ones() -> None:
    raw = {"margin": -1, "mode": "c", "label": "ok", "priority": 5}
    table, good, errors = tables.convert_each(raw, T, "w")
    assert table is None
    assert good == {"label": "ok", "priority": 5}
    assert [e.split(":")[0] for e in errors] == ["w.margin", "w.mode"]
    table, _, errors = tables.convert_each({"label": "ok", "folder": "a/b"}, T, "w")
    assert errors == [] and table == T(label="ok", folder=Path("a/b"))


def test_wording_with_bounds_in_the_type() -> None:
    wording = Wording(show=repr, bounds_in_type=True, choices=", ".join, suggest=True)
    with pytest.raises(TableError, match=r"^w\.priority: expected an integer >= 1 and <= 99"):
        tables.convert({"priority": "7"}, T, "w", wording)
    with pytest.raises(TableError, match=r"expected one of b, a, got 'aa' \(did you mean 'a'\?\)"):
        tables.convert({"mode": "aa"}, T, "w", wording)


def test_strict_no_string_to_number_and_integers_are_numbers() -> None:
    assert tables.convert({"margin": 3}, T, "w").margin == 3.0
    with pytest.raises(TableError):
        tables.convert({"margin": "3"}, T, "w")


def test_describe_and_to_builtins() -> None:
    rows = {r["name"]: r for r in tables.describe(T)}
    assert rows["margin"]["min"] == 0.0 and rows["margin"]["help"] == "margin (us)"
    assert rows["margin"]["type"] == "float | None"
    assert rows["priority"]["max"] == 99 and rows["mode"]["choices"] == ["b", "a"]
    assert rows["folder"]["default"] == "."
    data = tables.to_builtins(T(nested=[(1.0, 2.0)], folder=Path("x")))
    assert data["nested"] == [[1.0, 2.0]] and data["folder"] == "x"
    assert tables.convert(data, T, "w") == T(nested=[(1.0, 2.0)], folder=Path("x"))


class Keys(msgspec.Struct, frozen=True):
    keys: list[str] = msgspec.field(default_factory=list)
    note: str = ""

    def __post_init__(self) -> None:
        for i, key in enumerate(self.keys):
            if not key:
                raise ValueError(f"keys[{i}]: empty key")


def test_a_post_init_message_naming_a_field_is_reported_at_that_key() -> None:
    with pytest.raises(TableError) as info:
        tables.convert({"keys": ["a", ""]}, Keys, "w")
    assert str(info.value) == "w.keys[1]: empty key" and info.value.field == "keys"
    table, good, errors = tables.convert_each({"keys": [""], "note": "n"}, Keys, "w")
    assert table is None and good == {"note": "n"} and errors == ["w.keys[0]: empty key"]
