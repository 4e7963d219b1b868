"""Estimation of the actuator model of Eq. (21) of the paper for ``cosim identify``.

Model, one channel at a time (J normalised to 1)::

    J theta'' + b theta' = k u + tau_d,   tau_d / J = offset + gravity cos(theta) (+ coulomb sign(theta'))

With the voltage held over each sample interval (zero-order hold, as the
sampled amplifier command is) the model integrates exactly, so both
estimators below give back the continuous constants exactly from noise-free
data.  Input lags u[n + l], l = -1, 0, 1, make them insensitive to a
one-sample offset between the recorded u and theta (the master's recording
instant, a user's logger).

Output error (default; :func:`estimate_output_error`)
    Fits the **positions** theta[n] simulated from the recorded u (and the
    recorded cos(theta) for the gravity term) to the recorded positions: for a
    given b/J the simulated positions are linear in k/J, the tau_d terms and
    the initial state, so a one-dimensional search over b/J with a linear least
    squares fit inside (variable projection) finds the minimum.  White noise
    on the measured positions enters only the fitted output, so the estimate
    stays consistent: no numerical differentiation enters the fit.
Equation error (:func:`estimate`)
    The linear least-squares fit of the exactly discretised velocity equation::

        w[n+1] = alpha w[n] + sum_l beta_l u[n+l] + gamma_0 + gamma_g cos(theta[n]) (+ gamma_c sign(w[n]))

    with alpha = exp(-(b/J) h), mapped back with b/J = -ln(alpha)/h,
    k/J = (b/J) sum_l beta_l / (1 - alpha).  Exact and fast on a noise-free
    measured velocity (the simulated rig's), but noise on w biases alpha
    toward 0 (1 um of hip position noise differenced at 5e-4 s raises b/J
    about threefold).

Validation (:func:`validate`) simulates the identified model open loop with
``control.forced_response`` on a second record and scores it on the velocity
(:func:`fit_percent`); theta is the integral of w, so an open-loop integrator
turns a small offset into a ramp that would dominate a position fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .identify_signals import CHANNELS, Recording

__all__ = ["METHODS", "Estimate", "Validation", "estimate",
           "estimate_output_error", "estimate_by", "validate", "fit_percent"]

#: The estimators by their ``--method`` name.
METHODS = ("output-error", "equation-error")

#: Search range of b/J for the output-error fit, 1/s (times 1/h at the top).
B_RANGE = (1e-3, 2.0)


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
        rms residual of the fit: theta unit / s (equation error, on the
        velocity) or theta unit (output error, on the position).
    samples : int
    method : str
        The estimator, one of ``METHODS``.
    """

    channel: str
    b: float
    k: float
    offset: float = 0.0
    gravity: float = 0.0
    coulomb: float = 0.0
    residual_rms: float = 0.0
    samples: int = 0
    method: str = "equation-error"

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
        residual_rms=float(np.sqrt(np.mean(residual ** 2))), samples=len(n),
        method="equation-error")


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


def estimate_output_error(recording: Recording, channel: str, *, coulomb: bool = False,
                          lags: tuple[int, ...] = (-1, 0, 1)) -> Estimate:
    """b/J, k/J and tau_d of Eq. (21) fitted to the recorded positions (output error).

    Parameters
    ----------
    recording : Recording
        Evenly sampled u and theta; theta' only for the sign of a Coulomb term.
    channel : {"hip", "thigh"}
        Selects the tau_d terms (thigh: intercept and cos(theta)).
    coulomb : bool, optional
        Also fit a Coulomb term sign(theta'). Default False (the paper's model).
    lags : tuple of int, optional
        Input lags l of the drive terms u[n + l]. Default (-1, 0, 1).

    Notes
    -----
    Every drive term d[n] (u[n + l], 1, cos(theta[n]), sign(theta'[n])), held
    over [t_n, t_n+1), moves theta through the exact zero-order-hold
    discretisation of 1 / (s (s + b)) (:func:`_hold_response`); with the free
    response theta0 + w0 (1 - alpha^n) / b the simulated positions are
    linear in k_l, tau_d and (theta0, w0) for a fixed b.  b is the minimiser
    of the residual over a log grid, refined by bounded Brent search.
    """
    from scipy.optimize import minimize_scalar
    spec = CHANNELS[channel]
    t, theta = recording.time, recording.position
    h = float(np.mean(np.diff(t)))
    index = np.arange(len(t))
    drives = [np.take(recording.voltage, index + lag, mode="clip") for lag in lags]
    drives.append(np.ones(len(t)))
    if spec.gravity_regressor:
        drives.append(np.cos(theta / spec.scale))
    if coulomb:
        drives.append(np.sign(recording.velocity))

    def residual(log_b):
        return _projection(math.exp(log_b), h, drives, theta)[1]

    lo, hi = math.log(B_RANGE[0]), math.log(B_RANGE[1] / h)
    grid = np.linspace(lo, hi, 80)
    costs = [residual(g) for g in grid]
    best = int(np.argmin(costs))
    if best in (0, len(grid) - 1):
        raise ValueError(f"{recording.source or channel}: the record does not show a first-order "
                         f"velocity response (best b/J at the end of the search range "
                         f"{B_RANGE[0]:g}..{B_RANGE[1] / h:g} 1/s): check the columns, their units "
                         f"and the excitation")
    found = minimize_scalar(residual, bounds=(grid[best - 1], grid[best + 1]), method="bounded",
                            options={"xatol": 1e-7})
    b = math.exp(found.x)
    coef, cost = _projection(b, h, drives, theta)
    n_lags = len(lags)
    rest = coef[n_lags:]
    return Estimate(
        channel=channel, b=b, k=float(np.sum(coef[:n_lags])), offset=float(rest[0]),
        gravity=float(rest[1]) if spec.gravity_regressor else 0.0,
        coulomb=float(rest[-3]) if coulomb else 0.0,
        residual_rms=math.sqrt(cost / len(t)), samples=len(t), method="output-error")


def _hold_response(b: float, h: float, drive: np.ndarray) -> np.ndarray:
    """theta[n] of theta'' + b theta' = d, d held over each interval, from rest at 0."""
    from scipy.signal import lfilter
    alpha = math.exp(-b * h)
    c1 = h / b - (1.0 - alpha) / b ** 2
    c2 = (1.0 - alpha) / b ** 2 - alpha * h / b
    return lfilter([0.0, c1, c2], [1.0, -(1.0 + alpha), alpha], drive)


def _projection(b, h, drives, theta) -> tuple[np.ndarray, float]:
    """Least-squares coefficients (drives, theta0, w0) for a fixed b and the squared residual."""
    alpha_n = np.exp(-b * h * np.arange(len(theta)))
    columns = [_hold_response(b, h, d) for d in drives] + [np.ones(len(theta)),
                                                           (1.0 - alpha_n) / b]
    design = np.column_stack(columns)
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0.0] = 1.0
    solution, *_ = np.linalg.lstsq(design / norms, theta, rcond=None)
    coef = solution / norms
    error = theta - design @ coef
    return coef, float(error @ error)


def estimate_by(method: str, recording: Recording, channel: str, *, coulomb: bool = False
                ) -> Estimate:
    """:func:`estimate_output_error` or :func:`estimate` by ``METHODS`` name."""
    if method not in METHODS:
        raise ValueError(f"unknown estimator {method!r}; expected one of {', '.join(METHODS)}")
    fit = estimate_output_error if method == "output-error" else estimate
    return fit(recording, channel, coulomb=coulomb)
