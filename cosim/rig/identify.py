"""Actuator identification with python-control: ``cosim identify``.

Identifies the actuator-centric model of Eq. (21) of the paper, one channel at
a time::

    J theta'' + b theta' = k u + tau_d,        J normalised to 1,

and compares ``b/J`` and ``k/J`` with the paper's Sec. 5.2 constants (hip:
J1 = 1, b1 = 44.4, k1 = 1610 with theta1 the ballscrew motor angle in rad,
theta1 = q1 2 pi / 12.7 mm; thigh: J2 = 1, b2 = 6.5, k2 = 10 with theta2 the
thigh angle in rad; ``research/parameters.md`` section 3).

Experiment (simulated rig, ``ssp/identify_hip.ssd``, ``ssp/identify_thigh.ssd``)
---------------------------------------------------------------------------
The Excitation FMU drives one amplifier open loop and holds the other axis with
a PD loop; the foot is clear of the belt (``plant.belt_z`` far away) and the
knee is kept straight (damper coefficients raised to ``KNEE_LOCK_DAMPING``:
the model of Eq. (21) has one inertia, and a free knee swinging under the
thigh changes the inertia about the hip by up to half, see the report of
:func:`linearized_check`). Estimation data: a Schroeder multisine (flat
spectrum over the band, low crest factor: the most excitation for a peak
voltage well inside the +-8 V / +-10 V limits, periodic so every frequency is
excited for the whole record). Validation data: a logarithmic chirp over the
same band, a different signal the estimator never saw. The hip carries a weak
centring loop (about 3 rad/s, below the band) so that it does not sink under
gravity; the thigh hangs as a pendulum and needs none. u is the drive's
``u_applied`` and theta, theta' the plant's own position and velocity outputs,
recorded every 5e-4 s.

Estimator: equation error of the exactly discretised model
----------------------------------------------------------
With the voltage held over each sample interval (zero-order hold, as the
sampled amplifier command is) Eq. (21) integrates exactly to::

    w[n+1] = alpha w[n] + sum_l beta_l u[n+l] + gamma_0 + gamma_g cos(theta[n]) (+ gamma_c sign(w[n]))

with alpha = exp(-(b/J) h). The linear least-squares fit of this equation
(no numerical differentiation, no filter to tune) gives back the continuous
constants exactly::

    b/J = -ln(alpha) / h,   k/J = (b/J) sum_l beta_l / (1 - alpha),   tau/J = (b/J) gamma / (1 - alpha)

Input lags l = -1, 0, 1 make the fit insensitive to a one-sample offset
between the recorded u and w (the master's recording instant, a user's logger)
and to w being an interval-average velocity (differenced positions, the CSV
path): both are still exact ARX models in those lags. tau_d is handled by
regressors: an intercept (the hip's gravity load and any amplifier offset), for
the thigh also cos(theta) (its gravity torque, q2 measured from the horizontal),
and optionally sign(w) (Coulomb friction). Equation error is consistent for
disturbance (process) noise; with much sensor noise on w it biases b/J, which
the output-error validation below then shows.

Validation with python-control
------------------------------
``control.tf(k, [J, b, 0])`` is the identified Eq. (21); the validation model
adds the identified tau_d: a constant input offset and, for the thigh, the
gravity stiffness linearised about the record's mean angle (state space
[theta, theta'], checked against the transfer function). It is simulated open
loop with ``control.forced_response`` on the validation record from the
recorded initial state. The fit is reported on the **velocity**::

    fit = 100 (1 - ||w - w_hat|| / ||w - mean(w)||)  [%]

because theta is the integral of w: an open-loop integrator turns any small
offset into a ramp that dominates a position fit without saying anything
about b/J or k/J; the position fit is reported as well.

Linearized check
----------------
The plant of ``components.plant`` with ideal drives (effort = K_a u) is wrapped
in ``control.nlsys`` and linearised with ``control.linearize`` about the hanging
equilibrium (q2 = pi/2, knee straight, the gravity-balancing voltage on the
hip); its u -> theta transfer function (minimal realisation, in the paper's
units) is compared with the identified one: poles and velocity gain k/b.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from components.sampling import SAMPLE_PERIOD

__all__ = [
    "LEAD",
    "KNEE_LOCK_DAMPING",
    "Channel",
    "CHANNELS",
    "Estimate",
    "Validation",
    "LinearizedCheck",
    "Recording",
    "estimate",
    "validate",
    "fit_percent",
    "interval_velocity",
    "read_recording",
    "linearized_check",
    "identification_plant",
    "build_fmus",
    "build_system",
    "simulate_channel",
    "channel_report",
    "plot_channel",
    "identify_recording",
    "identify_simulated",
    "register",
    "run_identify",
]

#: Ballscrew lead of the vertical drive, m per motor revolution (paper, Sec. 2).
LEAD = 0.0127

#: Knee damper coefficient (N*s/m) that keeps the knee straight during the
#: thigh identification: 5e5 N*s/m is 300 N*m*s/rad at the knee, against an
#: excitation torque of a few N*m (creep below 1 mrad per period), and still
#: an explicit-RK4-stable rate (about 3e3 1/s) at the plant's 250 us substep.
KNEE_LOCK_DAMPING = 5.0e5

#: Pole magnitudes (rad/s) of the modes the rigid-body comparison keeps: the
#: band of the excitation (0.2-30 Hz) widened by a decade on both sides.
MODAL_BAND = (0.1, 2000.0)

#: Belt surface far below the foot: no contact during identification, m.
BELT_CLEAR = 10.0

#: Fewest samples a record must have to be identified (0.5 s at 5e-4 s).
MIN_SAMPLES = 1000

#: Relative spread of the time steps of a record that still counts as even.
TIME_STEP_TOLERANCE = 1e-3

#: A sample counts as saturated within this fraction of the record's peak |u|.
SATURATION_BAND = 1e-3


@dataclass(frozen=True)
class Channel:
    """One drive channel: units, the paper's constants, the experiment.

    Attributes
    ----------
    name : str
        ``"hip"`` or ``"thigh"``.
    scale : float
        theta per SI coordinate: hip 2 pi / LEAD motor rad per m, thigh 1.
    si_unit : str
        Unit of the SI link coordinate (``"m"`` or ``"rad"``).
    theta_unit : str
        Unit of theta in the paper's constants.
    paper_b, paper_k : float
        The paper's b/J (1/s) and k/J (theta unit / s^2 / V).
    inertia : float
        Nominal link-side inertia (M_eq, kg, or J2_eff, kg*m^2) that turns the
        normalised constants into the drive gain K_a and the viscous b.
    u_max : float
        The paper's voltage limit, V.
    gravity_regressor : bool
        Fit a cos(theta) term (the thigh's gravity torque).
    """

    name: str
    scale: float
    si_unit: str
    theta_unit: str
    paper_b: float
    paper_k: float
    inertia: float
    u_max: float
    gravity_regressor: bool
    position: str
    velocity: str
    voltage: str
    index: int


def _nominal_inertias() -> tuple[float, float]:
    from components.dynamics import theta2
    from components.parameters import NOMINAL_PLANT as p
    th = theta2(p)
    return p.m0 + p.m1 + p.m2 + p.m3, float(th[2] + 2.0 * th[3])


_M_EQ, _J2_EFF = _nominal_inertias()

CHANNELS: dict[str, Channel] = {
    "hip": Channel("hip", 2.0 * math.pi / LEAD, "m", "motor rad", 44.4, 1610.0, _M_EQ, 8.0,
                   False, "plant.q1", "plant.q1_dot", "hip_drive.u_applied", 0),
    "thigh": Channel("thigh", 1.0, "rad", "rad", 6.5, 10.0, _J2_EFF, 10.0,
                     True, "plant.q2", "plant.q2_dot", "thigh_drive.u_applied", 1),
}


@dataclass(frozen=True)
class Estimate:
    """Identified constants of Eq. (21), J = 1, theta in the paper's unit.

    Attributes
    ----------
    channel : str
    b : float
        b/J, 1/s.
    k : float
        k/J, theta unit / s^2 / V.
    offset : float
        Constant part of tau_d / J, theta unit / s^2.
    gravity : float
        Coefficient of cos(theta) in tau_d / J (thigh), theta unit / s^2.
    coulomb : float
        Coefficient of sign(theta') in tau_d / J, theta unit / s^2 (0 if not fitted).
    residual_rms : float
        rms equation error of the fit, theta unit / s.
    samples : int
    """

    channel: str
    b: float
    k: float
    offset: float = 0.0
    gravity: float = 0.0
    coulomb: float = 0.0
    residual_rms: float = 0.0
    samples: int = 0

    @property
    def J(self) -> float:
        """Normalised inertia (1)."""
        return 1.0

    def transfer_function(self):
        """``control.tf(k, [J, b, 0])``: u (V) -> theta, Eq. (21)."""
        import control
        return control.tf([self.k], [self.J, self.b, 0.0])


@dataclass
class Validation:
    """Open-loop simulation of the identified model on a second record."""

    fit_velocity: float
    fit_position: float
    time: np.ndarray = field(repr=False)
    velocity: np.ndarray = field(repr=False)
    velocity_model: np.ndarray = field(repr=False)
    position: np.ndarray = field(repr=False)
    position_model: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class LinearizedCheck:
    """u -> theta of the linearised plant + ideal drive (paper's units)."""

    poles: tuple
    velocity_gain: float
    b: float
    k: float
    stiffness: float
    transfer_function: object = field(repr=False, compare=False)


@dataclass
class Recording:
    """One record: time (s), voltage (V), position and velocity (paper's theta units)."""

    time: np.ndarray
    voltage: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    source: str = ""


# ---------------------------------------------------------------------------
# Estimation
# ---------------------------------------------------------------------------

def estimate(recording: Recording, channel: str, *, coulomb: bool = False,
             lags: tuple[int, ...] = (-1, 0, 1)) -> Estimate:
    """Least-squares b/J, k/J and tau_d of Eq. (21) from one record.

    Parameters
    ----------
    recording : Recording
        Evenly sampled u, theta, theta' (theta in the paper's unit of ``channel``).
    channel : {"hip", "thigh"}
        Selects the regressors of tau_d (thigh: intercept and cos(theta)).
    coulomb : bool, optional
        Also fit a Coulomb term sign(theta'). Default False (the paper's model).
    lags : tuple of int, optional
        Input lags l of the regressors u[n + l]. Default (-1, 0, 1).

    Returns
    -------
    Estimate

    Notes
    -----
    Fits w[n+1] = alpha w[n] + sum_l beta_l u[n+l] + gamma . phi[n] (module
    docstring) and maps back with b/J = -ln(alpha)/h, k/J = (b/J) sum(beta) / (1 - alpha).
    """
    spec = CHANNELS[channel]
    t, u, w, th = recording.time, recording.voltage, recording.velocity, recording.position
    h = float(np.mean(np.diff(t)))
    lo, hi = -min(min(lags), 0), max(max(lags), 0)
    n = np.arange(lo, len(t) - 1 - hi)
    columns = [w[n]] + [u[n + lag] for lag in lags] + [np.ones(len(n))]
    if spec.gravity_regressor:
        columns.append(np.cos(th[n] / spec.scale))
    if coulomb:
        columns.append(np.sign(w[n]))
    regressors = np.column_stack(columns)
    norms = np.linalg.norm(regressors, axis=0)
    norms[norms == 0.0] = 1.0
    solution, *_ = np.linalg.lstsq(regressors / norms, w[n + 1], rcond=None)
    coef = solution / norms
    residual = w[n + 1] - regressors @ coef
    alpha = float(coef[0])
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"{recording.source or channel}: the record does not show a stable "
                         f"first-order velocity response (alpha = {alpha:.6g}; expected 0 < "
                         f"alpha < 1): check the columns and the excitation")
    b = -math.log(alpha) / h
    gain = b / (1.0 - alpha)
    rest = coef[1 + len(lags):]
    return Estimate(
        channel=channel, b=b, k=gain * float(np.sum(coef[1:1 + len(lags)])),
        offset=gain * float(rest[0]),
        gravity=gain * float(rest[1]) if spec.gravity_regressor else 0.0,
        coulomb=gain * float(rest[-1]) if coulomb else 0.0,
        residual_rms=float(np.sqrt(np.mean(residual ** 2))), samples=len(n))


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """NRMSE fit, 100 (1 - ||y - y_hat|| / ||y - mean(y)||), percent."""
    y, y_hat = np.asarray(y, float), np.asarray(y_hat, float)
    spread = np.linalg.norm(y - np.mean(y))
    if spread == 0.0:
        raise ValueError("fit is undefined for a constant signal (||y - mean(y)|| = 0)")
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread))


