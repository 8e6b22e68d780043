"""The planner plugin contract: demonstrations, trajectories, the planner base and the registry.

A planner follows scikit-learn's estimator contract:

- ``__init__`` only stores validated parameters (a bad value raises ``ValueError`` there);
- ``fit(demos)`` learns from a list of :class:`Demonstration` and returns ``self``; learned
  state lives in attributes with a trailing underscore (``reference_``, ``d_``, ...);
- ``plan(initial_condition)`` returns a :class:`Trajectory` and has no side effects;
- ``save(path)`` / ``Planner.load(path)`` store the parameters and the learned state as plain
  arrays plus a JSON header in one ``.npz`` file, never pickle.

Planners are found through the entry-point group ``lfd.planners``; the built-in ones are
registered the same way (see ``pyproject.toml``), so a third-party package adds a planner by
declaring an entry point, with no change to this project.
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from runtime.planning.statespec import StateSpecError, check_state

ENTRY_POINT_GROUP = "lfd.planners"
MODEL_FORMAT = "lfd-planner"
MODEL_FORMAT_VERSION = 1
MAX_MODEL_BYTES = 512 * 2**20
"""Largest model file :meth:`Planner.load` reads, and largest total size of its arrays."""
MAX_MODEL_ARRAYS = 100_000
"""Most arrays a model file may hold."""
MAX_HEADER_BYTES = 4 * 2**20
"""Largest JSON header of a model file."""
MAX_STEPS = 100_000
"""Upper bound of every planner's ``n_steps`` (the memory of a plan and of a fit follows it)."""
_HEADER_KEYS = frozenset({"format", "format_version", "planner", "params", "state", "metadata"})


class PlanningError(ValueError):
    """Bad input to a planner: the message names what is wrong and where."""


class NotFittedError(PlanningError, RuntimeError):
    """``plan`` (or ``save``) was called on a planner that has not been fitted."""


