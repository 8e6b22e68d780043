"""Dynamic time warping with the slope-constrained step pattern of eq. 6 (Osa et al.).

The accumulated cost (0-based indices, eq. 6)::

    D(0, 0) = c(x_0, y_0)
    D(n, m) = min{D(n-1, m-1), D(n-2, m-1), D(n-1, m-2)} + c(x_n, y_m)

is minimised from (0, 0) to (N-1, M-1); the local cost of every cell on the path is added
once, at the cell the step reaches, so the total is eq. 5: the sum of ``c`` along the path.
Every step moves both indices forward (by (1, 1), (2, 1) or (1, 2)), so the path is strictly
increasing in both coordinates and the slope is bounded within 1/2..2: two sequences can be
aligned only when ``(M-1)/(N-1)`` lies within 1/2..2.

Row ``n`` depends only on rows ``n-1`` and ``n-2``, so each row is a few vectorised numpy
operations over the band of cells reachable from (0, 0) that can still reach (N-1, M-1).
Ties go to the first candidate in the order (1, 1), (2, 1), (1, 2). :func:`dtw_batch` runs
B pairs of equal lengths through the same rows together (Algorithm 1 aligns M demonstrations
resampled to N samples against the reference in one batch).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from runtime.planning import PlanningError

METRICS = ("euclidean", "sqeuclidean", "cityblock")
"""Names of the local cost functions c(x_n, y_m) accepted by :func:`dtw`."""

STEPS = ((1, 1), (2, 1), (1, 2))
"""The steps (dn, dm) of eq. 6, in tie-breaking order."""

_PAD_LEFT = 2  # inf cells left of each stored row band (reads reach m - 2)
_PAD_RIGHT = 3  # inf cells right of it (row n-2 is read up to hi_n - 1 <= hi_{n-2} + 3)
_BLOCK_ROWS = 32  # rows per block when evaluating local costs


def _as_sequence(values: object, name: str) -> np.ndarray:
    """Return ``values`` as a finite float array of shape (n, d)."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"dtw: {name} is not a numeric array ({exc})") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise PlanningError(f"dtw: {name} must have shape (n,) or (n, d), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise PlanningError(f"dtw: {name} holds NaN or infinite values")
    return arr


def check_alignable(n: int, m: int, what: str = "dtw") -> None:
    """Raise unless sequences of lengths ``n`` and ``m`` can be aligned under eq. 6.

    Raises
    ------
    PlanningError
        When the length ratio ``(m-1)/(n-1)`` lies outside 1/2..2 (or one length is 1 and
        the other is not).
    """
    if (m - 1) <= 2 * (n - 1) and (n - 1) <= 2 * (m - 1):
        return
    ratio = (m - 1) / (n - 1) if n > 1 else float("inf")
    raise PlanningError(
        f"{what}: sequences of lengths {n} and {m} cannot be aligned with the steps (1,1), "
        f"(2,1), (1,2) of eq. 6: the ratio (m-1)/(n-1) = {ratio:.3g} must lie within 1/2..2"
    )


