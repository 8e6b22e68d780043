"""Figures (PNG) of benchmark results, from the JSON the benchmarks write with ``--json``.

    .venv/bin/python tools/bench_loop.py --json out/bench_loop.json
    .venv/bin/python tools/bench_teleop.py --json out/bench_teleop.json
    .venv/bin/python tools/plot_bench.py out/bench_loop.json out/bench_teleop.json --out out/

Knows the loop benchmark (lateness p50/p99 per configuration, alone and beside a second
1 kHz loop, against the 50 us aim), the teleoperation benchmark (latency per stage against
the 2 ms aim), the soak (``tools/bench_soak.py``: lateness and missed deadlines per loop,
memory per node at the start and the end) and the sim clock (``tools/bench_simclock.py``:
realtime factor per run, CPU per tick per node); writes ``<json stem>.png`` for each.

``--compare BEFORE.json AFTER.json [...] --out FIG.png`` draws the latency distributions of
several teleoperation runs over each other (one panel per stage: the share of samples at or
below each latency, from ``samples_us``; a report without samples, from an older benchmark,
is drawn from its percentiles), with the 2 ms aim, and each run's speed probe in the legend::

    .venv/bin/python tools/plot_bench.py --compare out/before.json out/after.json \
        --labels main,branch --out out/teleop_before_after.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

LOOP_AIM_US = 50.0
TELEOP_AIM_US = 2000.0


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: Path) -> Path:
    """Lay out, write ``path`` (PNG, 110 dpi), close the figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def kind_of(report: dict[str, Any]) -> str:
    """``"loop"``, ``"teleop"``, ``"soak"`` or ``"simclock"``; ValueError for any other."""
    if report.get("benchmark") == "teleop" or "latency_us" in report:
        return "teleop"
    if report.get("benchmark") == "soak" and "loops" in report:
        return "soak"
    if report.get("benchmark") == "simclock" and "results" in report:
        return "simclock"
    if "recommendation" in report and "results" in report:
        return "loop"
    raise ValueError(
        "not a loop, teleop or soak benchmark report (no 'results', 'latency_us' or 'loops')"
    )


