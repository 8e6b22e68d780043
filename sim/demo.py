"""``lfd demo``: the whole pipeline on the built-in default, every box its own process.

For each task (``--tasks``, default all three):

1. **record** ``--demos`` (9) demonstrations by teleoperation: ``configs/record.toml``
   (master emulator, interpolator, PyBullet slave, recorder) into ``OUT/sessions/TASK``;
2. **learn** the task's model from the recordings (``configs/learn.toml``: dtw_lwr) into
   ``OUT/models/TASK.npz``;
3. **execute** the task autonomously from ``--executions`` (5) new initial conditions drawn
   inside the demonstrations' coverage: ``configs/run.toml`` (planner node serving the model,
   executive, interpolator in trajectory mode, slave, recorder), each execution recorded
   beside the demonstrations (``execution_NNN.mcap``). A fault of the slave or the
   interpolator (a watchdog tripped by a stall of a loaded machine) aborts that execution;
   the executive then resets and goes on with the next one (``--reset-after-fault`` of
   ``lfd run``).

Meanwhile the offline evaluation (``lfd eval``, the paper's Sec. IV-A on generated
demonstrations) runs as a separate low-priority process (``nice``) and writes ``OUT/eval``.
At the end: the table of the executions' outcomes, ``OUT/demo.json`` and ``OUT/demo.png``
(planned against measured paths). Progress lines give the stage, the demonstration or
execution k of n and the elapsed time.

Exit code 0 when every stage ran (an execution that failed or was stopped is a result, in
the table); 1 when recording a task or the offline evaluation failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from runtime.cli.clock import add_clock_arguments, clock_line

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEMO_DONE = re.compile(r"demo (\d+)/(\d+) (done|aborted)")
EXEC_DONE = re.compile(r"execution (\d+)/(\d+) (\w+): (.*)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd demo``."""
    from sim.tasks import TASKS

    parser.add_argument("--out", type=Path, default=Path("out") / "demo", help="output folder")
    parser.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument("--demos", type=int, default=9, help="demonstrations per task")
    parser.add_argument("--executions", type=int, default=5, help="autonomous executions per task")
    parser.add_argument("--seed", type=int, default=0, help="seed of the surgeon and of the ICs")
    parser.add_argument("--no-eval", action="store_true", help="skip the offline evaluation")
    parser.add_argument("--record-config", type=Path, default=CONFIGS / "record.toml")
    parser.add_argument("--run-config", type=Path, default=CONFIGS / "run.toml")
    parser.add_argument("--verbose", action="store_true", help="echo every node's output")
    add_clock_arguments(parser, "sim")


class Clock:
    """Elapsed time since the start, for the progress lines; the simulated time per stage."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.stages: dict[str, dict[str, float]] = {}

    def add_sim(self, stage: str, launch_dir: Path) -> None:
        """Add a launch's simulated and wall time (its clock owner's ``sim.*`` gauges)."""
        try:
            nodes = json.loads((launch_dir / "summary.json").read_text())["nodes"]
        except (OSError, ValueError, KeyError):
            return
        owner = max((n.get("stats") or {} for n in nodes), key=lambda s: s.get("sim.ticks", 0))
        if "sim.time_s" not in owner:
            return
        row = self.stages.setdefault(stage, {"simulated_s": 0.0, "wall_s": 0.0})
        row["simulated_s"] += float(owner["sim.time_s"])
        row["wall_s"] += float(owner["sim.wall_s"])
        row["realtime_factor"] = row["simulated_s"] / row["wall_s"] if row["wall_s"] else 0.0

    def say_factor(self, stage: str) -> None:
        """The stage's achieved realtime factor, in simulated time."""
        row = self.stages.get(stage)
        if row:
            self.say(
                stage,
                f"realtime factor {row['realtime_factor']:.2f} ({row['simulated_s']:.1f} s "
                f"simulated in {row['wall_s']:.1f} s)",
            )

    def say(self, stage: str, text: str) -> None:
        """Print one progress line: ``[mm:ss] stage: text``."""
        s = int(time.monotonic() - self.t0)
        print(f"[{s // 60:02d}:{s % 60:02d}] {stage}: {text}", flush=True)


