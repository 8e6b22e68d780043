"""The cost of one lock-step tick of the sim clock, alone and per node of the record system.

Each measurement is a real launch (``lfd launch ... --duration S``, ``clock.mode = "sim"``,
``realtime_factor = 0``: as fast as the processes go), one per exchange size:

- ``alone``: a ticker node owning the clock and ``--participants`` ticker nodes answering it,
  none of them doing any work: the protocol's own cost per tick (a Clock, the answers, the
  manifest waits);
- ``record``: ``configs/record.toml`` (master emulator, interpolator, slave, recorder)
  teleoperating and recording, as ``lfd record`` does.

For every run: simulated ticks per wall second (the realtime factor at a 1 ms step) and the
wall time per tick; for every node: its process CPU and main-thread CPU per tick, and the
share of the wall time it spent waiting for the others (from the nodes' last Stats,
``sim.*`` gauges). The machine's speed probe is printed beside them.

    .venv/bin/python tools/bench_simclock.py --seconds 15 --exchange 1 5 20 --json out/simclock.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchlib import Column, Report, add_json_argument, loadavg

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "configs" / "record.toml"
ALONE = """[system]
name = "simclock-alone"
output = "{out}"
[clock]
mode = "sim"
owner = "owner"
[nodes.owner]
kind = "ticker"
publish = false
"""
PARTICIPANT = """[nodes.p{i}]
kind = "ticker"
publish = false
"""


def _launch(config: Path, sets: list[str], seconds: float, out: Path) -> dict[str, Any]:
    """Run one launch for ``seconds`` of wall time; its summary.json."""
    cmd = [sys.executable, "-m", "runtime.cli.main", "launch", str(config), "--duration",
           str(seconds), "--set", f'system.output="{out}"',
           *(x for s in sets for x in ("--set", s))]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120, cwd=ROOT)
    summary = out / "summary.json"
    if not summary.exists():
        raise RuntimeError(f"{' '.join(cmd)}: no summary (exit {proc.returncode}):\n{proc.stderr}")
    return json.loads(summary.read_text())


def _measure(config: Path, sets: list[str], seconds: float, out: Path) -> dict[str, Any]:
    summary = _launch(config, sets, seconds, out)
    nodes = {n["name"]: n.get("stats", {}) for n in summary["nodes"]}
    owner = max(nodes.values(), key=lambda s: s.get("sim.ticks", 0))
    ticks = int(owner.get("sim.ticks", 0))
    wall = float(owner.get("sim.wall_s", 0.0))
    per_node = {}
    for name, s in nodes.items():
        n = max(int(s.get("sim.ticks", 0)), 1)
        wait_share = s.get("sim.wait_s", 0.0) / max(s.get("sim.wall_s", 1.0), 1e-9)
        per_node[name] = {
            "cpu_us_per_tick": round(1e6 * s.get("sim.cpu_s", 0.0) / n, 1),
            "main_cpu_us_per_tick": round(1e6 * s.get("sim.main_cpu_s", 0.0) / n, 1),
            "waiting_share": round(wait_share, 3),
        }
    return {
        "ticks": ticks,
        "wall_s": round(wall, 3),
        "realtime_factor": round(ticks * 1e-3 / wall, 3) if wall > 0 else None,
        "wall_us_per_tick": round(1e6 * wall / ticks, 1) if ticks else None,
        "exit_code": summary["exit_code"],
        "nodes": per_node,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="wall time per launch (s)")
    parser.add_argument("--exchange", type=int, nargs="+", default=[1, 5, 20],
                        help="exchange sizes (ticks per answer) to measure")  # fmt: skip
    parser.add_argument("--participants", type=int, default=3, help="tickers beside the owner")
    parser.add_argument("--only", choices=("alone", "record"), default=None)
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if not 3 <= args.seconds <= 3600 or not all(1 <= n <= 1000 for n in args.exchange):
        parser.error("--seconds in [3, 3600], --exchange sizes in [1, 1000]")
    if not 0 <= args.participants <= 8:
        parser.error("--participants in [0, 8]")
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-simclock-") as tmp:
        base = Path(tmp)
        alone = base / "alone.toml"
        alone.write_text(
            ALONE.format(out=base / "alone")
            + "".join(PARTICIPANT.format(i=i) for i in range(args.participants))
        )
        for n in args.exchange:
            sets = [f"clock.exchange_ticks={n}"]
            if args.only in (None, "alone"):
                print(f"alone, exchange {n} ...", flush=True)
                results[f"alone/{n}"] = _measure(alone, sets, args.seconds, base / f"a{n}")
            if args.only in (None, "record"):
                print(f"record, exchange {n} ...", flush=True)
                rec = [*sets, 'clock.mode="sim"', "master.n_demos=50",
                       f'recorder.out_dir="{base / f"s{n}"}"']  # fmt: skip
                results[f"record/{n}"] = _measure(RECORD, rec, args.seconds, base / f"r{n}")
    report = Report({"benchmark": "simclock", "results": results}, loadavg=loadavg())
    rows = [{"run": name, **r} for name, r in results.items()]
    report.add_table(
        rows,
        [Column("run"), Column("ticks"), Column("realtime factor", "realtime_factor", "{:.2f}"),
         Column("wall us/tick", "wall_us_per_tick", "{:.0f}")],
    )  # fmt: skip
    node_rows = [
        {"run": name, "node": node, **v}
        for name, r in results.items()
        for node, v in r["nodes"].items()
    ]
    report.add_table(
        node_rows,
        [Column("run"), Column("node", align="<"),
         Column("cpu us/tick", "cpu_us_per_tick", "{:.0f}"),
         Column("main thread us/tick", "main_cpu_us_per_tick", "{:.0f}"),
         Column("waiting", "waiting_share", "{:.0%}")],
    )  # fmt: skip
    report.add_text(f"load average {loadavg()}")
    report.emit(args.json)
    return 0 if all(r["exit_code"] == 0 for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
