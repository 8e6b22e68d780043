"""Human-like variability of the emulated surgeon, one knob per effect.

Every effect is drawn from its own random stream, so turning one knob off (setting it to 0)
removes that effect and leaves every other one unchanged for the same seed.

The effects, with the normalised phase ``u`` in [0, 1] of the task script and the time ``t``
in seconds:

- total duration: ``T = T_nominal * (1 + U(-duration_spread, duration_spread))``;
- non-uniform speed: a smooth monotone time warp ``u = w(t / T)`` (:class:`TimeWarp`);
- smooth spatial deviations of a few millimetres, zero at the start (:class:`SmoothDeviation`);
- physiological tremor, 8-12 Hz, sub-millimetre, zero at t = 0 (:class:`Tremor`);
- the start of the right tip, a few millimetres around the nominal one;
- the recording: per-demonstration sample rate and timestamp jitter (:func:`recording_times`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from runtime.control.easein import min_jerk


@dataclass(frozen=True)
class Variability:
    """How much a demonstration departs from the clean script; each field is one knob.

    Parameters
    ----------
    duration_spread : float
        Half-range of the relative change of the total duration (0.3: +-30 %), in [0, 0.9].
    speed_variation : float
        Largest relative change of the speed along the path from the monotone time warp
        (0.3: the local speed runs between 0.7 and 1.3 times the nominal), in [0, 0.9].
    spatial_deviation : float
        Standard deviation (m) of each axis of the smooth spatial deviation; the deviation
        ramps up from zero at the start (so the initial condition is exact).
    tremor_amplitude : float
        RMS (m) of each axis of the physiological tremor at the slave tip. The default, 50 um,
        is a hand tremor of 0.1-0.2 mm seen through a 3:1 motion scaling. Even this much
        dominates the jerk of a recording (it grows with the cube of the frequency).
    tremor_band : tuple of 2 floats
        Frequency band (Hz) of the tremor components.
    start_spread : float
        Half-range (m) per axis of the right tip's start around the one its initial
        condition sets (:func:`sim.surgeon.draw_right_start`). The default, 0.2 mm, is the
        repeatability of placing the instrument: this part of the start is not in the
        initial condition of eq. 12, so the learned model cannot explain it and every
        millimetre of it shows up as a millimetre of error at the touch, whose target is
        1 mm wide (:data:`sim.tasks.TOUCH_TOLERANCE`).
    sample_rate : float
        Nominal sample rate (Hz) of the recording.
    sample_rate_spread : float
        Half-range of the relative change of the sample rate, drawn once per demonstration.
    timestamp_jitter : float
        Standard deviation of the timestamp jitter as a fraction of the sample period
        (clipped to +-0.3 periods so timestamps stay strictly increasing).
    """

    duration_spread: float = 0.3
    speed_variation: float = 0.3
    spatial_deviation: float = 0.0015
    tremor_amplitude: float = 0.00005
    tremor_band: tuple[float, float] = (8.0, 12.0)
    start_spread: float = 0.0002
    sample_rate: float = 100.0
    sample_rate_spread: float = 0.1
    timestamp_jitter: float = 0.05

    def __post_init__(self) -> None:
        limits = {
            "duration_spread": (0.0, 0.9),
            "speed_variation": (0.0, 0.9),
            "spatial_deviation": (0.0, 0.01),
            "tremor_amplitude": (0.0, 0.002),
            "start_spread": (0.0, 0.01),
            "sample_rate_spread": (0.0, 0.5),
            "timestamp_jitter": (0.0, 1.0),
        }
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "tremor_band":
                _check_band(value)
                continue
            if f.name == "sample_rate":
                if not _is_number(value) or not 1.0 <= value <= 10_000.0:
                    raise ValueError(
                        f"Variability.sample_rate: expected 1..10000 Hz, got {value!r}"
                    )
                continue
            low, high = limits[f.name]
            if not _is_number(value) or not low <= value <= high:
                raise ValueError(
                    f"Variability.{f.name}: expected a number in [{low}, {high}], got {value!r}"
                )

    @classmethod
    def none(cls, sample_rate: float = 100.0) -> Variability:
        """The clean script: nominal duration, uniform speed, no deviation, tremor or jitter."""
        return cls(
            duration_spread=0.0,
            speed_variation=0.0,
            spatial_deviation=0.0,
            tremor_amplitude=0.0,
            start_spread=0.0,
            sample_rate=sample_rate,
            sample_rate_spread=0.0,
            timestamp_jitter=0.0,
        )


def _is_number(value: object) -> bool:
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _check_band(band: object) -> None:
    ok = (
        isinstance(band, tuple | list)
        and len(band) == 2
        and all(_is_number(v) for v in band)
        and 0.0 < band[0] <= band[1]
    )
    if not ok:
        raise ValueError(
            f"Variability.tremor_band: expected (low, high) Hz with 0 < low <= high, got {band!r}"
        )


@dataclass(frozen=True)
class TimeWarp:
    """Smooth monotone map of normalised time onto the script's phase.

    ``w(s) = s + sum_k a_k sin(k pi s) / (k pi)``, so ``w(0) = 0``, ``w(1) = 1`` and
    ``w'(s) = 1 + sum_k a_k cos(k pi s)`` stays in ``[1 - sum|a_k|, 1 + sum|a_k|]``.

    Parameters
    ----------
    coefficients : ndarray of shape (K,)
        The ``a_k``, with ``sum |a_k| < 1``.
    """

    coefficients: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator, speed_variation: float, n_modes: int = 3) -> TimeWarp:
        """A random warp whose speed changes by at most ``speed_variation`` (relative)."""
        raw = rng.uniform(-1.0, 1.0, size=n_modes) / np.arange(1, n_modes + 1)
        scale = speed_variation * rng.uniform(0.6, 1.0) / max(float(np.abs(raw).sum()), 1e-12)
        return cls(raw * scale)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Phase ``u`` of shape like ``s`` (normalised time, clipped to [0, 1])."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        k = np.arange(1, len(self.coefficients) + 1) * np.pi
        return s + np.sin(np.multiply.outer(s, k)) @ (self.coefficients / k)

    def rate(self, s: np.ndarray) -> np.ndarray:
        """Derivative ``w'(s)`` (phase speed relative to uniform), shape like ``s``."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        k = np.arange(1, len(self.coefficients) + 1) * np.pi
        return 1.0 + np.cos(np.multiply.outer(s, k)) @ self.coefficients