def _as_finite_array(value: Any, name: str, ndim: int) -> np.ndarray:
    """Return ``value`` as a float64 array of ``ndim`` dimensions with finite entries."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != ndim:
        raise PlanningError(f"{name}: expected {ndim} dimension(s), got shape {arr.shape}")
    if arr.size == 0:
        raise PlanningError(f"{name}: empty array of shape {arr.shape}")
    if np.isfinite(arr.sum()):  # one pass on the usual path (the sum is finite)
        return arr
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise PlanningError(
            f"{name}: {int(bad.sum())} NaN or infinite value(s), first at index {first}"
        )
    return arr


@dataclass(frozen=True)
class Demonstration:
    """One recorded demonstration of a task.

    Parameters
    ----------
    t : ndarray of shape (T,)
        Timestamps in seconds, strictly increasing (not necessarily uniform).
    states : ndarray of shape (T, D)
        The learned state at each timestamp: the right tip position (D = 3) or the right and
        left tip positions stacked (D = 6, eq. 14 of the paper), in metres.
    initial_condition : ndarray of shape (K,)
        The initial condition of the demonstration, e.g. the left tip minus the right tip at
        the start (eq. 12).
    metadata : dict
        Free-form, JSON-serialisable facts (task, source session, seed, ...).
    """

    t: np.ndarray
    states: np.ndarray
    initial_condition: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.metadata, dict):
            raise PlanningError(
                f"demonstration.metadata: expected a dict, got {type(self.metadata).__name__}"
            )
        where = self.metadata.get("name", "demonstration")
        t = _as_finite_array(self.t, f"{where}.t", 1)
        states = _as_finite_array(self.states, f"{where}.states", 2)
        ic = _as_finite_array(self.initial_condition, f"{where}.initial_condition", 1)
        if states.shape[0] != t.shape[0]:
            raise PlanningError(
                f"{where}: t has {t.shape[0]} samples but states has {states.shape[0]} rows"
            )
        if t.shape[0] < 2:
            raise PlanningError(f"{where}: needs at least 2 samples, got {t.shape[0]}")
        steps = np.diff(t)
        if (steps <= 0).any():
            i = int(np.argmax(steps <= 0))
            raise PlanningError(
                f"{where}.t: timestamps must strictly increase (t[{i + 1}] = {float(t[i + 1])!r} "
                f"after t[{i}] = {float(t[i])!r})"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "initial_condition", ic)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_samples(self) -> int:
        """Number of samples T."""
        return int(self.t.shape[0])

    @property
    def n_dims(self) -> int:
        """State dimension D."""
        return int(self.states.shape[1])

    @property
    def duration(self) -> float:
        """Duration ``t[-1] - t[0]`` in seconds."""
        return float(self.t[-1] - self.t[0])


@dataclass(frozen=True)
class Trajectory:
    """A planned trajectory.

    Parameters
    ----------
    times : ndarray of shape (N,)
        Times in seconds from the start of the motion, increasing.
    states : ndarray of shape (N, D)
        Planned states.
    diagnostics : dict
        What the planner can tell about the plan (kernel weights, planning time, ...).
    """

    times: np.ndarray
    states: np.ndarray
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64)
        states = np.asarray(self.states, dtype=np.float64)
        if times.ndim != 1 or states.ndim != 2 or states.shape[0] != times.shape[0]:
            raise PlanningError(
                f"trajectory: times of shape {times.shape} and states of shape "
                f"{states.shape} do not match (expected (N,) and (N, D))"
            )
        # One pass each on the usual path: a sum is finite unless a value is NaN/inf (or it
        # overflows, when the exact check decides); times increase unless a step is <= 0.
        if not (np.isfinite(times.sum()) and np.isfinite(states.sum())) and not (
            np.isfinite(times).all() and np.isfinite(states).all()
        ):
            raise PlanningError("trajectory: NaN or infinite values in the plan")
        if not (times[1:] > times[:-1]).all():
            steps = np.diff(times)
            i = int(np.argmax(steps <= 0))
            raise PlanningError(
                f"trajectory: times must strictly increase (times[{i + 1}] = "
                f"{float(times[i + 1])!r} after times[{i}] = {float(times[i])!r})"
            )
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "states", states)

    @classmethod
    def trusted(
        cls, times: np.ndarray, states: np.ndarray, diagnostics: dict[str, Any]
    ) -> Trajectory:
        """A trajectory without the checks of the constructor, for a planner whose output is
        valid by construction: ``times`` a float64 array of shape (N,), strictly increasing,
        ``states`` a finite float64 array of shape (N, D). On a plan of N = 1000, D = 6 the
        checks cost about as much as the plan's own arithmetic."""
        trajectory = object.__new__(cls)
        object.__setattr__(trajectory, "times", times)
        object.__setattr__(trajectory, "states", states)
        object.__setattr__(trajectory, "diagnostics", diagnostics)
        return trajectory


def normalised_phase(t: np.ndarray) -> np.ndarray:
    """Map timestamps to the phase s = (t - t[0]) / (t[-1] - t[0]) in [0, 1].

    Parameters
    ----------
    t : ndarray of shape (T,)
        Strictly increasing timestamps (as in :class:`Demonstration`).

    Returns
    -------
    s : ndarray of shape (T,)
        The normalised time, s[0] = 0 and s[-1] = 1.
    """
    t = np.asarray(t, dtype=np.float64)
    return (t - t[0]) / (t[-1] - t[0])


def resample_normalised(demo: Demonstration, n_steps: int) -> np.ndarray:
    """Resample a demonstration uniformly in normalised time by linear interpolation.

    This is the initial time alignment of Algorithm 1, step 1 (tau_i = i T / N).

    Parameters
    ----------
    demo : Demonstration
        The demonstration, T samples of dimension D.
    n_steps : int
        Number of output samples N (>= 2), at phases ``linspace(0, 1, N)``.

    Returns
    -------
    states : ndarray of shape (n_steps, D)
        The states at the N uniform phases; the first and last rows equal the
        demonstration's first and last states.
    """
    if n_steps < 2:
        raise PlanningError(f"n_steps: need at least 2 steps, got {n_steps}")
    s = normalised_phase(demo.t)
    grid = np.linspace(0.0, 1.0, int(n_steps))
    return np.column_stack([np.interp(grid, s, demo.states[:, d]) for d in range(demo.n_dims)])