def _validation_system(est: Estimate, theta0: float):
    """State space [theta - theta0, theta'] of Eq. (21) with the linearised tau_d.

    Inputs: u (V) and a unit constant (carrying tau_d(theta0) / k). The
    gravity term gamma_g cos(theta / scale) is linearised about theta0.
    """
    import control
    spec = CHANNELS[est.channel]
    stiffness = est.gravity * math.sin(theta0 / spec.scale) / spec.scale
    bias = est.offset + est.gravity * math.cos(theta0 / spec.scale)
    a = np.array([[0.0, 1.0], [-stiffness, -est.b]])
    bmat = np.array([[0.0, 0.0], [est.k, bias]])
    return control.ss(a, bmat, np.eye(2), np.zeros((2, 2)))


def validate(est: Estimate, recording: Recording) -> Validation:
    """Simulate the identified model open loop on ``recording`` and score it.

    Parameters
    ----------
    est : Estimate
    recording : Recording
        A record the estimate was not fitted on.

    Returns
    -------
    Validation
        Velocity and position fits (percent, :func:`fit_percent`) and the traces.
    """
    import control
    t = recording.time - recording.time[0]
    theta0 = float(np.mean(recording.position))
    sys = _validation_system(est, theta0)
    inputs = np.vstack([recording.voltage, np.ones_like(t)])
    x0 = [recording.position[0] - theta0, recording.velocity[0]]
    response = control.forced_response(sys, T=t, U=inputs, X0=x0)
    position_model = response.outputs[0] + theta0
    velocity_model = response.outputs[1]
    return Validation(fit_percent(recording.velocity, velocity_model),
                      fit_percent(recording.position, position_model),
                      recording.time, recording.velocity, velocity_model,
                      recording.position, position_model)