class _Lines:
    """Turn the nodes' log lines into progress lines (and keep every problem)."""

    def __init__(self, clock: Clock, stage: str, verbose: bool) -> None:
        self.clock, self.stage, self.verbose = clock, stage, verbose
        self.finished = False  # after the last one: the shutdown's warnings are expected

    def __call__(self, name: str, line: str) -> bool:
        if name == "master" and (m := DEMO_DONE.search(line)):
            k, n, what = m.groups()
            self.clock.say(self.stage, f"demonstration {k} of {n} {what}")
            self.finished = k == n
        elif name == "executive" and (m := EXEC_DONE.search(line)):
            k, n, what, rest = m.groups()
            self.clock.say(self.stage, f"execution {k} of {n} {what}: {rest}")
            self.finished = k == n
        # Errors, and the executive's warnings (limits, stops); a loaded machine makes the
        # teleoperation chain warn often (stale input, a watchdog retried): see the logs.
        problem = " ERROR " in line or (name == "executive" and " WARNING " in line)
        return self.verbose or (problem and not self.finished)


def record(task: str, args: argparse.Namespace, clock: Clock) -> int:
    """Stage 1: record the demonstrations of ``task``."""
    from runtime.launch.config import load_config
    from sim import record as rec
    from sim.run import launch

    sessions = args.out / "sessions" / task
    opts = argparse.Namespace(
        task=task, demos=args.demos, out=sessions, seed=args.seed, speed=1.0, overrides=[],
        retries=2, clock=args.clock, realtime_factor=args.realtime_factor,
    )  # fmt: skip
    launch_dir = (args.out / "launch" / f"record-{task}").resolve()
    sets = [f'system.output="{launch_dir}"']
    sets += ["master.pause_s=0.3", "master.placement_s=0.5", "master.start_delay_s=0.3"]
    # A loaded machine stalls processes for a few hundred ms: a longer watchdog, more retries.
    sets += ["slave.watchdog_s=0.5", "master.fault_retries=5", "master.placement_timeout_s=10"]
    stage = f"record {task}"

    def launch_once(only: list[int] | None) -> int:
        config = load_config(args.record_config, [*rec.overrides(opts, only), *sets])
        code = launch(config, _Lines(clock, stage, args.verbose), quiet=True)
        clock.add_sim(stage, config.system.output)
        return code

    clock.say(stage, f"{args.demos} demonstrations through the master emulator")
    # As lfd record: a demonstration recorded incomplete is recorded again (2 more rounds).
    code, todo = rec.record_until_complete(opts, launch_once, lambda text: clock.say(stage, text))
    clock.say_factor(stage)
    return code if code != 0 or not todo else 1


def learn(task: str, args: argparse.Namespace, clock: Clock) -> Path:
    """Stage 2: learn the task's model from its recordings."""
    from runtime.cli import learn as lrn

    model = args.out / "models" / f"{task}.npz"
    parser = argparse.ArgumentParser(prog="lfd learn")
    lrn.add_arguments(parser)  # every option of lfd learn, with its default
    opts = parser.parse_args(
        [str(args.out / "sessions" / task), "--config", str(CONFIGS / "learn.toml"),
         "--out", str(model), "--task", task]
    )  # fmt: skip
    clock.say(f"learn {task}", "fitting the model on the recorded demonstrations")
    if lrn.run(opts) != 0:
        raise RuntimeError(f"lfd learn failed on {opts.sessions}")
    return model


