"""The letters2d loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.planning import PlanningError
from runtime.planning.datasets import DatasetError, letters_available, load_letters

REPO_COPY = Path(__file__).resolve().parents[1] / "data" / "letters2d"


def test_load_letter(letters_dir: Path) -> None:
    demos = load_letters(letters_dir, "S")
    with np.load(letters_dir / "S.npz", allow_pickle=False) as data:
        pos, t = data["pos"], data["t"]
    assert len(demos) == pos.shape[0] >= 10
    for j, demo in enumerate(demos):
        np.testing.assert_array_equal(demo.states, pos[j])
        np.testing.assert_array_equal(demo.t, t)
        np.testing.assert_array_equal(demo.initial_condition, pos[j, 0])
        assert demo.metadata["letter"] == "S" and demo.metadata["index"] == j
    assert "2Dletters/S.mat" in demos[0].metadata["source"]


def test_repository_copy_has_all_26_letters_and_readme() -> None:
    assert letters_available(REPO_COPY) == [chr(c) for c in range(ord("A"), ord("Z") + 1)]
    assert "MIT" in (REPO_COPY / "README.md").read_text()
    assert len(load_letters(REPO_COPY, "G")) >= 10


def test_missing_letter_lists_present_ones(tmp_path: Path) -> None:
    np.savez(tmp_path / "B.npz", pos=np.zeros((2, 3, 2)), t=np.arange(3.0))
    with pytest.raises(FileNotFoundError, match=r"no file for letter 'Q' \(present: B\)"):
        load_letters(tmp_path, "Q")
    with pytest.raises(FileNotFoundError, match="directory not found"):
        load_letters(tmp_path / "nowhere", "A")


def _write(path: Path, **arrays: np.ndarray) -> Path:
    np.savez(path / "X.npz", **arrays)
    return path


@pytest.mark.parametrize(
    ("arrays", "match"),
    [
        ({"t": np.arange(3.0)}, "missing array.*pos"),
        ({"pos": np.zeros((3, 2))}, r"missing array\(s\) t"),
        ({"pos": np.zeros((3, 2)), "t": np.arange(3.0)}, r"pos must have shape \(n_demos, T, D\)"),
        ({"pos": np.zeros((1, 4, 2)), "t": np.arange(3.0)}, r"t must have shape \(4,\)"),
    ],
)
def test_bad_arrays(tmp_path: Path, arrays: dict[str, np.ndarray], match: str) -> None:
    with pytest.raises(DatasetError, match=rf"X\.npz: {match}"):
        load_letters(_write(tmp_path, **arrays), "X")


def test_nan_names_file_and_demo(tmp_path: Path) -> None:
    pos = np.zeros((3, 4, 2))
    pos[1, 2, 0] = np.nan
    with pytest.raises(PlanningError, match=r"X\.npz\[1\]\.states: 1 NaN"):
        load_letters(_write(tmp_path, pos=pos, t=np.arange(4.0)), "X")


def test_not_an_npz(tmp_path: Path) -> None:
    (tmp_path / "X.npz").write_text("not numpy")
    with pytest.raises(DatasetError, match=r"X\.npz: cannot read"):
        load_letters(tmp_path, "X")