@dataclass(frozen=True)
class SmoothDeviation:
    """A smooth spatial deviation over the phase, zero (with zero slope) at the start.

    ``d(u) = envelope(u) * sum_k (b_k sin(k pi u) + c_k cos(k pi u))`` per axis, where the
    envelope ramps from 0 to 1 over ``[0, ramp]`` (minimum-jerk) and, when ``hold`` is set,
    is 0 over that phase interval (e.g. while touching) with minimum-jerk ramps of width
    ``ramp`` on either side.

    Parameters
    ----------
    sin_coefficients, cos_coefficients : ndarray of shape (K, 3)
        Mode amplitudes (m).
    ramp : float
        Phase over which the deviation ramps up from zero.
    hold : tuple of 2 floats or None
        Phase interval over which the deviation is held at zero, or None.
    """

    sin_coefficients: np.ndarray
    cos_coefficients: np.ndarray
    ramp: float = 0.12
    hold: tuple[float, float] | None = None

    @classmethod
    def draw(
        cls,
        rng: np.random.Generator,
        sigma: float,
        n_modes: int = 3,
        ramp: float = 0.12,
        hold: tuple[float, float] | None = None,
    ) -> SmoothDeviation:
        """Random modes with a per-axis standard deviation of about ``sigma`` (m)."""
        # Each sine/cosine averages a variance of 1/2, so 2 * n_modes terms of variance
        # sigma^2 / n_modes give about sigma^2 per axis.
        std = sigma / math.sqrt(n_modes)
        sin_c = rng.normal(0.0, std, size=(n_modes, 3))
        cos_c = rng.normal(0.0, std, size=(n_modes, 3))
        return cls(sin_c, cos_c, ramp=ramp, hold=hold)

    def envelope(self, u: np.ndarray) -> np.ndarray:
        """Envelope in [0, 1], shape like ``u``."""
        u = np.asarray(u, dtype=float)
        env = min_jerk(u / self.ramp)
        if self.hold is not None:
            start, end = self.hold
            env = env * (1.0 - min_jerk((u - start + self.ramp) / self.ramp))
            env = env + min_jerk((u - end) / self.ramp) * min_jerk(u / self.ramp)
        return env

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """Deviation (m) of shape ``u.shape + (3,)``."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        k = np.arange(1, len(self.sin_coefficients) + 1) * np.pi
        ku = np.multiply.outer(u, k)
        modes = np.sin(ku) @ self.sin_coefficients + np.cos(ku) @ self.cos_coefficients
        return self.envelope(u)[..., None] * modes


@dataclass(frozen=True)
class Tremor:
    """Physiological tremor: narrow-band oscillation per axis, in time (not phase).

    Two sinusoids per axis with frequencies in the tremor band, a slow amplitude modulation,
    and a minimum-jerk onset over ``onset`` seconds so the tremor is exactly zero at t = 0.

    Parameters
    ----------
    frequencies, phases : ndarray of shape (2, 3)
        Component frequencies (Hz) and phases (rad) per axis.
    amplitude : float
        RMS (m) of each axis.
    modulation_frequency, modulation_phase : ndarray of shape (3,)
        Slow amplitude modulation (Hz, rad) per axis.
    onset : float
        Ramp-up time (s).
    """

    frequencies: np.ndarray
    phases: np.ndarray
    amplitude: float
    modulation_frequency: np.ndarray
    modulation_phase: np.ndarray
    onset: float = 0.3

    @classmethod
    def draw(cls, rng: np.random.Generator, amplitude: float, band: tuple[float, float]) -> Tremor:
        """Random tremor of ``amplitude`` (m RMS per axis) with components in ``band`` (Hz)."""
        low, high = band
        margin = 0.1 * (high - low)  # keep the modulation sidebands inside the band
        freqs = rng.uniform(low + margin, high - margin, size=(2, 3))
        phases = rng.uniform(0.0, 2 * np.pi, size=(2, 3))
        mod_f = rng.uniform(0.1, 0.3, size=3)
        mod_p = rng.uniform(0.0, 2 * np.pi, size=3)
        return cls(freqs, phases, float(amplitude), mod_f, mod_p)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Tremor displacement (m) of shape ``t.shape + (3,)``."""
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        tt = t[..., None, None]
        waves = np.sin(2 * np.pi * self.frequencies * tt + self.phases).sum(axis=-2)
        modulation = 1.0 + 0.3 * np.sin(
            2 * np.pi * self.modulation_frequency * t[..., None] + self.modulation_phase
        )
        # Two unit sinusoids with a 0.3 modulation have an RMS of sqrt(1 + 0.045) per axis.
        scale = self.amplitude / math.sqrt(1.045)
        return scale * min_jerk(t / self.onset)[..., None] * modulation * waves


def recording_times(
    duration: float, rng: np.random.Generator, variability: Variability
) -> np.ndarray:
    """Timestamps (s) of one recording of a script lasting ``duration`` seconds.

    The rate is ``sample_rate * (1 + U(-sample_rate_spread, sample_rate_spread))``; interior
    timestamps get a Gaussian jitter of ``timestamp_jitter`` periods (clipped to +-0.3). The
    first timestamp is exactly 0 and the last exactly ``duration``.

    Returns
    -------
    ndarray of shape (T,)
        Strictly increasing, T >= 2.
    """
    if not (_is_number(duration) and duration > 0):
        raise ValueError(f"recording_times: duration must be a positive number, got {duration!r}")
    spread = variability.sample_rate_spread
    rate = variability.sample_rate * (1.0 + rng.uniform(-spread, spread))
    period = 1.0 / rate
    n_steps = max(1, round(duration / period))
    t = np.linspace(0.0, duration, n_steps + 1)
    step = duration / n_steps
    jitter = np.clip(rng.normal(0.0, variability.timestamp_jitter, size=n_steps - 1), -0.3, 0.3)
    t[1:-1] += jitter * step
    return t