def validate_demonstrations(demos: Sequence[Demonstration], min_demos: int = 2) -> None:
    """Check a training set: enough demonstrations, all of the same dimensions.

    Raises
    ------
    PlanningError
        Naming the first demonstration that does not fit.
    """
    if not isinstance(demos, Sequence) or isinstance(demos, str | bytes):
        raise PlanningError(f"demos: expected a list of Demonstration, got {type(demos).__name__}")
    if len(demos) < min_demos:
        raise PlanningError(f"demos: need at least {min_demos} demonstration(s), got {len(demos)}")
    for j, demo in enumerate(demos):
        if not isinstance(demo, Demonstration):
            raise PlanningError(f"demos[{j}]: expected a Demonstration, got {type(demo).__name__}")
    d0, k0 = demos[0].n_dims, demos[0].initial_condition.shape[0]
    for j, demo in enumerate(demos[1:], start=1):
        if demo.n_dims != d0:
            raise PlanningError(
                f"demos[{j}]: state dimension {demo.n_dims} differs from demos[0] ({d0})"
            )
        if demo.initial_condition.shape[0] != k0:
            raise PlanningError(
                f"demos[{j}]: initial condition of length {demo.initial_condition.shape[0]} "
                f"differs from demos[0] ({k0})"
            )


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


