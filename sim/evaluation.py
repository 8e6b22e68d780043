"""Leave-one-out evaluation of the planners on the built-in surgical tasks (paper, Sec. IV-A).

For each task, 9 emulated demonstrations; every one held out in turn (learn on 8, plan from
the held-out initial condition, compare with it), for every planner asked for (by default
every registered planner). Metrics: mean error (the paper's "RMS error"), true RMS error,
jerk norm in normalised time of the planned and demonstrated trajectories, planning time and
task success (two turns and no collision for the looping tasks, touch reached for touch and
return). A second table does the same on real human handwriting (letters2d), where no task
success is defined.

``lfd eval --out DIR`` writes ``DIR/eval.json``, ``DIR/report.md``, ``DIR/eval.rrd`` (Rerun:
demonstrations, reference, plans; see ``sim/eval_rerun.py``) and PNG figures like the paper's
Figs. 4-6.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_LETTERS = ("A", "C", "G", "S")


def _repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


def default_letters_dir() -> Path | None:
    """The real handwriting set: ``../shared/data/letters2d`` beside the checkout, or the
    subset shipped in ``tests/data/letters2d``; None when neither exists."""
    for candidate in (
        _repo_root().parent / "shared" / "data" / "letters2d",
        _repo_root() / "tests" / "data" / "letters2d",
    ):
        if candidate.is_dir():
            return candidate
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd eval``."""
    from sim.tasks import TASKS

    parser.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument(
        "--planners", nargs="+", default=None, help="planner names (default: every registered)"
    )
    parser.add_argument("--n-demos", type=int, default=9, help="demonstrations per task")
    parser.add_argument("--seed", type=int, default=0, help="seed of the emulated surgeon")
    parser.add_argument("--out", type=Path, default=None, help="write eval.json, report, PNGs")
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="PLANNER.KEY=VALUE",
        help="planner parameter, e.g. dtw_lwr.n_steps=300 (repeatable)",
    )
    parser.add_argument(
        "--letters",
        default="auto",
        help="folder of the letters2d set, 'auto' (default) or 'none' to skip",
    )
    parser.add_argument(
        "--letter-names", nargs="+", default=list(DEFAULT_LETTERS), help="letters to evaluate"
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--sessions",
        nargs="+",
        type=Path,
        default=None,
        metavar="DIR",
        help="evaluate on recorded demonstrations (folders of lfd record) instead of "
        "generated ones; the task comes from each recording",
    )


def parse_params(items: list[str], planners: list[str]) -> dict[str, dict[str, Any]]:
    """``["dtw_lwr.d=0.05", ...]`` -> ``{"dtw_lwr": {"d": 0.05}}``; values parsed as JSON."""
    from runtime.planning import parse_planner_params

    try:
        return parse_planner_params(items, planners)
    except ValueError as exc:
        raise SystemExit(f"lfd eval: {exc}") from None


def check_outputs_and_params(
    args: argparse.Namespace, planners: list[str], params: dict[str, dict[str, Any]]
) -> str | None:
    """What is wrong with ``--out`` or a planner's ``--param`` values, found before the
    computation (a planner validates its parameters when it is built), or None."""
    from runtime.launch.paths import output_dir_problem
    from runtime.planning import get_planner

    if args.out is not None:
        problem = output_dir_problem(args.out)
        if problem is not None:
            return f"--out: {problem}"
    for name in planners:
        try:
            get_planner(name, **params.get(name, {}))
        except ValueError as exc:
            return f"--param {name}: {exc}"
    return None


