"""Loaders for real demonstration data sets stored as plain ``.npz`` arrays.

``letters2d``: human handwriting demonstrations of the letters A-Z (PbDlib "2Dletters", MIT
licence), one file ``<letter>.npz`` per letter with ``pos`` of shape (n_demos, T, 2) and
``t`` of shape (T,). See the README next to the files for the source.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from runtime.planning import Demonstration, PlanningError


class DatasetError(PlanningError):
    """A data-set file is missing a required array or holds arrays of the wrong shape."""


def letters_available(path: str | Path) -> list[str]:
    """The letters with a ``<letter>.npz`` file in the directory ``path``, sorted."""
    return sorted(p.stem for p in Path(path).glob("*.npz"))


def load_letters(path: str | Path, letter: str) -> list[Demonstration]:
    """Load the demonstrations of one letter of the letters2d set.

    Parameters
    ----------
    path : str or Path
        The letters2d directory (holding ``A.npz`` ... ``Z.npz``).
    letter : str
        The letter, e.g. ``"A"``.

    Returns
    -------
    demos : list of Demonstration
        One per demonstration: ``t`` of shape (T,) from the file, ``states`` of shape
        (T, 2) (the pen position, tablet units), ``initial_condition`` of shape (2,) (the
        start point ``states[0]``), metadata ``letter``, ``index``, ``name`` and ``source``.

    Raises
    ------
    FileNotFoundError
        When the directory or the letter's file is missing (listing the letters present).
    DatasetError
        When the file is not an ``.npz``, or an array is missing or has the wrong shape.
    PlanningError
        When a demonstration holds NaN/inf or non-increasing ``t`` (naming ``<file>[index]``).
    """
    directory = Path(path)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: letters2d directory not found")
    file = directory / f"{letter}.npz"
    if not file.is_file():
        present = ", ".join(letters_available(directory)) or "none"
        raise FileNotFoundError(f"{file}: no file for letter {letter!r} (present: {present})")
    pos, t, source = _read_arrays(file)
    demos = []
    for index in range(pos.shape[0]):
        name = f"{file.name}[{index}]"
        meta = {"letter": letter, "index": index, "name": name, "source": source}
        demos.append(
            Demonstration(t=t, states=pos[index], initial_condition=pos[index, 0], metadata=meta)
        )
    return demos


def _read_arrays(file: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """``pos`` (n_demos, T, D), ``t`` (T,) and the ``source`` string of one letter file."""
    try:
        data = np.load(file, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DatasetError(f"{file}: cannot read as .npz ({exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise DatasetError(f"{file}: a single .npy array, expected an .npz with pos and t")
    with data:
        missing = [key for key in ("pos", "t") if key not in data.files]
        if missing:
            raise DatasetError(f"{file}: missing array(s) {', '.join(missing)}")
        pos = np.asarray(data["pos"], dtype=np.float64)
        t = np.asarray(data["t"], dtype=np.float64)
        source = str(data["source"]) if "source" in data.files else ""
    if pos.ndim != 3 or pos.shape[0] < 1:
        raise DatasetError(f"{file}: pos must have shape (n_demos, T, D), got {pos.shape}")
    if t.ndim != 1 or t.shape[0] != pos.shape[1]:
        raise DatasetError(
            f"{file}: t must have shape ({pos.shape[1]},) to match pos {pos.shape}, got {t.shape}"
        )
    return pos, t, source
