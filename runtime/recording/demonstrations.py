"""Demonstrations from recorded sessions: the slave's measured tips between demo_start and demo_end.

As in the paper, the planner learns the slave's recorded trajectories: each demonstration is
built from the slave's measured tip positions (``SlaveState`` on
``{prefix}/slave/{arm}/measured_cp``) between the demonstration's start and end, and its
initial condition is the measured left tip minus the measured right tip at the start
(eq. 12). Which arms are learned (eqs. 13-14: the right one, or right then left) comes from
the ``arms`` entry of the demonstration's ``detail`` (written by the master emulator), or
from ``--arms``.

``lfd learn DIR --planner NAME --out MODEL`` fits and saves the planner (``MODEL.npz``, with
the training sessions in its header).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from runtime.planning import Demonstration, PlanningError

ARMS = ("right", "left")
LEARNED_KEYS = ("slave/*/measured_cp", "session/event")
"""The streams (relative to the prefix) a demonstration is built from: a sequence gap in one
of them makes the recorder mark the demonstration ``incomplete``."""
_log = logging.getLogger(__name__)


class SessionDataError(PlanningError):
    """A recorded session cannot give a demonstration (the message names the file)."""


def learned_arms(metadata: dict[str, Any], default: Sequence[str] | None = None) -> list[str]:
    """The arms a recorded demonstration teaches: ``detail.arms``, else ``default``, else right."""
    detail = metadata.get("detail")
    if isinstance(detail, str) and detail.startswith("{"):
        try:
            arms = json.loads(detail).get("arms")
        except json.JSONDecodeError:
            arms = None
        if isinstance(arms, list) and arms and all(a in ARMS for a in arms):
            return list(arms)
    return list(default or ["right"])


def _arm_track(
    session: Any, prefix: str, arm: str, since_ns: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Times (s, from the slave's own stamps) and measured tips (n, 3) of one arm; states
    stamped before ``since_ns`` (the demo_start event) are left out: on a loaded machine
    they can be delivered, and so recorded, after the event."""
    key = f"{prefix}/slave/{arm}/measured_cp"
    stamps, tips = [], []
    for rec in session.decoded(key):
        if since_ns is not None and rec.message.stamp_ns < since_ns:
            continue
        stamps.append(rec.message.stamp_ns)
        tips.append(rec.message.position)
    if len(stamps) < 2:
        raise SessionDataError(
            f"{session.path}: {len(stamps)} measured state(s) of the {arm} arm on {key}; "
            "was the slave's measured_cp recorded?"
        )
    order = np.argsort(stamps, kind="stable")
    t = np.asarray(stamps, dtype=np.int64)[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # one sample per stamp
    return t[keep] * 1e-9, np.asarray(tips)[order][keep]


def demonstration_from_session(session: Any, arms: Sequence[str] | None = None) -> Demonstration:
    """Build the demonstration of one recorded session.

    Parameters
    ----------
    session : RecordedSession
        One demonstration's recording (:func:`runtime.recording.read_session`).
    arms : list of str, optional
        Learned arms; default from the recording's metadata (``detail.arms``), else right.

    Returns
    -------
    Demonstration
        ``t`` of shape (T,) in seconds from the first measured state, ``states`` of shape
        (T, 3 * len(arms)) (right tip, then left tip when learned), ``initial_condition``
        of shape (3,): measured left tip minus right tip at the start (eq. 12).
    """
    meta = session.metadata
    prefix = meta.get("prefix") or "lfd"
    arms = list(arms) if arms else learned_arms(meta)
    since = meta.get("event_stamp_ns")
    since = int(since) if isinstance(since, int | float) else None
    t_right, right = _arm_track(session, prefix, "right", since)
    t_left, left = _arm_track(session, prefix, "left", since)
    # Both arms on the right arm's timestamps (the slave publishes them in the same tick).
    left_on_right = np.column_stack([np.interp(t_right, t_left, left[:, k]) for k in range(3)])
    tracks = {"right": right, "left": left_on_right}
    states = np.hstack([tracks[a] for a in arms])
    return Demonstration(
        t=t_right - t_right[0],
        states=states,
        initial_condition=left_on_right[0] - right[0],
        metadata={
            "name": f"{Path(session.path).name}",
            "source": str(session.path),
            "task": meta.get("task", ""),
            "demo_index": meta.get("demo_index"),
            "arms": arms,
            "right_tip_start": right[0].tolist(),
            "left_tip_start": left_on_right[0].tolist(),
            "recorded_initial_condition": meta.get("initial_condition"),
        },
    )


def _missing(session: Any) -> str:
    """What an incomplete recording misses, in words."""
    missing = session.end_metadata.get("missing")
    if isinstance(missing, list) and missing:
        return "; ".join(map(str, missing))
    return "recovered after a crash, no end record" if session.recovered else "no detail"


def load_recorded_demonstrations(
    folder: str | Path,
    arms: Sequence[str] | None = None,
    task: str | None = None,
    *,
    allow_incomplete: bool = False,
) -> list[Demonstration]:
    """Every completed demonstration recorded in ``folder`` (sorted by file name).

    Sessions whose outcome is not ``completed`` (aborted, interrupted, recovered after a
    crash without an end record) are left out with a logged warning, as are sessions of
    another task when ``task`` is given. An ``incomplete`` one (the recorder saw messages
    lost on a learned stream, or stalled: its ``lfd.session_end`` says what is ``missing``)
    is left out with a warning naming what it misses, unless ``allow_incomplete``.

    Raises
    ------
    SessionDataError
        When no usable demonstration is found, or a session has no measured states.
    """
    from runtime.recording.reader import list_sessions

    demos: list[Demonstration] = []
    for session in list_sessions(folder):
        meta = session.metadata
        if meta.get("mode", "demo") != "demo":
            continue
        outcome = session.outcome
        if outcome == "incomplete" and allow_incomplete:
            _log.warning("using incomplete %s: %s", session.path, _missing(session))
        elif outcome == "incomplete":
            _log.warning(
                "skipping incomplete %s (%s; --allow-incomplete to use it)",
                session.path,
                _missing(session),
            )
            continue
        elif outcome != "completed":
            _log.warning("skipping %s (outcome %r, not completed)", session.path, outcome)
            continue
        if task is not None and meta.get("task") != task:
            continue
        demos.append(demonstration_from_session(session, arms))
    if not demos:
        raise SessionDataError(f"{folder}: no completed demonstration recordings (*.mcap)")
    return demos
