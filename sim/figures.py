"""PNG figures of the evaluation, after the paper's Figs. 4, 5 and 6.

- Fig. 4: the demonstrations of a task and the reference trajectory learned from them.
- Fig. 5: the demonstrations against normalised time before and after DTW, with the
  reference as a thick red line.
- Fig. 6: planned trajectories against the held-out demonstrations from the same initial
  condition, with the left tip of the training demonstrations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from runtime.planning import Demonstration, get_planner
from runtime.planning.metrics import time_normalise

AXES = ("x", "y", "z")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def dtw_internals(
    demos: list[Demonstration], params: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Fit ``dtw_lwr`` on ``demos``; return the reference (N, D) and the time-normalised
    demonstrations (M, N, D)."""
    planner = get_planner("dtw_lwr", **params).fit(demos)
    d = demos[0].n_dims
    reference = np.asarray(planner.reference_)[:, :d]
    return reference, np.asarray(planner.normalised_)


def fig4(path: Path, task: str, demos: list[Demonstration], reference: np.ndarray) -> Path:
    """Demonstrations (coloured) and the reference trajectory (thick), right tip in 3-D."""
    plt = _pyplot()
    fig = plt.figure(figsize=(11, 5))
    for col, (title, with_ref) in enumerate(
        (("(a) demonstrations", False), ("(b) reference", True))
    ):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        for j, demo in enumerate(demos):
            s = demo.states * 1e3
            ax.plot(
                s[:, 0],
                s[:, 1],
                s[:, 2],
                lw=0.8,
                alpha=0.35 if with_ref else 0.9,
                color=plt.cm.viridis(j / max(1, len(demos) - 1)),
            )
        if with_ref:
            r = reference * 1e3
            ax.plot(r[:, 0], r[:, 1], r[:, 2], lw=3, color="gold", label="reference")
            ax.legend(loc="upper left")
        ax.set_title(f"{task}: {title}")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig5(
    path: Path,
    task: str,
    demos: list[Demonstration],
    reference: np.ndarray,
    normalised: np.ndarray,
) -> Path:
    """Right-tip coordinates against normalised time before (uniform) and after DTW."""
    plt = _pyplot()
    n = reference.shape[0]
    before = np.stack([time_normalise(d.t, d.states, n) for d in demos])
    s = np.linspace(0.0, 1.0, n)
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    for k in range(3):
        for col, data in enumerate((before, normalised)):
            ax = axes[k, col]
            for j in range(data.shape[0]):
                ax.plot(s, data[j, :, k] * 1e3, lw=0.8, alpha=0.7)
            ax.plot(s, reference[:, k] * 1e3, lw=2.5, color="red")
            ax.set_ylabel(f"{AXES[k]} (mm)")
            if k == 0:
                ax.set_title(f"{task}: " + ("(a) before DTW" if col == 0 else "(b) after DTW"))
    for ax in axes[-1]:
        ax.set_xlabel("normalised time")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig6(
    path: Path,
    task: str,
    demos: list[Demonstration],
    plans: list[Any],
    planner: str,
    n_examples: int = 3,
) -> Path:
    """Planned (green) against held-out demonstrations (red) for a few held-out trials."""
    plt = _pyplot()
    picks = [j for j, p in enumerate(plans) if p is not None][:n_examples]
    fig = plt.figure(figsize=(4.2 * max(1, len(picks)), 4.6))
    for col, j in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), col + 1, projection="3d")
        held = demos[j].states * 1e3
        plan = plans[j].states * 1e3
        ax.plot(held[:, 0], held[:, 1], held[:, 2], color="red", lw=1.2, label="held-out demo")
        ax.plot(plan[:, 0], plan[:, 1], plan[:, 2], color="green", lw=1.8, label=planner)
        lefts = (
            np.array(
                [
                    d.metadata.get("left_tip_start", [np.nan] * 3)
                    for i, d in enumerate(demos)
                    if i != j
                ]
            )
            * 1e3
        )
        ax.scatter(lefts[:, 0], lefts[:, 1], lefts[:, 2], color="0.6", s=14, label="left tips")
        ax.set_title(f"{task}: held out #{j}")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        if col == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(out: Path, artefacts: dict[str, Any], params: dict[str, Any]) -> list[Path]:
    """Write Figs. 4-6 for every evaluated task; returns the files written."""
    written: list[Path] = []
    for task, art in artefacts.items():
        demos = art["demos"]
        if "dtw_lwr" in art["plans"]:
            reference, normalised = dtw_internals(demos, params.get("dtw_lwr", {}))
            written.append(fig4(out / f"fig4_{task}.png", task, demos, reference))
            written.append(fig5(out / f"fig5_{task}.png", task, demos, reference, normalised))
        for name, plans in art["plans"].items():
            written.append(fig6(out / f"fig6_{task}_{name}.png", task, demos, plans, name))
    return written