# ---------------------------------------------------------------------------
# Records from files
# ---------------------------------------------------------------------------

def interval_velocity(time: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Mean velocity over each sample interval, (theta[n+1] - theta[n]) / h, at t[n].

    The last sample repeats the one before it (it has no following interval);
    :func:`estimate` accounts for the averaging through its input lags.
    """
    v = np.diff(position) / np.diff(time)
    return np.append(v, v[-1])


def read_recording(path: Path | str, channel: str) -> Recording:
    """Read a user's record: CSV with columns ``time``, ``voltage``, ``position``.

    ``position`` is in the SI link unit of the channel (hip: q1 in m, thigh:
    q2 in rad); it is converted to the paper's theta. An optional
    ``velocity`` column (SI) is used as theta'; otherwise theta' is the
    interval-average velocity of the positions.

    Raises
    ------
    ValueError
        One line naming the file and the problem: unreadable or empty file,
        missing columns, a non-numeric cell, too few samples, time not strictly
        increasing or not evenly spaced, voltage constant or saturated
        throughout.
    """
    path = Path(path)
    spec = CHANNELS[channel]
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the file ({exc.strerror})") from None
    if not rows:
        raise ValueError(f"{path}: the file is empty; expected a header with time, voltage, position")
    header = [cell.strip().split(" ")[0].lower() for cell in rows[0]]
    missing = [c for c in ("time", "voltage", "position") if c not in header]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}; expected time, "
                         f"voltage, position; found {', '.join(header) or 'none'}")
    wanted = ["time", "voltage", "position"] + (["velocity"] if "velocity" in header else [])
    data = _numeric_columns(path, rows[1:], [header.index(c) for c in wanted], wanted)
    _check_record(path, data[0], data[1], spec.u_max)
    position = data[2] * spec.scale
    velocity = data[3] * spec.scale if len(wanted) == 4 else interval_velocity(data[0], position)
    return Recording(data[0], data[1], position, velocity, source=str(path))


def _numeric_columns(path, rows, indices, names) -> list[np.ndarray]:
    values = []
    for line, row in enumerate(rows, start=2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            values.append([float(row[i]) for i in indices])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {line}: expected numbers in columns "
                             f"{', '.join(names)}; got {row!r}") from None
    if len(values) < MIN_SAMPLES:
        raise ValueError(f"{path}: too short: {len(values)} samples; expected at least {MIN_SAMPLES}")
    array = np.array(values)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{path}: contains non-finite values (nan or inf)")
    return [array[:, j] for j in range(array.shape[1])]


def _check_record(path, time, voltage, u_max) -> None:
    steps = np.diff(time)
    if np.any(steps <= 0.0):
        bad = int(np.argmax(steps <= 0.0))
        raise ValueError(f"{path}: time is not strictly increasing at data row {bad + 2} "
                         f"(t = {time[bad]!r} then {time[bad + 1]!r})")
    mean = float(np.mean(steps))
    spread = float(np.max(np.abs(steps - mean)))
    if spread > TIME_STEP_TOLERANCE * mean:
        raise ValueError(f"{path}: time steps are uneven: {np.min(steps):.6g} to {np.max(steps):.6g} s; "
                         f"expected one step within {TIME_STEP_TOLERANCE:.0e} relative")
    peak = float(np.max(np.abs(voltage)))
    if peak == 0.0 or np.ptp(voltage) == 0.0:
        raise ValueError(f"{path}: voltage is constant ({voltage[0]!r} V) throughout; "
                         f"nothing to identify")
    saturated = np.abs(voltage) >= u_max * (1.0 - SATURATION_BAND)
    if np.mean(saturated) > 0.9:
        raise ValueError(f"{path}: voltage is saturated at the +-{u_max:g} V limit in "
                         f"{100.0 * np.mean(saturated):.0f} % of the samples; "
                         f"expected an excitation inside the amplifier limit")


# ---------------------------------------------------------------------------
# Linearized check (components, python-control)
# ---------------------------------------------------------------------------

def _rigid_body_constants(num, den) -> tuple[float, float, float]:
    """k/J, b/J and stiffness/J of the low-frequency expansion of 1/G(s).

    1/G(s) = c0 + c1 s + c2 s^2 + O(s^3) matched to (kappa + b s + J s^2) / k,
    which is exactly G for a second-order G and its rigid-body part otherwise.
    """
    n = np.trim_zeros(np.asarray(num, float), "f")[::-1]
    d = np.trim_zeros(np.asarray(den, float), "f")[::-1]
    n = np.pad(n, (0, 3))
    d = np.pad(d, (0, 3))
    c0 = d[0] / n[0]
    c1 = (d[1] - c0 * n[1]) / n[0]
    c2 = (d[2] - c1 * n[1] - c0 * n[2]) / n[0]
    return 1.0 / c2, c1 / c2, c0 / c2


def linearized_check(channel: str, plant=None, gains: tuple[float, float] | None = None
                     ) -> LinearizedCheck:
    """Linearise plant + ideal drives about the hanging equilibrium; u -> theta of ``channel``.

    Parameters
    ----------
    channel : {"hip", "thigh"}
    plant : components.parameters.PlantParameters, optional
        None: the nominal plant in the identification set-up (belt clear, knee
        damper ``KNEE_LOCK_DAMPING``).
    gains : (float, float), optional
        Drive gains K_a1 (N/V), K_a2 (N*m/V); None: the nominal drives.

    Returns
    -------
    LinearizedCheck
        Poles of the minimal u -> theta transfer function, its velocity gain
        k/b (theta unit / s / V), and k/J, b/J, stiffness/J of its rigid-body
        part (:func:`_rigid_body_constants`).
    """
    import control
    from components.actuator import HIP_DRIVE, THIGH_DRIVE
    from components.parameters import NOMINAL_PLANT
    from components.plant import plant_rhs
    spec = CHANNELS[channel]
    p = plant if plant is not None else identification_plant(NOMINAL_PLANT)
    k1, k2 = gains or (HIP_DRIVE.gain, THIGH_DRIVE.gain)
    scales = np.array([CHANNELS["hip"].scale, CHANNELS["thigh"].scale])

    def update(t, x, u, params):
        return plant_rhs(t, x, (k1 * u[0], k2 * u[1]), p)

    def output(t, x, u, params):
        return scales * x[:2]

    sys = control.nlsys(update, output, states=6, inputs=["u1", "u2"],
                        outputs=["theta1", "theta2"], name="rig")
    x_eq = np.array([p.q1_start, math.pi / 2, 0.0, 0.0, 0.0, 0.0])
    u_eq = np.array([-(p.m1 + p.m2 + p.m3) * p.g / k1, 0.0])
    lin = control.linearize(sys, x_eq, u_eq)
    siso = control.minreal(control.ss2tf(lin[spec.index, spec.index]), tol=1e-6, verbose=False)
    reduced = _modal_truncation(siso)
    k, b, stiffness = _rigid_body_constants(reduced.num[0][0], reduced.den[0][0])
    poles = tuple(complex(z) for z in np.sort_complex(siso.poles()))
    return LinearizedCheck(poles=poles, velocity_gain=k / b, b=b, k=k, stiffness=stiffness,
                           transfer_function=reduced)


def _modal_truncation(tf):
    """Keep the modes of ``tf`` at the origin or with |pole| in ``MODAL_BAND``.

    Drops the knee-lock modes of the identification set-up: the creep of the
    damper-held knee under the shank's gravity (about 0.01 1/s) and the fast
    relative knee mode (about 3e3 1/s), neither of which Eq. (21) has.
    """
    import control
    from scipy.signal import invres, residue
    residues, poles, direct = residue(tf.num[0][0], tf.den[0][0])
    keep = [(abs(p) < 1e-9) or (MODAL_BAND[0] <= abs(p) <= MODAL_BAND[1]) for p in poles]
    num, den = invres(residues[keep], poles[keep], direct)
    return control.tf(np.real_if_close(num).real, np.real_if_close(den).real)


def identification_plant(plant):
    """The plant of the identification set-up: belt clear, knee held straight."""
    return replace(plant, belt_z=BELT_CLEAR, b_flex=KNEE_LOCK_DAMPING,
                   b_ext=KNEE_LOCK_DAMPING).validated()


# ---------------------------------------------------------------------------
# Simulated experiment (FMUs + master)
# ---------------------------------------------------------------------------

_FMU_SCRIPTS = ("prosthesis_rig_linear_actuator.py", "prosthesis_rig_rotary_actuator.py",
                "prosthesis_rig_plant.py", "prosthesis_rig_excitation.py")

#: Excitation.signal codes.
_SIGNALS = {"multisine": 0, "chirp": 1, "prbs": 2}


def build_fmus(dest: Path | str) -> list[Path]:
    """Build the four FMUs of the identification systems into ``dest``.

    Build them once per process: pythonfmu shares one interpreter between
    FMUs, and FMUs built from different ``components`` sources refuse to run
    side by side (``prosthesis_rig_fmi`` source stamp).
    """
    from cosim.rig.build import build_fmu, project_root
    return [build_fmu(project_root() / "fmus" / script, dest) for script in _FMU_SCRIPTS]


def build_system(channel: str, dest: Path | str, fmus: list[Path] | None = None) -> Path:
    """Write ``dest/identify_<channel>.ssp`` (the SSD and the FMUs) and return it.

    Parameters
    ----------
    channel : {"hip", "thigh"}
    dest : path
        Output folder (created).
    fmus : list of Path, optional
        From :func:`build_fmus`; None: built now.
    """
    from cosim.rig.build import project_root
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    archive = dest / f"identify_{channel}.ssp"
    with tempfile.TemporaryDirectory(prefix="cosim-identify-") as tmp:
        fmus = fmus or build_fmus(tmp)
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(project_root() / "ssp" / f"identify_{channel}.ssd", "SystemStructure.ssd")
            for fmu in fmus:
                zf.write(fmu, f"resources/{Path(fmu).name}")
    return archive


def simulate_channel(archive: Path | str, channel: str, signal: str, *,
                     stop_time: float | None = None, output_dir: Path | str | None = None,
                     overrides: dict | None = None) -> Recording:
    """Run one identification experiment through the master and return its record.

    Parameters
    ----------
    archive : path
        From :func:`build_system`.
    channel : {"hip", "thigh"}
    signal : {"multisine", "chirp", "prbs"}
    stop_time : float, optional
        None: the SSD's (8 s).
    output_dir : path, optional
        Where the master writes its CSV and JSON; None: a temporary folder.
    overrides : dict, optional
        Further ``instance.variable`` values.

    Raises
    ------
    RuntimeError
        If the run stops early (the master's message).
    """
    from cosim.master import simulate
    spec = CHANNELS[channel]
    values = {"excitation.signal": _SIGNALS[signal]}
    if stop_time is not None:
        values["excitation.duration"] = float(stop_time)
    values.update(overrides or {})
    with tempfile.TemporaryDirectory(prefix="cosim-identify-run-") as tmp:
        result = simulate(archive, stop_time=stop_time, step_size=SAMPLE_PERIOD, overrides=values,
                          record=[spec.position, spec.velocity, spec.voltage, "plant.q3"],
                          output_dir=output_dir or tmp, keep_data=True,
                          name=f"identify_{channel}_{signal}", metrics=False)
    if not result.success:
        raise RuntimeError(f"identification run {channel}/{signal} failed: {result.message}")
    data = result.data
    return Recording(np.asarray(result.time, float), np.asarray(data[spec.voltage], float),
                     np.asarray(data[spec.position], float) * spec.scale,
                     np.asarray(data[spec.velocity], float) * spec.scale,
                     source=f"simulated {channel} {signal}")


# ---------------------------------------------------------------------------
# Reports, plots, top level
# ---------------------------------------------------------------------------

def channel_report(est: Estimate, val: Validation, lin: LinearizedCheck | None = None) -> dict:
    """The JSON entry of one channel: identified, paper and SI values side by side."""
    spec = CHANNELS[est.channel]
    si_unit = spec.si_unit
    effort, damping = ("N/V", "N.s/m") if si_unit == "m" else ("N.m/V", "N.m.s/rad")

    def si(b, k):
        return {"b_over_J": b, "k_over_J": k / spec.scale, "K_a": k / spec.scale * spec.inertia,
                "b_viscous": b * spec.inertia}

    entry = {
        "J": est.J, "b": est.b, "k": est.k, "fit": val.fit_velocity,
        "fit_position": val.fit_position,
        "units": {"J": "1 (normalised)", "b": "1/s", "k": f"{spec.theta_unit}/s^2/V",
                  "fit": "percent, velocity NRMSE on the validation record",
                  "theta": "ballscrew motor angle, rad = q1 * 2 pi / 0.0127 m"
                  if spec.name == "hip" else "thigh angle q2, rad"},
        "paper": {"J": 1.0, "b": spec.paper_b, "k": spec.paper_k},
        "error_percent": {"b": 100.0 * (est.b / spec.paper_b - 1.0),
                          "k": 100.0 * (est.k / spec.paper_k - 1.0)},
        "tau_d": {"offset": est.offset, "gravity_cos": est.gravity, "coulomb": est.coulomb,
                  "unit": f"{spec.theta_unit}/s^2"},
        "velocity_gain": est.k / est.b,
        "si": si(est.b, est.k), "paper_si": si(spec.paper_b, spec.paper_k),
        "si_units": {"b_over_J": "1/s", "k_over_J": f"{si_unit}/s^2/V", "K_a": effort,
                     "b_viscous": damping, "inertia": spec.inertia,
                     "inertia_unit": "kg (M_eq)" if si_unit == "m" else "kg.m2 (J2_eff, q3 = 0)"},
        "samples": est.samples, "residual_rms": est.residual_rms,
    }
    if lin is not None:
        entry["linearized"] = {"poles": [[p.real, p.imag] for p in lin.poles], "b": lin.b,
                               "k": lin.k, "stiffness": lin.stiffness,
                               "velocity_gain": lin.velocity_gain}
    return entry


def plot_channel(est: Estimate, val: Validation, lin: LinearizedCheck | None,
                 output_dir: Path) -> list[Path]:
    """Bode plot (identified, paper, linearized) and validation time plot; PNG paths."""
    import control
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    spec = CHANNELS[est.channel]
    omega = np.logspace(-1, 3, 400)
    systems = [(est.transfer_function(), "identified"),
               (control.tf([spec.paper_k], [1.0, spec.paper_b, 0.0]), "paper Sec. 5.2")]
    if lin is not None:
        systems.append((lin.transfer_function, "linearized plant"))
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for sys, label in systems:
        response = control.frequency_response(sys, omega)
        ax_mag.loglog(omega, np.abs(response.complex).ravel(), label=label)
        ax_phase.semilogx(omega, np.degrees(np.unwrap(np.angle(response.complex).ravel())))
    ax_mag.set_ylabel(f"|theta/u| ({spec.theta_unit}/V)")
    ax_phase.set_ylabel("phase (deg)")
    ax_phase.set_xlabel("omega (rad/s)")
    ax_mag.legend()
    ax_mag.set_title(f"{spec.name}: u -> theta, Eq. (21)")
    bode = output_dir / f"identify_{spec.name}_bode.png"
    fig.savefig(bode, dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(val.time, val.velocity, label="recorded")
    ax.plot(val.time, val.velocity_model, "--", label=f"model (fit {val.fit_velocity:.1f} %)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"theta' ({spec.theta_unit}/s)")
    ax.set_title(f"{spec.name}: validation record, open-loop simulation (forced_response)")
    ax.legend()
    timeplot = output_dir / f"identify_{spec.name}_validation.png"
    fig.savefig(timeplot, dpi=100)
    plt.close(fig)
    return [bode, timeplot]


def _split(recording: Recording) -> tuple[Recording, Recording]:
    half = len(recording.time) // 2

    def part(sl):
        return Recording(recording.time[sl], recording.voltage[sl], recording.position[sl],
                         recording.velocity[sl], recording.source)
    return part(slice(0, half)), part(slice(half, None))


def identify_recording(path: Path | str, channel: str, output_dir: Path | str, *,
                       coulomb: bool = False, plots: bool = True) -> dict:
    """Identify ``channel`` from a user's CSV (first half: estimation, second: validation).

    Returns the report dict (also written to ``output_dir/identify.json``).
    """
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    fit_part, check_part = _split(read_recording(path, channel))
    est = estimate(fit_part, channel, coulomb=coulomb)
    val = validate(est, check_part)
    report = {channel: channel_report(est, val),
              "source": {"data": str(path), "estimation": "first half", "validation": "second half"}}
    if plots:
        report[channel]["plots"] = [str(p) for p in plot_channel(est, val, None, output_dir)]
    _write_json(output_dir / "identify.json", report)
    return report


def identify_simulated(channels: tuple[str, ...], output_dir: Path | str, *,
                       stop_time: float | None = None, coulomb: bool = False,
                       plots: bool = True) -> dict:
    """Identify ``channels`` on the simulated rig (FMUs + master); write identify.json.

    Estimation on a multisine record, validation on a chirp record (both
    ``stop_time`` long; None: the SSDs' 8 s).
    """
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    report = {}
    with tempfile.TemporaryDirectory(prefix="cosim-identify-fmus-") as tmp:
        fmus = build_fmus(tmp)
        archives = {channel: build_system(channel, output_dir, fmus) for channel in channels}
    for channel in channels:
        archive = archives[channel]
        est = estimate(simulate_channel(archive, channel, "multisine", stop_time=stop_time),
                       channel, coulomb=coulomb)
        val = validate(est, simulate_channel(archive, channel, "chirp", stop_time=stop_time))
        lin = linearized_check(channel)
        report[channel] = channel_report(est, val, lin)
        if plots:
            report[channel]["plots"] = [str(p) for p in plot_channel(est, val, lin, output_dir)]
    report["source"] = {"data": "simulated rig", "estimation": "Schroeder multisine",
                        "validation": "logarithmic chirp", "sample_time": SAMPLE_PERIOD,
                        "setup": f"belt_z = {BELT_CLEAR} m, knee damper {KNEE_LOCK_DAMPING} N.s/m"}
    _write_json(output_dir / "identify.json", report)
    return report


def _write_json(path: Path, report: dict) -> None:
    path.write_text(json.dumps(report, indent=2, default=float) + "\n")


def _summary_lines(report: dict) -> list[str]:
    lines = []
    for channel in ("hip", "thigh"):
        if channel in report:
            e = report[channel]
            lines.append(f"{channel}: b/J = {e['b']:.4g} 1/s (paper {e['paper']['b']:g}, "
                         f"{e['error_percent']['b']:+.1f} %), k/J = {e['k']:.4g} "
                         f"{e['units']['k']} (paper {e['paper']['k']:g}, "
                         f"{e['error_percent']['k']:+.1f} %), fit {e['fit']:.1f} %")
    return lines


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def register(subparsers) -> None:
    """Add ``cosim identify`` to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "identify", help="identify the actuator models of Eq. (21) (b/J, k/J) with python-control",
        description="Excite the simulated rig open loop (multisine for estimation, chirp for "
                    "validation), estimate J, b, k of Eq. (21) by least squares, validate with "
                    "python-control and compare with the paper and the linearized plant; or do "
                    "the same on a recorded CSV (columns time, voltage, position).",
        epilog="examples:\n  cosim identify --output-dir results/identify\n"
               "  cosim identify --channel thigh --stop-time 4\n"
               "  cosim identify --data rig_hip.csv --channel hip",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("results") / "identify",
                        help="where identify.json and the plots go (default: results/identify)")
    parser.add_argument("--channel", choices=("hip", "thigh", "both"), default="both",
                        help="channel to identify (default both; --data needs hip or thigh)")
    parser.add_argument("--data", type=Path, default=None,
                        help="CSV record (time s, voltage V, position m or rad) instead of "
                             "the simulated rig")
    parser.add_argument("--stop-time", type=float, default=None,
                        help="length of each simulated record, s (default: the SSD's 8 s)")
    parser.add_argument("--coulomb", action="store_true",
                        help="also fit a Coulomb friction term sign(theta')")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.set_defaults(handler=run_identify)


def run_identify(args) -> int:
    """Handler of ``cosim identify``; returns the exit status."""
    import sys
    try:
        if args.data is not None:
            if args.channel == "both":
                raise ValueError("--data needs --channel hip or --channel thigh")
            report = identify_recording(args.data, args.channel, args.output_dir,
                                        coulomb=args.coulomb, plots=not args.no_plots)
        else:
            channels = ("hip", "thigh") if args.channel == "both" else (args.channel,)
            report = identify_simulated(channels, args.output_dir, stop_time=args.stop_time,
                                        coulomb=args.coulomb, plots=not args.no_plots)
    except (ValueError, RuntimeError) as exc:
        print(f"cosim: error: {exc}", file=sys.stderr)
        return 1
    for line in _summary_lines(report):
        print(line)
    print(f"wrote {Path(args.output_dir) / 'identify.json'}")
    return 0