def execute(task: str, model: Path, args: argparse.Namespace, clock: Clock) -> list[dict]:
    """Stage 3: the autonomous executions; their rows."""
    from runtime.launch.config import load_config
    from sim import run as runner
    from sim.execution_report import load_executions

    opts = argparse.Namespace(
        task=task, model=model, initial=[], random=args.executions, seed=args.seed + 1,
        out=args.out / "run" / task, sessions=args.out / "sessions" / task, overrides=[],
        reset_after_fault=True, clock=args.clock, realtime_factor=args.realtime_factor,
    )  # fmt: skip
    ics, shortest = runner.model_facts(model)
    wanted = runner.initial_conditions(opts, ics)
    config = load_config(args.run_config, runner.overrides(opts, wanted, shortest))
    results = config.system.output / "executions.json"
    results.unlink(missing_ok=True)
    stage = f"execute {task}"
    clock.say(stage, f"{len(wanted)} autonomous executions")
    runner.launch(config, _Lines(clock, stage, args.verbose), quiet=True)
    clock.add_sim(stage, config.system.output)
    clock.say_factor(stage)
    executions = load_executions(results)
    return executions if executions else [{"task": task, "index": 0, "outcome": "failed"}]


def start_eval(args: argparse.Namespace) -> subprocess.Popen | None:
    """The offline evaluation as a low-priority process (its output in OUT/eval/eval.log)."""
    if args.no_eval:
        return None
    out = args.out / "eval"
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "eval.log").open("w")
    cmd = [sys.executable, "-m", "runtime.cli.main", "eval", "--tasks", *args.tasks]
    cmd += ["--out", str(out)]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=_idle_priority)


def _idle_priority() -> None:
    """The evaluation's priority: nice 19 and, where Linux has it, SCHED_IDLE, so that it
    runs only on a core the pipeline leaves idle. In simulated time the pipeline's processes
    take every core they are given (they wait on each other, not on the wall clock): beside
    them, a nice-19 evaluation still took 70 s of the demo's 3 min 43 s."""
    os.nice(19)
    if hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def run(args: argparse.Namespace) -> int:
    """``lfd demo``: record, learn, execute per task; evaluation beside it; the table."""
    from sim.execution_report import figure, format_summary, format_table, rows, summary

    print(clock_line("demo", args), flush=True)
    clock = Clock()
    args.out.mkdir(parents=True, exist_ok=True)
    evaluation = start_eval(args)
    clock.say("demo", f"tasks {', '.join(args.tasks)} into {args.out}")
    executions: list[dict[str, Any]] = []
    code = 0
    try:
        for task in args.tasks:
            if record(task, args, clock) != 0:
                clock.say(f"record {task}", "FAILED (see the logs under OUT/launch)")
                code = 1
                continue
            model = learn(task, args, clock)
            executions += execute(task, model, args, clock)
    finally:
        if evaluation is not None:
            clock.say("eval", "waiting for the offline evaluation")
            code = max(code, _finish_eval(evaluation, args, clock))
    table = rows(executions)
    print(format_table(table))
    per_task = summary(table)
    print(format_summary(per_task))
    data = {
        "executions": table,
        "summary": per_task,
        "elapsed_s": time.monotonic() - clock.t0,
        "clock": {"mode": args.clock, "stages": clock.stages},
    }
    (args.out / "demo.json").write_text(json.dumps(data, indent=1))
    figure(executions, args.out / "demo.png")
    clock.say("demo", f"done: {args.out}/demo.json, demo.png, eval/")
    # An execution that failed or was stopped (a fault is a safety stop) is a result, in the
    # table and demo.json; the exit code says whether every stage of the pipeline ran.
    return code


def _finish_eval(evaluation: subprocess.Popen, args: argparse.Namespace, clock: Clock) -> int:
    try:
        rc = evaluation.wait(timeout=600)
    except subprocess.TimeoutExpired:
        evaluation.kill()
        rc = -9
    report = args.out / "eval" / "report.md"
    clock.say("eval", f"{'written ' + str(report) if rc == 0 else f'FAILED (exit {rc})'}")
    return 0 if rc == 0 else 1
