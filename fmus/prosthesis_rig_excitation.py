"""Excitation FMU: identification signals for one drive, a PD hold for the other.

Used by ``cosim identify`` (``ssp/identify_hip.ssd``, ``ssp/identify_thigh.ssd``)
to identify the actuator-centric model of Eq. (21), ``J theta'' + b theta' =
k u + tau_d``, of one channel of the rig at a time.

Voltages (V), for channel i = ``channel`` (1 hip, 2 thigh) and the other one j::

    u_i = offset_i + amplitude * s(t) - kp_i (q_i - q_i_hold) - kd_i q_i_dot
    u_j =                             - kp_j (q_j - q_j_hold) - kd_j q_j_dot

each clipped to its limit (``u1_max``, ``u2_max``: the paper's +-8 V and +-10 V).
``s(t)`` is one of three signals with peak 1 (``signal``):

0. **multisine**: every harmonic of ``f_res`` in [``f_min``, ``f_max``] with
   equal amplitude and Schroeder phases, phi_n = -pi n (n - 1) / N (low crest
   factor, so the most power for a given peak voltage), normalised by its
   peak over one period 1 / ``f_res``: a periodic, flat-spectrum signal that
   excites the whole band at once;
1. **chirp**: logarithmic sweep sin(2 pi f_min T / L (exp(L t / T) - 1)),
   L = ln(f_max / f_min), T = ``duration``;
2. **PRBS**: a maximum-length 15-bit LFSR sequence (x^15 + x^14 + 1, seed
   ``seed``), +-1, held for ``prbs_period`` s per bit.

The excited axis may carry a weak centring loop (``kp_i``; low bandwidth, below
the excited band) that keeps the open-loop hip from sinking under gravity;
the estimator uses the applied voltage, so such feedback does not bias it.

Timing: the outputs are computed from the inputs set before ``doStep(t, h)``
(the plant's outputs at t + h when this FMU is stepped after the plant) and the
signal at t + h; they belong to t + h and are held over the next step. At
initialization they are computed from the initial inputs at the start time.
No output depends on an input within a step.
"""

from __future__ import annotations

import math

import numpy as np
from prosthesis_rig_bundle import use_bundled_modules

use_bundled_modules(__file__)  # before any other import of this project (see there)

from prosthesis_rig_fmi import RigSlave, Var, with_ranges

__all__ = ["ExcitationFmu", "multisine_table", "chirp", "prbs_bits"]

#: Signal codes of the ``signal`` parameter.
MULTISINE, CHIRP, PRBS = 0, 1, 2

#: Samples per multisine period in the precomputed table (interpolated linearly).
_TABLE_SAMPLES = 2 ** 14

_INPUTS = ("q1", "q2", "q1_dot", "q2_dot")


def multisine_table(f_min: float, f_max: float, f_res: float,
                    samples: int = _TABLE_SAMPLES) -> np.ndarray:
    """One period of the unit-peak Schroeder multisine, at ``samples`` points.

    Parameters
    ----------
    f_min, f_max : float
        Band edges, Hz (0 < f_min <= f_max).
    f_res : float
        Frequency resolution and fundamental, Hz; the period is 1 / f_res.
    samples : int
        Points in the period.

    Returns
    -------
    numpy.ndarray, shape (samples,)
        The signal on t = k / (samples f_res), peak |s| = 1.
    """
    first, last = max(1, math.ceil(f_min / f_res - 1e-9)), math.floor(f_max / f_res + 1e-9)
    if last < first:
        raise ValueError(f"no harmonic of f_res = {f_res!r} Hz in [{f_min!r}, {f_max!r}] Hz")
    harmonics = np.arange(first, last + 1)
    count = len(harmonics)
    phases = -math.pi * np.arange(1, count + 1) * np.arange(count) / count
    phase_grid = 2.0 * math.pi * np.arange(samples) / samples
    signal = np.cos(np.outer(phase_grid, harmonics) + phases).sum(axis=1)
    return signal / np.max(np.abs(signal))


def chirp(t: float, f_min: float, f_max: float, duration: float) -> float:
    """Unit logarithmic sweep from f_min to f_max over ``duration`` s, at time ``t``."""
    rate = math.log(f_max / f_min)
    tt = min(max(t, 0.0), duration)
    return math.sin(2.0 * math.pi * f_min * duration / rate * (math.exp(rate * tt / duration) - 1.0))


def prbs_bits(count: int, seed: int) -> np.ndarray:
    """``count`` bits (+-1) of the 15-bit maximum-length LFSR x^15 + x^14 + 1."""
    state = (int(seed) % 32767) or 1
    bits = np.empty(count)
    for n in range(count):
        new = ((state >> 14) ^ (state >> 13)) & 1
        state = ((state << 1) | new) & 0x7FFF
        bits[n] = 1.0 if new else -1.0
    return bits


def _clip(u: float, limit: float) -> float:
    return min(max(u, -limit), limit)


def _real(name, description, unit, start, variability=""):
    return Var(name, "parameter", description, unit=unit, start=start, variability=variability)