class Planner:
    """Base class of every planner plugin.

    Subclasses set ``name``, validate and store their parameters in ``__init__`` (one
    keyword argument each, stored under the same attribute name), and implement
    :meth:`fit` and :meth:`plan`. Learned state goes into attributes with a trailing
    underscore; :meth:`save` stores those that are arrays or JSON values.
    """

    name: ClassVar[str] = ""
    #: False for a baseline that ignores the initial condition by design (e.g. the mean):
    #: the conformance check then asks for the demonstrations' mean instead of reproduction.
    uses_initial_condition: ClassVar[bool] = True
    #: The learned attributes a model file may set, with their types and shapes (see
    #: :mod:`runtime.planning.statespec`); None (a planner that declares nothing): any
    #: attribute with a trailing underscore that is not an attribute of the class.
    state_spec: ClassVar[dict[str, str] | None] = None
    model_metadata: dict[str, Any]  # set by :meth:`load`: the ``metadata`` given to save

    # -- parameters ---------------------------------------------------------------------
    @classmethod
    def param_defaults(cls) -> dict[str, Any]:
        """The constructor's parameters and their defaults, in signature order."""
        sig = inspect.signature(cls.__init__)
        return {
            p.name: p.default
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        }

    def get_params(self) -> dict[str, Any]:
        """The parameters this planner was built with."""
        return {name: getattr(self, name) for name in self.param_defaults()}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # -- learning and planning ----------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> Self:  # pragma: no cover - abstract
        """Learn from demonstrations and return ``self``."""
        raise NotImplementedError

    def plan(self, initial_condition: np.ndarray) -> Trajectory:  # pragma: no cover
        """Plan a trajectory from ``initial_condition`` of shape (K,)."""
        raise NotImplementedError

    def fit_report(self) -> dict[str, Any]:
        """What ``fit`` chose or found, JSON-ready, for evaluation reports (default: nothing).

        A planner that tunes itself returns its chosen values here (e.g. ``dtw_lwr``: the
        kernel radius, the regularisation and the cross-validation curve).
        """
        return {}

    def learned_state(self) -> dict[str, Any]:
        """The learned attributes (trailing underscore), as set by :meth:`fit`."""
        return {k: v for k, v in vars(self).items() if k.endswith("_") and not k.startswith("_")}

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` has set learned state."""
        return bool(self.learned_state())

    def check_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless :meth:`fit` has been called."""
        if not any(k.endswith("_") and not k.startswith("_") for k in vars(self)):
            raise NotFittedError(
                f"{type(self).__name__} is not fitted: call fit(demos) before plan()"
            )

    def check_query(self, initial_condition: Any, n_features: int) -> np.ndarray:
        """Validate a query initial condition against the ``n_features`` seen in fit."""
        query = _as_finite_array(initial_condition, "initial_condition", 1)
        if query.shape[0] != n_features:
            raise PlanningError(
                f"initial_condition: length {query.shape[0]}, but the planner was fitted on "
                f"initial conditions of length {n_features}"
            )
        return query

    # -- persistence --------------------------------------------------------------------
    def save(self, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        """Save parameters and learned state to one ``.npz`` file (arrays + JSON header).

        Parameters
        ----------
        path : str or Path
            The model file.
        metadata : dict, optional
            JSON-serialisable facts about the training data (task, sessions, ...), stored in
            the header and given back by :meth:`load` as ``model_metadata``.

        Returns
        -------
        path : Path
            The file written (``.npz`` is appended when missing).
        """
        self.check_fitted()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, np.ndarray] = {}
        state: dict[str, Any] = {}
        for key, value in self.learned_state().items():
            if isinstance(value, np.ndarray):
                if value.dtype == object:
                    raise TypeError(f"{type(self).__name__}.{key}: object arrays cannot be saved")
                arrays[key] = value
            elif isinstance(value, list) and value and isinstance(value[0], np.ndarray):
                for i, item in enumerate(value):
                    arrays[f"{key}{i:04d}"] = np.asarray(item)
                state[key] = {"__array_list__": len(value)}
            elif _jsonable(value):
                state[key] = value
            else:
                raise TypeError(f"{type(self).__name__}.{key}: cannot be saved as JSON or array")
        params = self.get_params()
        if not _jsonable(params):
            raise TypeError(f"{type(self).__name__}: parameters are not JSON-serialisable")
        header = {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "planner": self.name,
            "params": params,
            "state": state,
            "metadata": dict(metadata or {}),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, __header__=np.array(json.dumps(header)), **arrays)
        return path

    @staticmethod
    def load(path: str | Path) -> Planner:
        """Load a planner saved by :meth:`save`; the planner's class comes from the registry.

        The file is bounded (:data:`MAX_MODEL_BYTES`, :data:`MAX_MODEL_ARRAYS`,
        :data:`MAX_HEADER_BYTES`, checked before anything is read) and the learned state is
        checked against the planner class's :attr:`state_spec`: only declared attributes,
        with their dtypes and consistent shapes (a key ``"plan"`` cannot replace the method).

        Raises
        ------
        FileNotFoundError
            When ``path`` does not exist.
        PlanningError
            When the file is not a planner model (not a regular file, too large, not an
            ``.npz``, no or bad JSON header, another format or version, missing, undeclared
            or misshapen arrays).
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such model file")
        _check_model_file(path)
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            msg = f"{path}: not a planner model (cannot read as .npz: {exc})"
            raise PlanningError(msg) from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise PlanningError(f"{path}: not a planner model (a .npy array, not an .npz)")
        with data:
            header = _read_header(path, data)
            planner = get_planner(header["planner"], **header["params"])
            state = _read_state(path, data, header["state"])
            _check_learned_state(path, planner, state)
            for key, value in state.items():
                setattr(planner, key, value)
            planner.model_metadata = dict(header.get("metadata") or {})
        return planner


def _check_model_file(path: Path) -> None:
    """Refuse, before reading it, a model file that is not a bounded zip of bounded arrays."""
    if not path.is_file():
        raise PlanningError(f"{path}: not a planner model (not a regular file)")
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise PlanningError(f"{path}: {size} bytes, larger than a model may be ({MAX_MODEL_BYTES})")
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (OSError, zipfile.BadZipFile, ValueError):
        return  # np.load says what it is
    if len(infos) > MAX_MODEL_ARRAYS:
        raise PlanningError(f"{path}: {len(infos)} arrays, more than {MAX_MODEL_ARRAYS}")
    total = sum(info.file_size for info in infos)
    if total > MAX_MODEL_BYTES:
        raise PlanningError(
            f"{path}: arrays of {total} bytes once unpacked, more than {MAX_MODEL_BYTES}"
        )
    header = next((i for i in infos if i.filename == "__header__.npy"), None)
    if header is not None and header.file_size > MAX_HEADER_BYTES:
        raise PlanningError(f"{path}: header of {header.file_size} bytes, more than allowed")


def _read_state(path: Path, data: Any, declared: dict[str, Any]) -> dict[str, Any]:
    """Every learned attribute of the file: JSON values, lists of arrays and arrays."""
    files = set(data.files)
    state: dict[str, Any] = {}
    listed: set[str] = set()
    for key, value in declared.items():
        if isinstance(value, dict) and "__array_list__" in value:
            n = value["__array_list__"]
            if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= len(files):
                raise PlanningError(
                    f"{path}: state {key!r}: a list of {n!r} arrays, but the file holds "
                    f"{len(files)}"
                )
            names = [f"{key}{i:04d}" for i in range(n)]
            missing = [m for m in names if m not in files]
            if missing:
                raise PlanningError(f"{path}: missing array(s) {', '.join(missing[:5])}")
            listed.update(names)
            value = [data[m] for m in names]
        state[key] = value
    for key in sorted(files - listed - {"__header__"}):
        if key in state:
            raise PlanningError(f"{path}: {key!r} is both an array and a header value")
        state[key] = data[key]
    return state


def _check_learned_state(path: Path, planner: Planner, state: dict[str, Any]) -> None:
    """Only learned attributes, and (with a ``state_spec``) exactly the declared ones."""
    cls = type(planner)
    for key in state:
        if not key.endswith("_") or key.startswith("_") or hasattr(cls, key):
            raise PlanningError(
                f"{path}: {key!r} is not a learned attribute of {cls.__name__} (learned "
                "attributes end with '_' and are not attributes of the class)"
            )
    if cls.state_spec is not None:
        try:
            check_state(str(path), cls.state_spec, state, planner.get_params())
        except StateSpecError as exc:
            raise PlanningError(str(exc)) from None


def _read_header(path: Path, data: Any) -> dict[str, Any]:
    """The JSON header of a model file, checked for format, version and required keys."""
    if "__header__" not in data.files:
        raise PlanningError(f"{path}: not a planner model (no JSON header)")
    try:
        header = json.loads(str(data["__header__"]))
    except (ValueError, TypeError) as exc:
        raise PlanningError(f"{path}: not a planner model (bad JSON header: {exc})") from None
    if not isinstance(header, dict) or header.get("format") != MODEL_FORMAT:
        fmt = header.get("format") if isinstance(header, dict) else header
        raise PlanningError(f"{path}: format {fmt!r} is not a model")
    unknown = sorted(str(k) for k in header if k not in _HEADER_KEYS)
    if unknown:
        raise PlanningError(f"{path}: unknown header key(s) {', '.join(unknown)}")
    if header.get("format_version") != MODEL_FORMAT_VERSION:
        raise PlanningError(
            f"{path}: model format version {header.get('format_version')!r}, "
            f"this version reads {MODEL_FORMAT_VERSION}"
        )
    for key, kind in (("planner", str), ("params", dict), ("state", dict)):
        if not isinstance(header.get(key), kind):
            raise PlanningError(f"{path}: header field {key!r} missing or not a {kind.__name__}")
    return header


# -- registry ---------------------------------------------------------------------------
_log = logging.getLogger(__name__)
_warned: set[tuple[str, str]] = set()


def _scan_registry() -> tuple[dict[str, type[Planner]], dict[str, str]]:
    """Load every entry point of ``lfd.planners``: (planners by name, errors by name).

    An entry point that fails to import, or that is not a :class:`Planner` subclass, goes
    into the second dictionary with its error, and is logged once as a warning, so one
    broken third-party package does not break the registry.
    """
    found: dict[str, type[Planner]] = {}
    broken: dict[str, str] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        if ep.name in found or ep.name in broken:
            continue  # the same name declared twice: the first one (sorted) wins
        try:
            cls = ep.load()
        except Exception as exc:  # any import-time failure of a plugin package
            error = f"cannot import {ep.value!r}: {type(exc).__name__}: {exc}"
        else:
            if isinstance(cls, type) and issubclass(cls, Planner):
                found[ep.name] = cls
                continue
            error = f"{ep.value!r} is {cls!r}, not a Planner subclass"
        broken[ep.name] = error
        if (ep.name, error) not in _warned:
            _warned.add((ep.name, error))
            _log.warning("planner %r skipped: %s", ep.name, error)
    return found, broken


def available_planners() -> dict[str, type[Planner]]:
    """Every planner registered in the entry-point group ``lfd.planners``, by name.

    Entry points that fail to load are left out (see :func:`broken_planners`).
    """
    return _scan_registry()[0]


def broken_planners() -> dict[str, str]:
    """Registered planners whose entry point failed to load: name -> error message."""
    return _scan_registry()[1]


def get_planner(name: str, **params: Any) -> Planner:
    """Build the planner registered as ``name`` with validated ``params``.

    Raises
    ------
    PlanningError
        For an unknown name (listing the known ones), a registered planner whose entry
        point failed to load (with its import error), or an unknown parameter.
    """
    planners, broken = _scan_registry()
    if name in broken:
        raise PlanningError(f"planner {name!r} is registered but failed to load: {broken[name]}")
    if name not in planners:
        known = ", ".join(planners) or "none"
        failed = f" (failed to load: {', '.join(broken)})" if broken else ""
        raise PlanningError(f"unknown planner {name!r}; available planners: {known}{failed}")
    cls = planners[name]
    allowed = cls.param_defaults()
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise PlanningError(
            f"planner {name!r}: unknown parameter(s) {', '.join(unknown)}; "
            f"it takes {', '.join(allowed) or 'no parameters'}"
        )
    return cls(**params)


def check_number(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    integer: bool = False,
    low_open: bool = False,
    allow_none: bool = False,
) -> Any:
    """Validate one numeric parameter and return it (used by the planners' ``__init__``)."""
    if value is None and allow_none:
        return None
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"parameter {name}: expected {kind}, got {value!r}")
    if integer and not float(value).is_integer():
        raise ValueError(f"parameter {name}: expected an integer, got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"parameter {name}: must be finite, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        bound = f"> {low}" if low_open else f">= {low}"
        raise ValueError(f"parameter {name}: must be {bound}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"parameter {name}: must be <= {high}, got {value!r}")
    return int(value) if integer else float(value)


def regularised_inverse(sigma: np.ndarray, reg: float) -> np.ndarray:
    """Scale-free regularised inverse of a covariance of initial conditions.

    Parameters
    ----------
    sigma : ndarray of shape (K, K)
        Symmetric positive semi-definite.
    reg : float
        Ridge relative to the mean variance: ``(sigma + reg * trace(sigma) / K * I)^+``; the
        pseudo-inverse keeps ``reg = 0`` usable for a rank-deficient ``sigma``.

    Returns
    -------
    inverse : ndarray of shape (K, K)
        Zero when ``sigma`` is zero (one demonstration, or all initial conditions equal).
    """
    k = sigma.shape[0]
    scale = float(np.trace(sigma)) / k
    if scale <= 0.0:
        return np.zeros_like(sigma)
    return np.linalg.pinv(sigma + reg * scale * np.eye(k), hermitian=True)


def parse_param(item: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` of a ``--param`` option -> ``(KEY, value)``: the value parsed as JSON
    (numbers, true/false, null, lists), else kept as the string.

    Raises
    ------
    ValueError
        When there is no ``=`` or no key.
    """
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise ValueError(f"--param {item!r}: expected KEY=VALUE")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def parse_planner_params(items: list[str], planners: list[str]) -> dict[str, dict[str, Any]]:
    """``["dtw_lwr.d=0.05", ...]`` -> ``{"dtw_lwr": {"d": 0.05}, ...}`` for each of
    ``planners``; values parsed as JSON (:func:`parse_param`).

    Raises
    ------
    ValueError
        Naming the item: not ``PLANNER.KEY=VALUE``, or a planner not in ``planners``.
    """
    params: dict[str, dict[str, Any]] = {name: {} for name in planners}
    for item in items:
        try:
            key, value = parse_param(item)
        except ValueError:
            raise ValueError(f"--param {item!r}: expected PLANNER.KEY=VALUE") from None
        name, dot, param = key.partition(".")
        if not dot or not param:
            raise ValueError(f"--param {item!r}: expected PLANNER.KEY=VALUE")
        if name not in params:
            raise ValueError(f"--param {item!r}: planner {name!r} is not one of {planners}")
        params[name][param] = value
    return params


def describe_planners() -> list[dict[str, Any]]:
    """One entry per registered planner: name, class path, parameters and first doc line."""
    rows = []
    for name, cls in available_planners().items():
        doc = (inspect.getdoc(cls) or "").strip().splitlines()
        rows.append(
            {
                "name": name,
                "class": f"{cls.__module__}.{cls.__qualname__}",
                "params": dict(cls.param_defaults()),
                "summary": doc[0] if doc else "",
            }
        )
    return rows
