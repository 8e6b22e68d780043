"""The one place for what every benchmark in tools/ prints and writes (run as scripts: ``tools/``
is on sys.path).

A benchmark measures, then hands its JSON-able report to a :class:`Report`, adds its tables
(:meth:`Report.add_table`, from rows and :class:`Column` specs) and summary lines
(:meth:`Report.add_text`) and calls :meth:`Report.emit`, which

1. runs the machine speed probe (:func:`speed_probe`) in the same process,
2. adds :func:`machine_info` and the probe to the report's machine block,
3. writes the report as JSON when ``--json PATH`` (:func:`add_json_argument`) was given, and
4. prints the tables and lines in the order they were added (a table's header first), then
   the probe line.

The probe times fixed workloads, so that figures measured on a loaded or a different machine
can be compared as ratios to it: a pure-Python loop, a numpy sort (one thread) and a msgpack
decode of a pose-sized map.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PROBE_PAYLOAD = {
    "kind": "master_pose",
    "seq": 1,
    "stamp_ns": 1_700_000_000_000_000_000,
    "arm": "right",
    "position": [0.01, 0.02, 0.03],
    "orientation": [0.0, 0.0, 0.0, 1.0],
    "grip": 0.2,
}
"""The map decoded by the probe (the shape of a MasterPose)."""
PROBE_LOOP_N = 10_000
PROBE_SORT_N = 10_000


def machine_info(**extra: Any) -> dict[str, Any]:
    """What every benchmark report says about the machine: CPU count, Python, platform, plus
    the benchmark's own ``extra`` entries (load averages, library versions...)."""
    return {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        **extra,
    }


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def time_per_call(fn: Callable[[], Any], seconds: float) -> float:
    """Seconds per call of ``fn``, the best of 5 batches each lasting about ``seconds / 5``."""
    n = 1
    while True:  # calibrate a batch size lasting about 1/50 of the budget
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt > seconds / 50 or n > 10**7:
            break
        n *= 4
    batch = max(1, int(n * (seconds / 5) / max(dt, 1e-9)))
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        best = min(best, (time.perf_counter() - t0) / batch)
    return best


def _python_loop() -> int:
    total = 0
    for i in range(PROBE_LOOP_N):
        total += i * i
    return total


def speed_probe(seconds: float = 0.2) -> dict[str, float]:
    """Time three fixed workloads in this process, each the best of 5 batches.

    Returns
    -------
    dict
        ``python_loop_ns`` (one iteration of ``total += i * i``), ``numpy_sort_us`` (a sorted
        copy of 10 000 float64, one thread), ``msgpack_decode_us`` (:data:`PROBE_PAYLOAD`, 98 bytes,
        untyped) and ``seconds`` (the probe's own duration).
    """
    import msgspec
    import numpy as np

    start = time.perf_counter()
    values = np.random.default_rng(0).standard_normal(PROBE_SORT_N)
    payload = msgspec.msgpack.encode(PROBE_PAYLOAD)
    decoder = msgspec.msgpack.Decoder()
    share = seconds / 3
    return {
        "python_loop_ns": time_per_call(_python_loop, share) / PROBE_LOOP_N * 1e9,
        "numpy_sort_us": time_per_call(lambda: np.sort(values), share) * 1e6,
        "msgpack_decode_us": time_per_call(lambda: decoder.decode(payload), share) * 1e6,
        "seconds": round(time.perf_counter() - start, 3),
    }


def format_probe(probe: Mapping[str, float]) -> str:
    """The probe as one printed line."""
    return (
        f"speed probe (this process): python loop {probe['python_loop_ns']:.1f} ns/iteration, "
        f"numpy sort of {PROBE_SORT_N} {probe['numpy_sort_us']:.1f} us, "
        f"msgpack decode of a pose {probe['msgpack_decode_us']:.2f} us"
    )