#: Declared [min, max], SI: the rig's amplifiers take +-10 V; frequencies within the
#: 1 kHz Nyquist limit of the 5e-4 s sample; the hold positions within the slide's
#: travel and the thigh's half turn.
_RANGES = {
    "channel": (1, 2), "signal": (0, 2), "seed": (1, 32767),
    "amplitude": (0.0, 10.0), "offset": (-10.0, 10.0),
    "f_min": (0.0, 1000.0), "f_max": (0.0, 1000.0), "f_res": (0.0, 100.0),
    "duration": (0.0, 1e5), "prbs_period": (0.0, 10.0),
    "kp1": (0.0, 1e6), "kd1": (0.0, 1e5), "kp2": (0.0, 1e4), "kd2": (0.0, 1e3),
    "q1_hold": (-0.3, 0.95), "q2_hold": (0.0, math.pi),
    "u1_max": (0.0, 10.0), "u2_max": (0.0, 10.0),
}


class ExcitationFmu(RigSlave):
    """Identification excitation of one drive with a PD hold of the other."""

    MODEL_NAME = "Excitation"
    DESCRIPTION = "Multisine, chirp or PRBS drive voltage for actuator identification, PD hold"
    VARIABLES = with_ranges((
        Var("q1", "input", "Measured hip slide position (positive down)", unit="m",
            display_unit="mm", start=0.0),
        Var("q2", "input", "Measured thigh angle from the horizontal", unit="rad",
            display_unit="deg", start=math.pi / 2),
        Var("q1_dot", "input", "Measured hip slide velocity", unit="m/s", start=0.0),
        Var("q2_dot", "input", "Measured thigh angular velocity", unit="rad/s", start=0.0),
        Var("u1", "output", "Vertical amplifier voltage, within +-u1_max", unit="V", start=0.0,
            initial_depends_on=_INPUTS),
        Var("u2", "output", "Thigh amplifier voltage, within +-u2_max", unit="V", start=0.0,
            initial_depends_on=_INPUTS),
        Var("excitation", "output", "Unit signal s(t) of the excited channel", unit="1",
            start=0.0),
        Var("channel", "parameter", "Excited channel: 1 hip (vertical), 2 thigh", type="Integer",
            start=1),
        Var("signal", "parameter", "Signal: 0 Schroeder multisine, 1 log chirp, 2 PRBS",
            type="Integer", start=MULTISINE),
        _real("amplitude", "Peak voltage of the excitation signal", "V", 1.0),
        _real("offset", "Constant voltage added on the excited channel", "V", 0.0),
        _real("f_min", "Lowest excited frequency", "Hz", 0.5),
        _real("f_max", "Highest excited frequency", "Hz", 30.0),
        _real("f_res", "Multisine frequency resolution (period 1/f_res)", "Hz", 0.25),
        _real("duration", "Chirp sweep duration", "s", 10.0),
        _real("prbs_period", "PRBS bit duration", "s", 0.02),
        Var("seed", "parameter", "PRBS register seed (1..32767)", type="Integer", start=1),
        _real("kp1", "Hip position gain of the hold / centring loop", "V/m", 2000.0),
        _real("kd1", "Hip velocity gain of the hold loop", "V.s/m", 20.0),
        _real("kp2", "Thigh position gain of the hold / centring loop", "V/rad", 20.0),
        _real("kd2", "Thigh velocity gain of the hold loop", "V.s/rad", 2.0),
        _real("q1_hold", "Hip position the loop holds", "m", 0.0),
        _real("q2_hold", "Thigh angle the loop holds", "rad", math.pi / 2),
        _real("u1_max", "Vertical voltage limit", "V", 8.0),
        _real("u2_max", "Thigh voltage limit", "V", 10.0),
    ), _RANGES)

    def configure(self) -> None:
        if self.channel not in (1, 2):
            raise ValueError(f"parameter channel must be 1 (hip) or 2 (thigh); got {self.channel!r}")
        if self.signal not in (MULTISINE, CHIRP, PRBS):
            raise ValueError(f"parameter signal must be 0, 1 or 2; got {self.signal!r}")
        for name in ("f_min", "f_max", "f_res", "duration", "prbs_period", "u1_max", "u2_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"parameter {name} must be > 0; got {value!r}")
        if self.f_max < self.f_min:
            raise ValueError(f"parameter f_max must be >= f_min = {self.f_min!r}; got {self.f_max!r}")
        self._table = (multisine_table(self.f_min, self.f_max, self.f_res)
                       if self.signal == MULTISINE else None)
        self._bits = prbs_bits(32767, self.seed) if self.signal == PRBS else None

    def start(self) -> None:
        self._check_inputs_finite(self._start_time)
        self._write(self._start_time)

    def step(self, t: float, h: float) -> None:
        self._write(t + h)

    def _signal(self, t: float) -> float:
        if self.signal == CHIRP:
            return chirp(t, self.f_min, self.f_max, self.duration)
        if self.signal == PRBS:
            return float(self._bits[int(math.floor(t / self.prbs_period + 1e-9)) % len(self._bits)])
        position = (t * self.f_res % 1.0) * len(self._table)
        n = int(position)
        frac = position - n
        return float((1.0 - frac) * self._table[n] + frac * self._table[(n + 1) % len(self._table)])

    def _write(self, t: float) -> None:
        s = self._signal(t - self._start_time)
        u1 = -self.kp1 * (self.q1 - self.q1_hold) - self.kd1 * self.q1_dot
        u2 = -self.kp2 * (self.q2 - self.q2_hold) - self.kd2 * self.q2_dot
        drive = self.offset + self.amplitude * s
        if self.channel == 1:
            u1 += drive
        else:
            u2 += drive
        self.excitation = s
        self.u1, self.u2 = _clip(u1, self.u1_max), _clip(u2, self.u2_max)
