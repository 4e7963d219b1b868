"""Independent-joint sliding mode controller (IJ-SMC), Sec. 4 of the paper.

Each actuated joint is treated as the decoupled actuator model of Eq. (21),

    J theta_ddot + b theta_dot = k u + tau_d,

and is driven by the sliding mode law of Eq. (22) with the signum replaced by
a saturation of boundary-layer width phi (as the paper does "to limit
chattering"):

    e = theta_d - theta,            s = e_dot + lambda e,
    u = (J / k) [ (theta_d_ddot + lambda theta_d_dot)
                  + (b / J - lambda) theta_dot + eta sat(s / phi) ],

followed by the amplifier's voltage limit, u_applied = clip(u, -u_max, u_max).
(The text after Eq. (22) prints the feedforward as "theta_d_dot + lambda
theta_d_dot"; the law itself has theta_d_ddot, which is what is implemented.)

Reaching law. Substituting the law into Eq. (21) (no voltage saturation) gives

    s_dot = -eta sat(s / phi) - tau_d / J,

so with |tau_d / J| <= D < eta, |s| decreases at least at the rate eta - D
while |s| > phi, reaches the boundary layer within (|s(0)| - phi) / (eta - D)
and never leaves it; inside it, |s| ultimately stays below phi D / eta.

Channels and signs. Channel 1 controls the hip slide q1 (m, positive down),
channel 2 the thigh angle q2 (rad, from the horizontal, positive down). Both
act on the interface coordinate directly: the drives produce the generalized
forces F1 = ka1 u1 along +q1 and tau2 = ka2 u2 along +q2 (docs/architecture.md, Plant:
"F1 and tau2 are generalized forces along +q1 and +q2"; Eq. (1) has K_a u_a on
its right-hand side), so k > 0 means that a positive voltage accelerates the
coordinate in its positive direction, as Eq. (21) requires. Gravity (along
+q1) and the ground reaction (along -q1) are part of tau_d.

Units: the paper's constants in SI
----------------------------------

The paper (Sec. 5.2) identifies the constants of Eq. (21) as J1 = 1, b1 = 44.4,
k1 = 1610 (vertical) and J2 = 1, b2 = 6.5, k2 = 10 (rotary), with the gains
eta1 = 1e4, lambda1 = 90, phi1 = 166 and eta2 = 50, lambda2 = 10, phi2 = 0.5.
The units it prints are not consistent; `docs/controllers.md` (section 3)
shows that only one reading is physical: J = 1 is a normalisation (so b means
b/J in 1/s and k means k/J), the vertical variable is the **ballscrew motor
angle** theta1 in rad and the rotary variable is the **thigh angle** q2 in rad.

Channel 2 is therefore already in SI: k2 = 10 rad/s^2/V, eta2 = 50 rad/s^2,
phi2 = 0.5 rad/s, b2 = 6.5 1/s, lambda2 = 10 1/s.

Channel 1 is converted to metres of q1. The ballscrew (lead p = 12.7 mm/rev)
gives theta1 = n q1 with n = 2 pi / p = 494.7 rad/m. Substitute theta = n x into
Eq. (21) and divide by n:

    J x_ddot + b x_dot = (k / n) u + tau_d / n,

so the same actuator in metres has k_SI = k / n, with J and b unchanged. In the
law, every term in the bracket except the switching term is linear in theta
and picks up the factor n; the sliding variable is s_theta = n s_x; hence

    u = (J / k) [ n (x_d_ddot + lambda x_d_dot + (b/J - lambda) x_dot)
                  + eta sat(n s_x / phi) ]
      = (J / k_SI) [ (x_d_ddot + lambda x_d_dot + (b/J - lambda) x_dot)
                     + eta_SI sat(s_x / phi_SI) ],

with k_SI = k / n, eta_SI = eta / n and phi_SI = phi / n; J, b and lambda (all
per second or unit-free) do not change. The voltage is the same for the same
motion, exactly. Numerically:

| constant | paper (motor rad) | SI (m of q1) |
|---|---|---|
| J1 | 1 | 1 |
| b1 | 44.4 1/s | 44.4 1/s |
| k1 | 1610 rad/s^2/V | 3.2543 m/s^2/V |
| eta1 | 1e4 rad/s^2 | 20.213 m/s^2 |
| lambda1 | 90 1/s | 90 1/s |
| phi1 | 166 rad/s | 0.33553 m/s |

`SmcChannel.rescaled` performs this conversion for any scale factor, and
`PAPER_HIP_CHANNEL_MOTOR_RAD.rescaled(MOTOR_RAD_PER_METRE)` gives the SI
defaults of `IjsmcParameters`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import NamedTuple, Sequence

from .kernel_loader import KERNELS as K

__all__ = [
    "BALLSCREW_LEAD",
    "MOTOR_RAD_PER_METRE",
    "SmcChannel",
    "SmcOutput",
    "IjsmcParameters",
    "IjsmcOutput",
    "PAPER_HIP_CHANNEL_MOTOR_RAD",
    "PAPER_THIGH_CHANNEL",
    "sliding_variable",
    "smc_voltage",
    "ijsmc_control",
]

BALLSCREW_LEAD = 0.0127
"""Lead of the vertical ballscrew, m per motor revolution (paper, Sec. 2)."""

MOTOR_RAD_PER_METRE = 2.0 * math.pi / BALLSCREW_LEAD
"""Ballscrew ratio n = 2 pi / p: motor angle in rad per metre of q1."""


def _require_positive(owner: str, name: str, value: float) -> None:
    """Raise ValueError unless ``value`` is a positive finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(
            f"{owner} parameter {name} must be a positive finite number; got {value!r}"
        )