def band(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The cells of each row that lie on some warping path of eq. 6.

    Parameters
    ----------
    n, m : int
        Lengths of the two sequences (alignable, see :func:`check_alignable`).

    Returns
    -------
    lo, hi : ndarray of shape (n,)
        Row ``i`` can only hold path cells ``lo[i] <= j <= hi[i]``: reachable from (0, 0)
        (``i/2 <= j <= 2 i``) and able to reach (n-1, m-1).
    """
    i = np.arange(n)
    rest = n - 1 - i
    lo = np.maximum((i + 1) // 2, m - 1 - 2 * rest)
    hi = np.minimum(2 * i, m - 1 - (rest + 1) // 2)
    return lo, hi


def _cost_block(xb: np.ndarray, yt: np.ndarray, metric: str) -> np.ndarray:
    """Local costs c(x_n, y_m) of shape (B, rows, cols) for a batch of B pairs: ``xb`` of
    shape (B, rows, d), ``yt`` the y's transposed, (B, d, cols)."""
    if metric == "cityblock" or xb.shape[2] == 1:
        acc = np.abs(xb[:, :, 0, None] - yt[:, None, 0])
        for k in range(1, xb.shape[2]):
            acc += np.abs(xb[:, :, k, None] - yt[:, None, k])
        if metric == "sqeuclidean":
            acc *= acc
        return acc
    acc = xb[:, :, 0, None] - yt[:, None, 0]
    acc *= acc
    for k in range(1, xb.shape[2]):
        diff = xb[:, :, k, None] - yt[:, None, k]
        diff *= diff
        acc += diff
    if metric == "euclidean":
        np.sqrt(acc, out=acc)
    return acc


def _accumulate(
    x: np.ndarray, y: np.ndarray, metric: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fill the band of the accumulated cost D of eq. 6, row by row, for B pairs at once.

    Parameters
    ----------
    x : ndarray of shape (B, n, d)
    y : ndarray of shape (B, m, d)

    Returns
    -------
    flat : ndarray of shape (B, L)
        Every row's band of D, padded with inf (row ``i`` starts at ``offsets[i]``).
    offsets : ndarray of shape (n,)
        Where row ``i``'s padded band starts in ``flat``.
    lo, hi : ndarray of shape (n,)
        The band of each row (see :func:`band`).
    """
    n, m = x.shape[1], y.shape[1]
    lo, hi = band(n, m)
    widths = hi - lo + 1 + _PAD_LEFT + _PAD_RIGHT
    offsets = np.zeros(n, dtype=np.int64)
    np.cumsum(widths[:-1], out=offsets[1:])
    flat = np.full((x.shape[0], int(offsets[-1] + widths[-1])), np.inf)
    lo_l, hi_l, off_l = lo.tolist(), hi.tolist(), offsets.tolist()
    minimum, add = np.minimum, np.add
    yt = np.ascontiguousarray(y.transpose(0, 2, 1))  # (B, d, m): contiguous cost columns
    for b0 in range(0, n, _BLOCK_ROWS):
        b1 = min(b0 + _BLOCK_ROWS, n)
        c_lo = lo_l[b0]
        costs = _cost_block(x[:, b0:b1], yt[:, :, c_lo : hi_l[b1 - 1] + 1], metric)
        for i in range(b0, b1):
            a, z = lo_l[i], hi_l[i]
            start = off_l[i] + _PAD_LEFT
            row_cost = costs[:, i - b0, a - c_lo : z - c_lo + 1]
            if i == 0:
                flat[:, start] = row_cost[:, 0]
                continue
            # D(i-1, j-1) and D(i-1, j-2) from row i-1, D(i-2, j-1) from row i-2.
            p1 = off_l[i - 1] + _PAD_LEFT - lo_l[i - 1]
            best = minimum(flat[:, p1 + a - 1 : p1 + z], flat[:, p1 + a - 2 : p1 + z - 1])
            if i >= 2:
                p2 = off_l[i - 2] + _PAD_LEFT - lo_l[i - 2]
                minimum(best, flat[:, p2 + a - 1 : p2 + z], out=best)
            add(best, row_cost, out=flat[:, start : start + z - a + 1])
    return flat, offsets, lo, hi


def _backtrack(flat: np.ndarray, offsets: np.ndarray, lo: np.ndarray, n: int, m: int) -> np.ndarray:
    """The optimal path from (n-1, m-1) back to (0, 0), ties as in the forward pass."""
    base = (offsets + _PAD_LEFT - lo).tolist()  # cell (i, j) is flat[base[i] + j]
    values = memoryview(flat)  # cheap scalar reads, no copy of the band
    inf = float("inf")
    i, j = n - 1, m - 1
    path = [(i, j)]
    while i > 0:
        diag = values[base[i - 1] + j - 1]
        skip_x = values[base[i - 2] + j - 1] if i >= 2 else inf
        skip_y = values[base[i - 1] + j - 2]
        # Same order as the forward minimum: (1,1), then (2,1), then (1,2).
        if diag <= skip_x and diag <= skip_y:
            i, j = i - 1, j - 1
        elif skip_x <= skip_y:
            i, j = i - 2, j - 1
        else:
            i, j = i - 1, j - 2
        path.append((i, j))
    return np.array(path[::-1], dtype=np.int64)


def dtw(x: object, y: object, metric: str = "euclidean") -> tuple[float, np.ndarray]:
    """Align two sequences with the step pattern of eq. 6 and return cost and path.

    Parameters
    ----------
    x : array-like of shape (n,) or (n, d)
        First sequence (the reference in Algorithm 1); rows are samples.
    y : array-like of shape (m,) or (m, d)
        Second sequence, of the same dimension d.
    metric : {"euclidean", "sqeuclidean", "cityblock"}
        Local cost c(x_n, y_m) between two samples.

    Returns
    -------
    total_cost : float
        c_p(X, Y) of eq. 5: the sum of the local costs along the optimal path.
    path : ndarray of shape (L, 2), dtype int64
        Index pairs (n_l, m_l) from (0, 0) to (n-1, m-1); consecutive pairs differ by one
        of the steps (1, 1), (2, 1), (1, 2).

    Raises
    ------
    PlanningError
        For non-finite or mis-shaped input, mismatched dimensions, an unknown metric, or
        lengths whose ratio lies outside 1/2..2 (no path of eq. 6 exists).
    """
    if metric not in METRICS:
        raise PlanningError(f"dtw: unknown metric {metric!r}; choose one of {', '.join(METRICS)}")
    xs, ys = _as_sequence(x, "x"), _as_sequence(y, "y")
    if xs.shape[1] != ys.shape[1]:
        raise PlanningError(f"dtw: x has dimension {xs.shape[1]} but y has dimension {ys.shape[1]}")
    n, m = xs.shape[0], ys.shape[0]
    check_alignable(n, m)
    flat, offsets, lo, _ = _accumulate(xs[None], ys[None], metric)
    total = float(flat[0, offsets[-1] + _PAD_LEFT + (m - 1 - lo[-1])])
    return total, _backtrack(flat[0], offsets, lo, n, m)


def dtw_batch(
    xs: np.ndarray, ys: np.ndarray, metric: str = "euclidean"
) -> tuple[np.ndarray, list[np.ndarray]]:
    """:func:`dtw` of B pairs of equal lengths at once (the same costs and paths).

    Each row of eq. 6 is then a few numpy operations over all B pairs instead of one pair,
    so aligning M demonstrations resampled to N samples costs about one alignment's Python
    overhead instead of M.

    Parameters
    ----------
    xs : ndarray of shape (B, n, d)
    ys : ndarray of shape (B, m, d)
    metric : {"euclidean", "sqeuclidean", "cityblock"}

    Returns
    -------
    costs : ndarray of shape (B,)
    paths : list of B ndarrays of shape (L_b, 2), dtype int64

    Raises
    ------
    PlanningError
        As :func:`dtw`, and for batches of different sizes or shapes.
    """
    if metric not in METRICS:
        raise PlanningError(f"dtw: unknown metric {metric!r}; choose one of {', '.join(METRICS)}")
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    if xs.ndim != 3 or ys.ndim != 3 or xs.shape[0] != ys.shape[0] or xs.shape[2] != ys.shape[2]:
        raise PlanningError(
            f"dtw_batch: expected xs (B, n, d) and ys (B, m, d), got {xs.shape} and {ys.shape}"
        )
    if min(xs.shape) == 0 or min(ys.shape) == 0:
        raise PlanningError(f"dtw_batch: empty input, {xs.shape} and {ys.shape}")
    if not (np.isfinite(xs).all() and np.isfinite(ys).all()):
        raise PlanningError("dtw_batch: NaN or infinite values")
    n, m = xs.shape[1], ys.shape[1]
    check_alignable(n, m)
    flat, offsets, lo, _ = _accumulate(xs, ys, metric)
    costs = flat[:, offsets[-1] + _PAD_LEFT + (m - 1 - lo[-1])].copy()
    return costs, [_backtrack(row, offsets, lo, n, m) for row in flat]


def local_cost(metric: str) -> Callable[[np.ndarray, np.ndarray], float]:
    """The local cost c(a, b) of ``metric`` for two samples of shape (d,) (for checks)."""
    if metric == "euclidean":
        return lambda a, b: float(np.sqrt(np.sum((a - b) ** 2)))
    if metric == "sqeuclidean":
        return lambda a, b: float(np.sum((a - b) ** 2))
    if metric == "cityblock":
        return lambda a, b: float(np.sum(np.abs(a - b)))
    raise PlanningError(f"dtw: unknown metric {metric!r}; choose one of {', '.join(METRICS)}")
