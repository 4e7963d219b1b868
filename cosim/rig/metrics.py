"""Run metrics of Sec. 5 of the paper: tracking, chattering, ground force, knee range.

Every function takes SI arrays (m, rad, V, N, s) and returns the metric in the
unit its name states (mm, deg, V, N, 1).  :func:`gait_metrics` is the summary
provider of ``cosim run`` (registered in ``cosim.master.METRIC_PROVIDERS``
when the master defines that list): it fills the run summary's ``"metrics"``
for any system that records a gait reference and a plant.

Definitions
-----------
Window
    Every metric is taken over ``t >= t_w`` with
    ``t_w = min(WINDOW_START, t_end / 2)``, ``WINDOW_START = 4 s``: the 1 s
    amplitude ramp of the reference plus about 2.6 strides (0.87 Hz) of
    settling, as in ``research/feasibility.md``.  Runs shorter than 8 s use
    their second half.
Tracking
    ``rms_q1_mm = 1e3 sqrt(mean((q1 - q1_ref)^2))`` with the plant's q1, and
    ``rms_q2_deg = (180/pi) sqrt(mean((q2 - q2_ref)^2))`` with the angle the
    controller reads (``thigh_drive.x_drive``, the motor side, where the rig's
    encoder sits; equal to ``plant.q2`` with an ideal drive).
    ``rms_q2_link_deg`` uses ``plant.q2`` (the link side).  q2 - q2_ref has the
    same magnitude as the error of the biomechanics angle q2v = 90 deg - q2.
Chattering
    The paper's "rms average of FFT magnitudes between 10 Hz and 1 kHz ...
    normalized by the length of the data record", made independent of the
    record length: with ``x`` the applied (saturated) voltage sampled every
    ``CHATTER_SAMPLE = 5e-4 s`` (N samples) and ``X = rfft(x)``,

        chatter = sqrt(2 sum_{10 Hz <= f_k < f_Nyq} |X_k|^2 + |X_Nyq|^2) / N

    (the Nyquist bin, present for even N, counted once).  By Parseval this is
    the rms of the 10 Hz - 1 kHz band of ``x`` in V: a sinusoid of amplitude
    A in the band gives A / sqrt(2) whatever N is.
Ground force, knee
    ``peak_Fe_N = max(Fe)``; ``knee_min_deg``, ``knee_max_deg`` = extremes of
    ``plant.q3`` in deg.
Saturation
    ``sat_u1``, ``sat_u2`` = share of samples with ``|u_cmd| >= u_max`` for the
    controller's command (u_max = the drive's limit, 8 V and 10 V by default).
"""

from __future__ import annotations

import math

import numpy as np

from components.sampling import SAMPLE_PERIOD

__all__ = [
    "WINDOW_START", "CHATTER_SAMPLE", "CHATTER_BAND_LOW", "DEFAULT_LIMITS",
    "window_start", "window_mask", "rms", "rms_error", "chatter", "saturation_fraction",
    "gait_metrics", "summary_line", "register_provider",
]

#: Start of the metric window, s (ramp 1 s + about 2.6 strides).
WINDOW_START = 4.0
#: Sample interval of the chattering FFT, s (the paper's 5e-4 s controller rate).
CHATTER_SAMPLE = SAMPLE_PERIOD
#: Lower edge of the chattering band, Hz (upper edge: Nyquist, 1 kHz).
CHATTER_BAND_LOW = 10.0
#: Amplifier limits, V, used when the run does not report ``u_max``.
DEFAULT_LIMITS = {"u1": 8.0, "u2": 10.0}

_RAD2DEG = 180.0 / math.pi


def window_start(time, start: float = WINDOW_START) -> float:
    """Start of the metric window: ``min(start, t_end / 2)``, s."""
    time = np.asarray(time, dtype=float)
    if time.size == 0:
        raise ValueError("time is empty; expected at least one sample")
    return min(float(start), float(time[-1]) / 2.0)


def window_mask(time, start: float = WINDOW_START) -> np.ndarray:
    """Boolean mask of the samples with ``t >= window_start(time, start)``."""
    time = np.asarray(time, dtype=float)
    return time >= window_start(time, start) - 1e-12