@dataclass(frozen=True)
class SmcChannel:
    """Constants and gains of one IJ-SMC channel, Eq. (21)-(22).

    Units are those of the channel's position variable theta (written [th]).

    Parameters
    ----------
    J : float
        Inertia of Eq. (21); the paper normalises it to 1, so only b/J and
        k/J matter. Unit-free.
    b : float
        Viscous coefficient of Eq. (21), 1/s when J = 1.
    k : float
        Input gain of Eq. (21), [th]/s^2/V when J = 1. Positive: a positive
        voltage accelerates +theta.
    eta : float
        Switching gain of Eq. (22), [th]/s^2; must exceed the bound on
        |tau_d / J|.
    lambda_ : float
        Slope lambda of the sliding variable s = e_dot + lambda e, 1/s.
    phi : float
        Boundary-layer width of sat(s / phi), [th]/s.
    u_max : float
        Amplifier voltage limit, V.
    """

    J: float
    b: float
    k: float
    eta: float
    lambda_: float
    phi: float
    u_max: float

    def __post_init__(self) -> None:
        for field in fields(self):
            _require_positive("SmcChannel", field.name, getattr(self, field.name))

    def rescaled(self, scale: float) -> "SmcChannel":
        """Return the same law for the position variable x = theta / scale.

        With theta = scale * x, Eq. (21) divided by ``scale`` keeps J and b
        and has k / scale; in Eq. (22) the switching term becomes
        (eta / scale) sat(s_x / (phi / scale)). The voltage for a given
        motion is unchanged (see the module docstring).

        Parameters
        ----------
        scale : float
            Positive factor n with theta = n x (e.g. `MOTOR_RAD_PER_METRE` to
            go from motor rad to metres of q1).

        Returns
        -------
        SmcChannel
            The channel in units of x.
        """
        _require_positive("SmcChannel.rescaled", "scale", scale)
        return replace(self, k=self.k / scale, eta=self.eta / scale, phi=self.phi / scale)


PAPER_HIP_CHANNEL_MOTOR_RAD = SmcChannel(
    J=1.0, b=44.4, k=1610.0, eta=1.0e4, lambda_=90.0, phi=166.0, u_max=8.0
)
"""Vertical channel as published (Sec. 5.2), theta = ballscrew motor angle in rad."""

PAPER_THIGH_CHANNEL = SmcChannel(
    J=1.0, b=6.5, k=10.0, eta=50.0, lambda_=10.0, phi=0.5, u_max=10.0
)
"""Rotary channel as published (Sec. 5.2), theta = thigh angle q2 in rad (SI)."""

_HIP_SI = PAPER_HIP_CHANNEL_MOTOR_RAD.rescaled(MOTOR_RAD_PER_METRE)


class SmcOutput(NamedTuple):
    """Result of one channel of Eq. (22)."""

    u: float
    """Applied (saturated) voltage, V."""
    u_command: float
    """Voltage before the amplifier limit, V."""
    s: float
    """Sliding variable s = e_dot + lambda e, [th]/s."""


def sliding_variable(
    lambda_: float, theta_ref: float, theta_ref_dot: float, theta: float, theta_dot: float
) -> float:
    """Sliding variable s = e_dot + lambda e with e = theta_d - theta (Sec. 4)."""
    return K.smc_sliding_variable(lambda_, theta_ref, theta_ref_dot, theta, theta_dot)


def smc_voltage(
    channel: SmcChannel,
    theta_ref: float,
    theta_ref_dot: float,
    theta_ref_ddot: float,
    theta: float,
    theta_dot: float,
) -> SmcOutput:
    """Evaluate the boundary-layer sliding mode law, Eq. (22), for one channel.

    Parameters
    ----------
    channel : SmcChannel
        Constants and gains, in the units of theta.
    theta_ref, theta_ref_dot, theta_ref_ddot : float
        Reference theta_d and its first two time derivatives.
    theta, theta_dot : float
        Measured position and velocity.

    Returns
    -------
    SmcOutput
        ``u`` = clip(u_command, -u_max, u_max), ``u_command`` of Eq. (22) and
        the sliding variable ``s``.
    """
    return SmcOutput(*K.smc_law(channel.J, channel.b, channel.k, channel.eta, channel.lambda_,
                                channel.phi, channel.u_max, theta_ref, theta_ref_dot,
                                theta_ref_ddot, theta, theta_dot))


