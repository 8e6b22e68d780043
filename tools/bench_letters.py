"""Leave-one-out on real human handwriting (letters2d): dtw_lwr against the baselines.

For every letter, every demonstration is held out in turn: each planner learns on the others
and plans from the held-out start point (the initial condition); the plan is compared with
the held-out demonstration two ways, both as a mean error norm (tablet units):

- ``uniform``: in uniform normalised time (both read at the same N phases);
- ``aligned``: along the eq.-6 alignment of plan and demonstration (DTW with the paper's
  step pattern between the plan and the demonstration resampled to N samples), the mean of
  the local distance over the warping path: the error of the shape, whatever the timing.

The table gives, per letter, the mean over the folds of each error for every planner, then a
summary: the median over the letters, on how many letters dtw_lwr beats each other planner
(aligned error), and its worst ratio to the mean baseline. ``--json PATH`` writes it all,
with the speed probe of the machine measured in the same run (tools/benchlib.py).

Usage::

    .venv/bin/python tools/bench_letters.py --json out/bench_letters.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import Column, Report, add_json_argument

from plugins.dtw_lwr import dtw
from runtime.planning import Demonstration, get_planner, parse_param
from runtime.planning.datasets import letters_available, load_letters
from runtime.planning.metrics import mean_error, time_normalise

REPO = Path(__file__).resolve().parents[1]
PLANNERS = ("dtw_lwr", "mean", "promp", "nearest")
WORSE_THAN_MEAN_MAX = 1.05  # dtw_lwr on no letter more than 5 % worse than the mean


def default_dir() -> Path:
    """``../shared/data/letters2d`` beside the checkout, else the copy in tests/data."""
    shared = REPO.parent / "shared" / "data" / "letters2d"
    return shared if shared.is_dir() else REPO / "tests" / "data" / "letters2d"


def aligned_error(planned: np.ndarray, demonstrated: np.ndarray) -> float:
    """Mean distance along the eq.-6 alignment of two trajectories (N, D) and (T, D)."""
    total, path = dtw(planned, demonstrated)
    return total / path.shape[0]


def fold_errors(
    name: str, params: dict[str, Any], train: list[Demonstration], held: Demonstration
) -> dict[str, float]:
    """Fit ``name`` on ``train``, plan from ``held``'s start and score the plan both ways."""
    traj = get_planner(name, **params).fit(train).plan(held.initial_condition)
    demo = time_normalise(held.t, held.states, traj.states.shape[0])
    return {
        "uniform": mean_error(traj.states, demo),
        "aligned": aligned_error(traj.states, demo),
    }


def evaluate_letter(
    demos: list[Demonstration], planners: dict[str, dict[str, Any]]
) -> dict[str, dict[str, float]]:
    """Leave-one-out on one letter: per planner, the mean of each error over the folds."""
    out: dict[str, dict[str, float]] = {}
    for name, params in planners.items():
        folds = [
            fold_errors(name, params, demos[:j] + demos[j + 1 :], demos[j])
            for j in range(len(demos))
        ]
        out[name] = {k: float(np.mean([f[k] for f in folds])) for k in ("uniform", "aligned")}
    return out


def summarise(results: dict[str, dict[str, dict[str, float]]], main: str) -> dict[str, Any]:
    """Medians over the letters, wins of ``main`` per other planner, worst ratio to mean."""
    names = list(next(iter(results.values())))
    summary: dict[str, Any] = {"n_letters": len(results), "median": {}, "wins": {}}
    for kind in ("uniform", "aligned"):
        summary["median"][kind] = {
            n: float(np.median([r[n][kind] for r in results.values()])) for n in names
        }
        summary["wins"][kind] = {
            n: sum(r[main][kind] < r[n][kind] for r in results.values()) for n in names if n != main
        }
    if "mean" in names and main != "mean":
        ratios = {k: r[main]["aligned"] / r["mean"]["aligned"] for k, r in results.items()}
        worst = max(ratios, key=ratios.__getitem__)
        summary["worst_vs_mean"] = {"letter": worst, "ratio": ratios[worst]}
    return summary


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every letter asked for, as one JSON-able dict."""
    planners = {name: {} for name in args.planners}
    for item in args.param:
        key, value = parse_param(item)
        name, _, param = key.partition(".")
        planners.setdefault(name, {})[param] = value
    started = time.perf_counter()
    results = {}
    for letter in args.letters:
        results[letter] = evaluate_letter(load_letters(args.dir, letter), planners)
        if args.progress:
            print(f"letter {letter} done", file=sys.stderr, flush=True)
    return {
        "benchmark": "bench_letters",
        "dir": str(args.dir),
        "planners": planners,
        "letters": results,
        "summary": summarise(results, args.planners[0]),
        "wall_s": time.perf_counter() - started,
    }


def report_of(data: dict[str, Any]) -> Report:
    """Per letter, the aligned (and uniform) error of every planner, then the summary."""
    names = list(data["planners"])
    out = Report(data, loadavg=list(os.getloadavg()), numpy=np.__version__)

    def cell(name: str) -> Column:
        return Column(name, lambda r: f"{r[name]['aligned']:.3f} ({r[name]['uniform']:.3f})")

    rows = [{"letter": k, **r} for k, r in data["letters"].items()]
    s = data["summary"]
    rows.append(
        {"letter": "median", **{n: {k: s["median"][k][n] for k in s["median"]} for n in names}}
    )
    out.add_text("aligned error (uniform-time error), mean over leave-one-out folds, tablet units")
    out.add_table(rows, [Column("letter"), *(cell(n) for n in names)])
    main = names[0]
    for kind in ("aligned", "uniform"):
        wins = ", ".join(f"{n} {k}/{s['n_letters']}" for n, k in s["wins"][kind].items())
        out.add_text(f"{main} better than ({kind}): {wins}")
    if "worst_vs_mean" in s:
        w = s["worst_vs_mean"]
        out.add_text(f"{main} worst ratio to mean (aligned): {w['ratio']:.3f} on {w['letter']}")
    out.add_text(f"wall {data['wall_s']:.1f} s")
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=default_dir(), help="letters2d folder")
    parser.add_argument("--letters", nargs="+", default=None, help="letters (default: all)")
    parser.add_argument(
        "--planners", nargs="+", default=list(PLANNERS), help="planners; the first is compared"
    )
    parser.add_argument(
        "--param", action="append", default=[], metavar="PLANNER.KEY=VALUE", help="repeatable"
    )
    parser.add_argument("--progress", action="store_true", help="a line per letter on stderr")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if not args.dir.is_dir():
        parser.error(f"--dir {args.dir}: no such folder")
    args.letters = args.letters or letters_available(args.dir)
    missing = [x for x in args.letters if not (args.dir / f"{x}.npz").is_file()]
    if missing:
        parser.error(f"--letters: no file for {', '.join(missing)} in {args.dir}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    report_of(run(args)).emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