def task_success_fn(
    task: str, return_tolerance: float | None = None, contact_clearance: float | None = None
):
    """A success function for :func:`runtime.planning.evaluation.leave_one_out` on ``task``.

    The plan is judged against the held-out demonstration's true start (its first recorded
    right tip), with ``return_tolerance`` (m; default :data:`sim.tasks.RETURN_TOLERANCE`)
    for the return of TOUCH AND RETURN, and around the held-out demonstration's true left
    tip: static at its right start plus the initial condition, or, when the task moves it
    (LOOPING WITH TWO ARMS), the recorded left tip read at the plan's normalised times (the
    plan's own left arm is only its estimate of where the left shaft will be; at execution
    both tips are measured).

    ``contact_clearance`` (m; None: the plan as planned) judges the plan as the executive
    sends it to the slave: its right tip kept that far from contact by
    :func:`sim.execution.keep_clearance` (the executive's ``contact_clearance``), which
    removes a penetration but not a missed touch (the rules themselves do not change).
    """
    from runtime.planning.metrics import time_normalise
    from sim.tasks import RETURN_TOLERANCE, STATE_DIM, split_states, task_success

    tolerance = RETURN_TOLERANCE if return_tolerance is None else return_tolerance

    def success(traj, held_out) -> dict[str, Any]:
        start = held_out.states[0, :3]
        right, left = split_states(task, traj.states, held_out.initial_condition, right_start=start)
        if STATE_DIM[task] == 6:
            left = time_normalise(held_out.t, held_out.states, len(right))[:, 3:]
        if contact_clearance is not None:
            from sim.execution import keep_clearance

            if left.ndim == 2:  # against the true left track
                kept, _ = keep_clearance(
                    np.hstack([right, left]), ("right", "left"), left[0], contact_clearance
                )
            else:
                kept, _ = keep_clearance(right, ("right",), left, contact_clearance)
            right = kept[:, :3]
        result = task_success(task, right, left, right_start=start, return_tolerance=tolerance)
        return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in result.items()}

    return success