@dataclass(frozen=True)
class IjsmcParameters:
    """IJ-SMC parameters in the SI units of the FMI interface.

    Field names are the IJSMC FMU's parameter names (docs/architecture.md). Channel 1 is
    the hip slide in m of q1, channel 2 the thigh angle in rad of q2.
    Defaults are the paper's Sec. 5.2 values, channel 1 converted from motor
    rad to metres as derived in the module docstring.

    Parameters
    ----------
    J1, b1, k1, eta1, lambda1, phi1 : float
        Channel 1: unit-free, 1/s, m/s^2/V, m/s^2, 1/s, m/s.
    J2, b2, k2, eta2, lambda2, phi2 : float
        Channel 2: unit-free, 1/s, rad/s^2/V, rad/s^2, 1/s, rad/s.
    u1_max, u2_max : float
        Amplifier voltage limits, V (+-8 V vertical, +-10 V rotary).

    Raises
    ------
    ValueError
        If any value is not a positive finite number; the message names the
        parameter and its value.
    """

    J1: float = _HIP_SI.J
    b1: float = _HIP_SI.b
    k1: float = _HIP_SI.k
    eta1: float = _HIP_SI.eta
    lambda1: float = _HIP_SI.lambda_
    phi1: float = _HIP_SI.phi
    J2: float = PAPER_THIGH_CHANNEL.J
    b2: float = PAPER_THIGH_CHANNEL.b
    k2: float = PAPER_THIGH_CHANNEL.k
    eta2: float = PAPER_THIGH_CHANNEL.eta
    lambda2: float = PAPER_THIGH_CHANNEL.lambda_
    phi2: float = PAPER_THIGH_CHANNEL.phi
    u1_max: float = _HIP_SI.u_max
    u2_max: float = PAPER_THIGH_CHANNEL.u_max

    def __post_init__(self) -> None:
        for field in fields(self):
            _require_positive("IJ-SMC", field.name, getattr(self, field.name))

    @classmethod
    def from_channels(cls, hip: SmcChannel, thigh: SmcChannel) -> "IjsmcParameters":
        """Build the flat parameter set from two channels (hip in m, thigh in rad)."""
        return cls(
            J1=hip.J, b1=hip.b, k1=hip.k, eta1=hip.eta, lambda1=hip.lambda_,
            phi1=hip.phi, u1_max=hip.u_max,
            J2=thigh.J, b2=thigh.b, k2=thigh.k, eta2=thigh.eta,
            lambda2=thigh.lambda_, phi2=thigh.phi, u2_max=thigh.u_max,
        )

    def hip_channel(self) -> SmcChannel:
        """Channel 1 (hip slide, m of q1)."""
        return SmcChannel(self.J1, self.b1, self.k1, self.eta1, self.lambda1, self.phi1, self.u1_max)

    def thigh_channel(self) -> SmcChannel:
        """Channel 2 (thigh angle, rad of q2)."""
        return SmcChannel(self.J2, self.b2, self.k2, self.eta2, self.lambda2, self.phi2, self.u2_max)


class IjsmcOutput(NamedTuple):
    """Outputs of the two-channel IJ-SMC (the IJSMC FMU's outputs)."""

    u1: float
    """Applied hip voltage, V."""
    u2: float
    """Applied thigh voltage, V."""
    s1: float
    """Hip sliding variable, m/s."""
    s2: float
    """Thigh sliding variable, rad/s."""


def ijsmc_control(
    hip: SmcChannel,
    thigh: SmcChannel,
    q_ref: Sequence[float],
    q_ref_dot: Sequence[float],
    q_ref_ddot: Sequence[float],
    q_a: Sequence[float],
    q_a_dot: Sequence[float],
) -> IjsmcOutput:
    """Evaluate both IJ-SMC channels, Eq. (22), at one sample.

    Parameters
    ----------
    hip, thigh : SmcChannel
        Channel 1 in m of q1 and channel 2 in rad of q2, e.g. from
        `IjsmcParameters.hip_channel` / `thigh_channel` (build them once, not
        per sample).
    q_ref, q_ref_dot, q_ref_ddot : sequence of 2 floats
        References (q1_d, q2_d) in m and rad and their derivatives.
    q_a, q_a_dot : sequence of 2 floats
        Measured (q1, q2) and (q1_dot, q2_dot).

    Returns
    -------
    IjsmcOutput
        Applied voltages u1, u2 and sliding variables s1, s2.
    """
    out1 = smc_voltage(hip, q_ref[0], q_ref_dot[0], q_ref_ddot[0], q_a[0], q_a_dot[0])
    out2 = smc_voltage(thigh, q_ref[1], q_ref_dot[1], q_ref_ddot[1], q_a[1], q_a_dot[1])
    return IjsmcOutput(out1.u, out2.u, out1.s, out2.s)