def plot_loop(report: dict[str, Any], path: Path) -> Path:
    """Lateness p50 and p99 of every configuration, idle and with the peer loop."""
    plt = _pyplot()
    rows = report["results"]
    configs = list(dict.fromkeys(r["config"] for r in rows))
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(7, 1.3 * len(configs)), 4.5))
    width = 0.8 / (2 * len(conditions))
    for ci, cond in enumerate(conditions):
        by_config = {r["config"]: r for r in rows if r["condition"] == cond}
        for qi, q in enumerate(("p50", "p99")):
            xs = [i + (2 * ci + qi - len(conditions) + 0.5) * width for i in range(len(configs))]
            values = [by_config[c][f"lateness_{q}_us"] if c in by_config else 0 for c in configs]
            ax.bar(xs, values, width, label=f"{cond} {q}", alpha=0.6 + 0.4 * qi)
    for i, c in enumerate(configs):
        cpu = max(r["cpu_percent"] for r in rows if r["config"] == c)
        ax.annotate(f"{cpu:.0f}% cpu", (i, 1.0), xycoords=("data", "axes fraction"),
                    ha="center", va="top", fontsize=8)  # fmt: skip
    ax.axhline(LOOP_AIM_US, color="red", lw=1, ls="--", label=f"aim p99 {LOOP_AIM_US:g} us")
    ax.set_yscale("log")
    ax.set_xticks(range(len(configs)), configs, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("lateness (us)")
    ax.set_title(f"1 kHz loop lateness ({report['meta'].get('seconds', '?')} s per run)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(plt, fig, path)


def plot_teleop(report: dict[str, Any], path: Path) -> Path:
    """Latency percentiles of each stage of master pose -> interpolator -> slave."""
    plt = _pyplot()
    stages = list(report["latency_us"])
    fig, ax = plt.subplots(figsize=(7, 4.2))
    width = 0.25
    for qi, q in enumerate(("p50_us", "p90_us", "p99_us")):
        values = [report["latency_us"][s][q] / 1e3 for s in stages]
        ax.bar([i + (qi - 1) * width for i in range(len(stages))], values, width, label=q[:3])
    ax.axhline(TELEOP_AIM_US / 1e3, color="red", lw=1, ls="--", label="aim p99 2 ms")
    ax.set_xticks(range(len(stages)), [s.replace("_", " ") for s in stages])
    ax.set_ylabel("latency (ms)")
    ax.set_title("teleoperation latency through both 1 kHz stages")
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_soak(report: dict[str, Any], path: Path) -> Path:
    """Soak: lateness p50/p99/p99.9/max and the share of missed deadlines per loop, and the
    resident memory of every node at the start and the end."""
    plt = _pyplot()
    loops = {n: r for n, r in report["loops"].items() if r.get("stats")}
    fig, (ax, mem) = plt.subplots(1, 2, figsize=(10, 4.2), width_ratios=(3, 2))
    keys = ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us")
    width = 0.2
    for qi, key in enumerate(keys):
        values = [max(loops[n][key], 1.0) / 1e3 for n in loops]
        ax.bar([i + (qi - 1.5) * width for i in range(len(loops))], values, width,
               label=key.split("_")[1])  # fmt: skip
    ax.set_yscale("log")
    names = [f"{n}\n{loops[n]['miss_fraction']:.0%} missed" for n in loops]
    ax.set_xticks(range(len(loops)), names)
    ax.set_ylabel("tick lateness (ms)")
    ax.legend(fontsize=8)
    seconds = report.get("soaked_s", 0.0)
    ax.set_title(f"soak of {seconds:.0f} s: lateness of every fixed-rate loop")
    nodes = list(report.get("memory", {}))
    for k, (key, label) in enumerate((("rss_start_mb", "start"), ("rss_end_mb", "end"))):
        values = [report["memory"][n].get(key) or 0.0 for n in nodes]
        mem.bar([i + (k - 0.5) * 0.35 for i in range(len(nodes))], values, 0.35, label=label)
    mem.set_xticks(range(len(nodes)), nodes)
    mem.set_ylabel("resident memory (MB)")
    mem.set_title("memory of every node")
    mem.legend(fontsize=8)
    return _save(plt, fig, path)


def distribution(report: dict[str, Any], stage: str) -> tuple[list[float], list[float]]:
    """(latency ms, share of samples at or below) of one stage: every sample when the report
    has ``samples_us``, else its p50/p90/p99/max."""
    samples = (report.get("samples_us") or {}).get(stage)
    if samples:
        ordered = sorted(samples)
        n = len(ordered)
        return [v / 1e3 for v in ordered], [(i + 1) / n for i in range(n)]
    row = report["latency_us"][stage]
    points = [(q, row.get(k)) for q, k in ((0.5, "p50_us"), (0.9, "p90_us"), (0.99, "p99_us"),
                                           (1.0, "max_us"))]  # fmt: skip
    kept = [(v / 1e3, q) for q, v in points if v is not None]
    return [v for v, _ in kept], [q for _, q in kept]


def plot_simclock(report: dict[str, Any], path: Path) -> Path:
    """The sim clock (``tools/bench_simclock.py``): the realtime factor of every run, and each
    node's CPU per tick (process, with its main thread's part) per run."""
    plt = _pyplot()
    runs = report["results"]
    names = list(runs)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(max(9, 2.2 * len(names)), 4.5))
    ax1.bar(names, [runs[n]["realtime_factor"] or 0 for n in names], color="tab:blue")
    ax1.axhline(1.0, color="gray", linestyle="--", linewidth=1, label="real time")
    ax1.set_yscale("log")
    ax1.set_ylabel("simulated s per wall s (log)")
    ax1.set_title("realtime factor (as fast as possible)")
    ax1.legend()
    nodes = list(dict.fromkeys(k for n in names for k in runs[n]["nodes"]))
    width = 0.8 / max(len(nodes), 1)
    for i, node in enumerate(nodes):
        xs = [j + (i - len(nodes) / 2 + 0.5) * width for j in range(len(names))]
        cpu = [runs[n]["nodes"].get(node, {}).get("cpu_us_per_tick", 0) for n in names]
        main = [runs[n]["nodes"].get(node, {}).get("main_cpu_us_per_tick", 0) for n in names]
        bars = ax2.bar(xs, cpu, width, label=node, alpha=0.5)
        ax2.bar(xs, main, width, color=bars.patches[0].get_facecolor(), alpha=1.0)
    ax2.set_xticks(range(len(names)), names)
    ax2.set_ylabel("CPU per tick (us); dark: main thread")
    ax2.set_title("CPU per tick and node")
    ax2.legend(fontsize=8)
    probe = report.get("machine", {}).get("speed_probe", {})
    if probe:
        fig.suptitle(f"speed probe: python loop {probe.get('python_loop_ns', 0):.0f} ns")
    return _save(plt, fig, path)


def plot_compare(reports: list[dict[str, Any]], labels: list[str], path: Path) -> Path:
    """Latency distributions of several teleoperation runs, one panel per stage."""
    plt = _pyplot()
    stages = list(reports[0]["latency_us"])
    fig, axes = plt.subplots(1, len(stages), figsize=(5 * len(stages), 4.2), squeeze=False)
    for ax, stage in zip(axes[0], stages, strict=True):
        for report, label in zip(reports, labels, strict=True):
            xs, ys = distribution(report, stage)
            row = report["latency_us"][stage]
            probe = report.get("machine", {}).get("speed_probe", {})
            text = (
                f"{label}: p50 {row['p50_us'] / 1e3:.2f}, p99 {row['p99_us'] / 1e3:.2f} ms"
                f" (n {row['n']}; probe {probe.get('python_loop_ns', float('nan')):.0f} ns)"
            )
            ax.step(xs, ys, where="post", label=text)
        ax.axvline(TELEOP_AIM_US / 1e3, color="red", lw=1, ls="--", label="aim p99 2 ms")
        ax.axhline(0.99, color="gray", lw=0.6, ls=":")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(plt.matplotlib.ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(plt.matplotlib.ticker.NullFormatter())
        ax.set_xlabel("latency (ms)")
        ax.set_ylabel("share of samples at or below")
        ax.set_title(stage.replace("_", " "))
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("teleoperation latency, before and after (probe: python loop ns/iteration)")
    return _save(plt, fig, path)


def main(argv: list[str] | None = None) -> int:
    """Command line: JSON files in, PNG files out."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="*", type=Path, help="benchmark JSON files")
    parser.add_argument("--out", type=Path, default=Path("."),
                        help="folder of the PNGs (with --compare: the PNG file)")  # fmt: skip
    parser.add_argument("--compare", nargs="+", type=Path, default=None, metavar="JSON",
                        help="teleop reports to draw as distributions in one figure")  # fmt: skip
    parser.add_argument("--labels", default="", help="comma-separated labels for --compare")
    args = parser.parse_args(argv)
    if args.compare:
        return compare_main(args)
    if not args.reports:
        parser.error("give benchmark JSON files, or --compare")
    args.out.mkdir(parents=True, exist_ok=True)
    status = 0
    for path in args.reports:
        try:
            report = json.loads(path.read_text())
            kind = kind_of(report)
        except (OSError, ValueError) as exc:
            print(f"plot_bench: {path}: {exc}", file=sys.stderr)
            status = 2
            continue
        plots = {"loop": plot_loop, "teleop": plot_teleop, "soak": plot_soak}
        plot = {**plots, "simclock": plot_simclock}[kind]
        print(f"wrote {plot(report, args.out / f'{path.stem}.png')}")
    return status


def compare_main(args: argparse.Namespace) -> int:
    """``--compare``: load the teleop reports, draw them into ``--out``."""
    labels = [x for x in args.labels.split(",") if x] or [p.stem for p in args.compare]
    if len(labels) != len(args.compare):
        print(f"plot_bench: {len(labels)} labels for {len(args.compare)} reports", file=sys.stderr)
        return 2
    reports = []
    for path in args.compare:
        try:
            report = json.loads(path.read_text())
            if kind_of(report) != "teleop":
                raise ValueError("not a teleop benchmark report")
        except (OSError, ValueError) as exc:
            print(f"plot_bench: {path}: {exc}", file=sys.stderr)
            return 2
        reports.append(report)
    out = args.out if args.out.suffix == ".png" else args.out / "teleop_compare.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"wrote {plot_compare(reports, labels, out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