def evaluate_tasks(
    datasets: dict[str, list[Any]],
    planners: list[str],
    params: dict[str, dict[str, Any]],
    progress,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Leave-one-out on each task's demonstrations; returns (results for JSON, artefacts
    for figures)."""
    from runtime.planning.evaluation import leave_one_out
    from sim.tasks import return_tolerance

    results: dict[str, Any] = {}
    artefacts: dict[str, Any] = {}
    for task, demos in datasets.items():
        results[task] = {}
        artefacts[task] = {"demos": demos, "plans": {}}
        for name in planners:
            start = time.perf_counter()
            summary, plans = leave_one_out(
                demos,
                name,
                params.get(name),
                success_fn=task_success_fn(task, return_tolerance(demos)),
                progress=lambda line, task=task: progress(f"[{task}] {line}"),
            )
            results[task][name] = summary.as_dict()
            results[task][name]["wall_s"] = time.perf_counter() - start
            artefacts[task]["plans"][name] = plans
    return results, artefacts


def load_datasets(args: argparse.Namespace) -> tuple[dict[str, list[Any]], str]:
    """The demonstrations per task: recorded sessions (``--sessions``) or generated ones."""
    if args.sessions:
        from runtime.recording.demonstrations import load_recorded_demonstrations

        datasets: dict[str, list[Any]] = {}
        for folder in args.sessions:
            # Each demonstration by its own task: a folder recorded before folders kept one
            # task may mix them, and a mix is never learned or judged as one task.
            for demo in load_recorded_demonstrations(folder):
                task = str(demo.metadata.get("task"))
                if task in args.tasks:
                    datasets.setdefault(task, []).append(demo)
        return datasets, "recorded sessions " + ", ".join(str(f) for f in args.sessions)
    from sim.tasks import generate_demonstrations

    datasets = {
        task: generate_demonstrations(task, n_demos=args.n_demos, seed=args.seed)
        for task in args.tasks
    }
    return datasets, f"{args.n_demos} emulated demonstrations per task (seed {args.seed})"


def evaluate_letters(
    folder: Path, letters: list[str], planners: list[str], params, progress
) -> dict[str, Any]:
    """Leave-one-out on real handwriting: per letter and planner, the error aggregates."""
    from runtime.planning.datasets import load_letters
    from runtime.planning.evaluation import leave_one_out

    results: dict[str, Any] = {}
    for letter in letters:
        path = folder / f"{letter}.npz"
        if not path.exists():
            progress(f"[letters] {letter}: no file {path}, skipped")
            continue
        demos = load_letters(folder, letter)
        results[letter] = {}
        for name in planners:
            summary, _ = leave_one_out(
                demos,
                name,
                params.get(name),
                progress=lambda line, letter=letter: progress(f"[letter {letter}] {line}"),
                timing_repeats=1,
            )
            agg = summary.aggregate()
            agg.pop("success", None)
            results[letter][name] = agg
    return results


def _fmt(value: Any, scale: float = 1.0, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value * scale:.{digits}f}"


def task_table(results: dict[str, Any]) -> str:
    """A markdown table of the task results (errors in millimetres)."""
    lines = [
        "| task | planner | mean error (mm) | RMS error (mm) | jerk planned | jerk demo "
        "| plan p50 (ms) | success |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for task, per_planner in results.items():
        for name, r in per_planner.items():
            lines.append(
                f"| {task} | {name} | {_fmt(r['mean_error'], 1e3)} | {_fmt(r['rms_error'], 1e3)} "
                f"| {_fmt(r['jerk_planned'])} | {_fmt(r['jerk_demonstrated'])} "
                f"| {_fmt(r['plan_ms_p50'], 1.0, 3)} | {_fmt(r['success'], 100, 0)} % |"
            )
    return "\n".join(lines)


def letters_table(results: dict[str, Any]) -> str:
    """A markdown table of the handwriting results (tablet units)."""
    lines = [
        "| letter | planner | mean error | RMS error | jerk planned | jerk demo | failed |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for letter, per_planner in results.items():
        for name, r in per_planner.items():
            lines.append(
                f"| {letter} | {name} | {_fmt(r['mean_error'])} | {_fmt(r['rms_error'])} "
                f"| {_fmt(r['jerk_planned'], 1.0, 0)} | {_fmt(r['jerk_demonstrated'], 1.0, 0)} "
                f"| {r['n_failed_to_plan']}/{r['n_trials']} |"
            )
    return "\n".join(lines)


def tuning_table(results: dict[str, Any]) -> str:
    """What self-tuning planners chose at ``fit`` (``Trial.fit``), over the held-out trials:
    median d and reg, the frame and the anchoring chosen (trials that chose the object
    frame, the anchored shrinkage), alignment rounds, demonstrations dropped, and the
    cross-validation curve of the first trial (rows d, columns reg; mean leave-one-out
    error, metres)."""
    lines = [
        "| task | planner | d (median) | reg (median) | object frame | anchored "
        "| rounds (max) | converged | dropped |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    curves = []
    for task, per_planner in results.items():
        for name, r in per_planner.items():
            fits = [t["fit"] for t in r["trials"] if t.get("fit")]
            if not fits or "d" not in fits[0]:
                continue
            lines.append(
                f"| {task} | {name} | {np.median([f['d'] for f in fits]):.4g} "
                f"| {np.median([f['reg'] for f in fits]):.3g} "
                f"| {sum(f.get('frame') == 'object' for f in fits)}/{len(fits)} "
                f"| {sum(bool(f.get('anchor')) for f in fits)}/{len(fits)} "
                f"| {max(f['n_iter'] for f in fits)} "
                f"| {sum(f['converged'] for f in fits)}/{len(fits)} "
                f"| {sum(len(f['dropped']) for f in fits)} |"
            )
            first = fits[0]
            if first["cv_errors"]:
                rows = [
                    f"  d={d:<9.4g} " + " ".join(f"{e * 1e3:8.3f}" for e in errs)
                    for d, errs in zip(first["cv_d_grid"], first["cv_errors"], strict=True)
                ]
                head = "  reg:        " + " ".join(f"{g:8.2g}" for g in first["cv_reg_grid"])
                curves.append(f"{task} / {name}, trial 1 (mm):\n{head}\n" + "\n".join(rows))
    return "\n".join(lines) + ("\n\n```\n" + "\n\n".join(curves) + "\n```" if curves else "")


def residual_table(residuals: dict[str, Any]) -> str:
    """A markdown table of :func:`sim.tasks.affine_residual` per task (millimetres)."""
    lines = [
        "| task | global affine fit, LOO (mm) | max (mm) | local fit, 1 cm (mm) | spread (mm) "
        "| tremor (mm) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for task, r in residuals.items():
        lines.append(
            f"| {task} | {_fmt(r['global_mean'], 1e3)} | {_fmt(r['global_max'], 1e3)} "
            f"| {_fmt(r['local_mean'], 1e3, 3)} | {_fmt(r['spread'], 1e3, 1)} "
            f"| {_fmt(r['tremor'], 1e3, 3)} |"
        )
    return "\n".join(lines)


def write_report(out: Path, payload: dict[str, Any], figures: list[Path]) -> Path:
    """Write ``report.md`` with both tables and links to the figures."""
    parts = [
        "# Leave-one-out evaluation",
        "",
        f"Data: {payload['source']}; "
        "each demonstration held out in turn, the planner learns on the rest and plans from "
        "the held-out initial condition. Errors in normalised time; 'mean error' is the paper's "
        "'RMS error' (1/T sum ||e||), 'RMS error' the true root mean square. Jerk: "
        "1/T sum ||d^3 xi/ds^3|| in normalised time s in [0, 1] (metres).",
        "",
        task_table(payload["tasks"]),
        "",
        "## Kernel tuning at fit (leave-one-out over the training demonstrations)",
        "",
        tuning_table(payload["tasks"]),
        "",
    ]
    if payload.get("affine_residual"):
        parts += [
            "## How far from affine the surgeon is (clean scripts)",
            "",
            "Leave-one-out affine fit of each clean script on the initial conditions of the "
            "others, against an affine fit over a 1 cm neighbourhood (sim.tasks.affine_residual).",
            "",
            residual_table(payload["affine_residual"]),
            "",
        ]
    if payload.get("letters"):
        parts += [
            "## Real human demonstrations (letters2d, tablet units)",
            "",
            letters_table(payload["letters"]),
            "",
        ]
    if figures:
        parts += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    path = out / "report.md"
    path.write_text("\n".join(parts))
    return path


def run(args: argparse.Namespace) -> int:
    """``lfd eval``: evaluate, print the tables, write the outputs."""
    from runtime.planning import available_planners

    registered = list(available_planners())
    planners = args.planners or registered
    unknown = [p for p in planners if p not in registered]
    if unknown:
        print(
            f"lfd eval: unknown planner(s) {', '.join(unknown)}; "
            f"available: {', '.join(registered)}",
            file=sys.stderr,
        )
        return 2
    if args.n_demos < 3:
        print("lfd eval: --n-demos must be at least 3 (leave-one-out on 2+)", file=sys.stderr)
        return 2
    params = parse_params(args.param, planners)
    problem = check_outputs_and_params(args, planners, params)
    if problem is not None:
        print(f"lfd eval: {problem}", file=sys.stderr)
        return 2

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    started = time.perf_counter()
    try:
        datasets, source = load_datasets(args)
    except (OSError, ValueError) as exc:
        print(f"lfd eval: {exc}", file=sys.stderr)
        return 2
    if not datasets:
        print("lfd eval: no demonstrations of the requested tasks", file=sys.stderr)
        return 2
    for task, demos in datasets.items():
        if len(demos) < 3:
            print(
                f"lfd eval: {task}: {len(demos)} demonstration(s); leave-one-out needs at least 3",
                file=sys.stderr,
            )
            return 2
    results, artefacts = evaluate_tasks(datasets, planners, params, progress)
    letters_dir = None
    if args.letters == "auto":
        letters_dir = default_letters_dir()
    elif args.letters != "none":
        letters_dir = Path(args.letters)
        if not letters_dir.is_dir():
            print(f"lfd eval: --letters {letters_dir}: no such folder", file=sys.stderr)
            return 2
    letters = (
        evaluate_letters(letters_dir, args.letter_names, planners, params, progress)
        if letters_dir
        else {}
    )
    residuals = {}
    if not args.sessions:
        from sim.tasks import affine_residual

        residuals = {task: affine_residual(task, args.n_demos, args.seed) for task in datasets}
    payload = {
        "source": source,
        "affine_residual": residuals,
        "n_demos": {task: len(demos) for task, demos in datasets.items()},
        "seed": args.seed,
        "planners": planners,
        "params": params,
        "tasks": results,
        "letters": letters,
        "letters_dir": str(letters_dir) if letters_dir else None,
        "wall_s": time.perf_counter() - started,
    }
    wrote = write_outputs(args, payload, artefacts, params) if args.out is not None else None
    # the files first: a reader of stdout that goes away (``lfd eval | head``) loses nothing
    print(task_table(results))
    print()
    print(tuning_table(results))

    if residuals:
        print()
        print(residual_table(residuals))
    if letters:
        print()
        print(letters_table(letters))
    if wrote is not None:
        print(f"\n{wrote}")
    return 0


def write_outputs(
    args: argparse.Namespace, payload: dict[str, Any], artefacts: Any, params: dict[str, Any]
) -> str:
    """Write eval.json, the report, the figures and the Rerun file; return what was written."""
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "eval.json").write_text(json.dumps(payload, indent=2, default=float))
    figures: list[Path] = []
    if not args.no_figures:
        from sim.figures import write_figures

        figures = write_figures(args.out, artefacts, params)
    report = write_report(args.out, payload, figures)
    from sim.eval_rerun import write_rrd

    rrd = write_rrd(args.out, artefacts, params)
    return f"wrote {args.out / 'eval.json'}, {report}, {rrd} and {len(figures)} figure(s)"