def rms(x) -> float:
    """Root mean square ``sqrt(mean(x^2))`` of a 1-D array (same unit as x)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        raise ValueError("rms of an empty array")
    return float(np.sqrt(np.mean(x * x)))


def rms_error(actual, reference, scale: float = 1.0) -> float:
    """``scale * rms(actual - reference)``; e.g. scale 1e3 for mm, 180/pi for deg."""
    actual = np.asarray(actual, dtype=float)
    reference = np.asarray(reference, dtype=float)
    if actual.shape != reference.shape:
        raise ValueError(f"actual has shape {actual.shape}; expected {reference.shape} "
                         "like the reference")
    return scale * rms(actual - reference)


def _resample(time: np.ndarray, x: np.ndarray, dt: float) -> np.ndarray:
    """Sample a zero-order-held signal on ``time[0] + k dt`` (last value at or before)."""
    grid = time[0] + dt * np.arange(int(math.floor((time[-1] - time[0]) / dt + 1e-9)) + 1)
    index = np.searchsorted(time, grid + 1e-9 * dt, side="right") - 1
    return x[np.clip(index, 0, x.size - 1)]


def chatter(u, time=None, *, sample: float = CHATTER_SAMPLE,
            band_low: float = CHATTER_BAND_LOW) -> float:
    """Chattering of a voltage: rms of its ``band_low`` .. Nyquist band, V.

    Parameters
    ----------
    u : array_like, shape (n,)
        Applied (saturated) voltage, V.
    time : array_like, shape (n,), optional
        Sample times, s, increasing.  None: ``u`` is already sampled every
        ``sample`` s.  Otherwise ``u`` is read as zero-order held and sampled
        on ``time[0] + k * sample``.
    sample : float, optional
        FFT sample interval, s (default 5e-4 s: band up to 1 kHz).
    band_low : float, optional
        Lower band edge, Hz (default 10 Hz).

    Returns
    -------
    float
        ``sqrt(2 sum_{band_low <= f_k < f_Nyq} |X_k|^2 + |X_Nyq|^2) / N`` with
        ``X = rfft(x)`` of the N samples ``x`` (Nyquist bin, for even N, once).
        Independent of N for a stationary signal: A / sqrt(2) for a sinusoid of
        amplitude A in the band.
    """
    x = np.asarray(u, dtype=float)
    if time is not None:
        time = np.asarray(time, dtype=float)
        if time.shape != x.shape:
            raise ValueError(f"time has shape {time.shape}; expected {x.shape} like u")
        x = _resample(time, x, sample)
    n = x.size
    if n < 2:
        raise ValueError(f"chatter needs at least 2 samples; got {n}")
    spectrum = np.fft.rfft(x)
    freq = np.fft.rfftfreq(n, sample)
    weight = np.where(freq >= band_low, 2.0, 0.0)
    if n % 2 == 0:
        weight[-1] = 1.0 if freq[-1] >= band_low else 0.0
    return float(np.sqrt(np.sum(weight * np.abs(spectrum) ** 2)) / n)


def saturation_fraction(u_cmd, limit: float) -> float:
    """Share of samples with ``|u_cmd| >= limit`` (limit in V, > 0), in [0, 1]."""
    if not limit > 0.0:
        raise ValueError(f"limit must be > 0 V; got {limit!r}")
    u_cmd = np.asarray(u_cmd, dtype=float)
    if u_cmd.size == 0:
        raise ValueError("saturation fraction of an empty array")
    return float(np.mean(np.abs(u_cmd) >= limit * (1.0 - 1e-12)))


def _column(columns, *names):
    for name in names:
        if name in columns:
            return np.asarray(columns[name], dtype=float)
    return None


def _limit(context, drive: str, key: str) -> float:
    params = getattr(context, "parameters", None)
    if params is None and isinstance(context, dict):
        params = context.get("parameters")
    if params and f"{drive}.u_max" in params:
        return float(params[f"{drive}.u_max"])
    return DEFAULT_LIMITS[key]


def gait_metrics(columns, time, context=None) -> dict:
    """Sec. 5 metrics of a run that records a gait reference and a plant.

    Parameters
    ----------
    columns : dict of str to numpy.ndarray
        Recorded signals, keyed ``"instance.variable"`` (SI), each shape (n,).
        Needed: ``gait.q1_ref``, ``gait.q2_ref``, ``plant.q1``, ``plant.q2``;
        used when present: ``thigh_drive.x_drive``, ``plant.q3``, ``plant.Fe``,
        ``controller.u1``/``u2``, ``hip_drive.u_applied``, ``thigh_drive.u_applied``.
    time : numpy.ndarray, shape (n,)
        Sample times, s.
    context : object or dict, optional
        May carry ``parameters`` (``"instance.variable" -> value``) with the
        drives' ``u_max``.  None: limits 8 V and 10 V.

    Returns
    -------
    dict
        Empty if a needed column is missing; otherwise ``window_start_s``,
        ``rms_q1_mm``, ``rms_q2_deg`` (motor side), ``rms_q2_link_deg`` and,
        when recorded, ``peak_Fe_N``, ``knee_min_deg``, ``knee_max_deg``,
        ``chatter_u1``, ``chatter_u2`` (V), ``sat_u1``, ``sat_u2``; see the
        module docstring for the definitions.
    """
    q1r, q2r = _column(columns, "gait.q1_ref"), _column(columns, "gait.q2_ref")
    q1, q2 = _column(columns, "plant.q1"), _column(columns, "plant.q2")
    if any(c is None for c in (q1r, q2r, q1, q2)):
        return {}
    time = np.asarray(time, dtype=float)
    mask = window_mask(time)
    q2_motor = _column(columns, "thigh_drive.x_drive")
    q2_motor = q2 if q2_motor is None else q2_motor
    out = {"window_start_s": window_start(time),
           "rms_q1_mm": rms_error(q1[mask], q1r[mask], 1e3),
           "rms_q2_deg": rms_error(q2_motor[mask], q2r[mask], _RAD2DEG),
           "rms_q2_link_deg": rms_error(q2[mask], q2r[mask], _RAD2DEG)}
    fe, q3 = _column(columns, "plant.Fe"), _column(columns, "plant.q3")
    if fe is not None:
        out["peak_Fe_N"] = float(np.max(fe[mask]))
    if q3 is not None:
        out["knee_min_deg"] = float(np.min(q3[mask]) * _RAD2DEG)
        out["knee_max_deg"] = float(np.max(q3[mask]) * _RAD2DEG)
    for key, drive in (("u1", "hip_drive"), ("u2", "thigh_drive")):
        out.update(_voltage_metrics(columns, time, mask, key, drive, _limit(context, drive, key)))
    return out


def _voltage_metrics(columns, time, mask, key, drive, limit) -> dict:
    cmd = _column(columns, f"controller.{key}")
    applied = _column(columns, f"{drive}.u_applied")
    if applied is None and cmd is not None:
        applied = np.clip(cmd, -limit, limit)
    out = {}
    if applied is not None:
        out[f"chatter_{key}"] = chatter(applied[mask], time[mask])
    if cmd is not None:
        out[f"sat_{key}"] = saturation_fraction(cmd[mask], limit)
    return out


def summary_line(metrics: dict) -> str:
    """One line of the Sec. 5 metrics of a run, or "" when it has none."""
    if "rms_q1_mm" not in metrics:
        return ""
    return (f"metrics over t >= {metrics['window_start_s']:g} s: rms error q1 "
            f"{metrics['rms_q1_mm']:.2f} mm, thigh {metrics['rms_q2_deg']:.2f} deg; chatter "
            f"u1 {metrics['chatter_u1']:.3f} V, u2 {metrics['chatter_u2']:.3f} V; peak Fe "
            f"{metrics['peak_Fe_N']:.0f} N; knee {metrics['knee_min_deg']:.1f} .. "
            f"{metrics['knee_max_deg']:.1f} deg")


def register_provider() -> bool:
    """Add :func:`gait_metrics` to ``cosim.master.METRIC_PROVIDERS`` once; True if it is there."""
    try:
        from cosim import master
    except ImportError:
        return False
    providers = getattr(master, "METRIC_PROVIDERS", None)
    if providers is None:
        return False
    if gait_metrics not in providers:
        providers.append(gait_metrics)
    return True