@dataclass(frozen=True)
class Column:
    """One column of a table: its header, the row key (default: the header; or a function of
    the row), the format of a value (``None`` prints as ``-``) and its alignment (``"<"`` or
    ``">"``; default: the first column left, the others right)."""

    header: str
    key: str | Callable[[Mapping[str, Any]], Any] | None = None
    fmt: str = "{}"
    align: str = ""

    def cell(self, row: Mapping[str, Any]) -> str:
        """The formatted value of this column in ``row``."""
        key = self.header if self.key is None else self.key
        value = key(row) if callable(key) else row.get(key)
        return "-" if value is None else self.fmt.format(value)


def table(rows: Iterable[Mapping[str, Any]], columns: Sequence[Column]) -> str:
    """A fixed-width text table: the header, a rule, one line per row; each column as wide as
    its widest cell."""
    cells = [[c.header for c in columns]] + [[c.cell(r) for c in columns] for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    aligns = [c.align or ("<" if i == 0 else ">") for i, c in enumerate(columns)]

    def line(values: list[str]) -> str:
        parts = zip(values, widths, aligns, strict=True)
        return "  ".join(f"{v:{a}{w}}" for v, w, a in parts).rstrip()

    head = line(cells[0])
    return "\n".join([head, "-" * len(head), *(line(c) for c in cells[1:])])


def timing_columns(first: str = "measurement") -> list[Column]:
    """Columns of ``{name: {"n", "p50_us", "p99_us", "max_us"}}`` rows made by
    :func:`named_rows` (the name goes in the ``first`` column)."""
    return [
        Column(first, "name"),
        Column("n"),
        Column("p50 us", "p50_us", "{:.1f}"),
        Column("p99 us", "p99_us", "{:.1f}"),
        Column("max us", "max_us", "{:.1f}"),
    ]


def named_rows(by_name: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``{name: row}`` as rows with a ``name`` key."""
    return [{"name": name, **row} for name, row in by_name.items()]


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--json PATH`` option every benchmark has."""
    parser.add_argument("--json", type=Path, default=None, help="write the report (JSON) here")


class Report:
    """The tables, summary lines and JSON report of one benchmark run.

    Parameters
    ----------
    data : dict
        The JSON-able report (its keys are the benchmark's own).
    machine_key : str
        Key of the report's machine block (a dict, created if absent) that receives
        :func:`machine_info` (plus ``machine_extra``) and ``speed_probe``.
    **machine_extra
        More entries of the machine block (load averages, library versions...).
    """

    def __init__(
        self, data: dict[str, Any], machine_key: str = "machine", **machine_extra: Any
    ) -> None:
        self.data = data
        self.machine_key = machine_key
        self.machine_extra = machine_extra
        self.blocks: list[str] = []
        self.probe: dict[str, float] | None = None

    def add_table(self, rows: Iterable[Mapping[str, Any]], columns: Sequence[Column]) -> str:
        """Add a table of ``rows`` (see :func:`table`); returns its text."""
        text = table(rows, columns)
        self.blocks.append(text)
        return text

    def add_text(self, *lines: str) -> None:
        """Lines printed after what was added before (summaries, recommendations)."""
        self.blocks.extend(lines)

    def run_probe(self, seconds: float = 0.2) -> dict[str, float]:
        """Run the speed probe now (:meth:`emit` runs it if it was not run before)."""
        self.probe = speed_probe(seconds)
        return self.probe

    def emit(self, json_path: Path | None = None) -> None:
        """Probe the machine, write the JSON report to ``json_path`` (if any), print it all."""
        probe = self.probe or self.run_probe()
        machine = self.data.setdefault(self.machine_key, {})
        machine.update({**machine_info(**self.machine_extra), **machine, "speed_probe": probe})
        if json_path is not None:  # first: a closed stdout must not lose the numbers
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps(self.data, indent=2) + "\n", encoding="utf-8")
        print("\n".join([*self.blocks, format_probe(probe)]))
        if json_path is not None:
            print(f"wrote {json_path}")
