"""IJSMC FMU: the independent-joint sliding mode controller of Sec. 4 (``components.ijsmc``).

All parameters are in the SI units of the interface: channel 1 in m of q1,
channel 2 in rad of q2. The defaults are the paper's Sec. 5.2 constants, with
channel 1 converted from ballscrew motor rad to metres (k1, eta1 and phi1
divided by n = 2 pi / 12.7 mm; J1, b1, lambda1 unchanged): see
``components.ijsmc``.

Sampled data and timing as for the RPBC FMU: outputs computed from the initial
inputs at initialization; ``doStep(t, h)`` samples the inputs set before the
call (they belong to t + h) when t + h - t0 is a multiple of ``sample_period``
and holds the outputs otherwise; no direct feedthrough within a step.
"""

from prosthesis_rig_fmi import RigSlave, Var

from components.ijsmc import IjsmcParameters, ijsmc_control
from components.rpbc import SampleClock

__all__ = ["IjsmcFmu"]

_DEFAULTS = IjsmcParameters()
_INPUTS = ("q1_ref", "q1_ref_dot", "q1_ref_ddot", "q2_ref", "q2_ref_dot", "q2_ref_ddot",
           "q1", "q2", "q1_dot", "q2_dot")


def _output(name, description, unit):
    return Var(name, "output", description, unit=unit, start=0.0, initial_depends_on=_INPUTS)


def _parameter(name, description, unit):
    return Var(name, "parameter", description, unit=unit, start=getattr(_DEFAULTS, name))


class IjsmcFmu(RigSlave):
    """Independent-joint sliding mode controller, sampled, with held outputs."""

    MODEL_NAME = "IJSMC"
    DESCRIPTION = "Independent-joint sliding mode controller of the prosthesis test robot (Sec. 4)"
    VARIABLES = (
        Var("q1_ref", "input", "Hip slide position reference (positive down)", unit="m",
            display_unit="mm", start=0.0),
        Var("q1_ref_dot", "input", "Hip slide velocity reference", unit="m/s", start=0.0),
        Var("q1_ref_ddot", "input", "Hip slide acceleration reference", unit="m/s2", start=0.0),
        Var("q2_ref", "input", "Thigh angle reference from the horizontal", unit="rad",
            display_unit="deg", start=1.5707963267948966),
        Var("q2_ref_dot", "input", "Thigh angular velocity reference", unit="rad/s", start=0.0),
        Var("q2_ref_ddot", "input", "Thigh angular acceleration reference", unit="rad/s2",
            start=0.0),
        Var("q1", "input", "Measured hip slide position (drive side, positive down)", unit="m",
            display_unit="mm", start=0.0),
        Var("q2", "input", "Measured thigh angle from the horizontal (drive side)", unit="rad",
            display_unit="deg", start=1.5707963267948966),
        Var("q1_dot", "input", "Measured hip slide velocity", unit="m/s", start=0.0),
        Var("q2_dot", "input", "Measured thigh angular velocity", unit="rad/s", start=0.0),
        _output("u1", "Vertical amplifier voltage, after the +-u1_max limit", "V"),
        _output("u2", "Thigh amplifier voltage, after the +-u2_max limit", "V"),
        _output("s1", "Sliding variable s1 = e1_dot + lambda1 e1, e1 = q1_ref - q1", "m/s"),
        _output("s2", "Sliding variable s2 = e2_dot + lambda2 e2, e2 = q2_ref - q2", "rad/s"),
        _parameter("J1", "Normalised inertia of the vertical actuator model, Eq. (21)", "1"),
        _parameter("b1", "Viscous coefficient b1/J1 of the vertical actuator model", "1/s"),
        _parameter("k1", "Input gain k1/J1 of the vertical actuator model (paper 1610 "
                   "motor rad/s^2/V, divided by 2 pi / 12.7 mm)", "m/s2/V"),
        _parameter("eta1", "Switching gain of the vertical channel (paper 1e4 motor rad/s^2)",
                   "m/s2"),
        _parameter("lambda1", "Sliding slope of the vertical channel", "1/s"),
        _parameter("phi1", "Boundary layer of the vertical channel (paper 166 motor rad/s)",
                   "m/s"),
        _parameter("J2", "Normalised inertia of the thigh actuator model, Eq. (21)", "1"),
        _parameter("b2", "Viscous coefficient b2/J2 of the thigh actuator model", "1/s"),
        _parameter("k2", "Input gain k2/J2 of the thigh actuator model", "rad/s2/V"),
        _parameter("eta2", "Switching gain of the thigh channel", "rad/s2"),
        _parameter("lambda2", "Sliding slope of the thigh channel", "1/s"),
        _parameter("phi2", "Boundary layer of the thigh channel", "rad/s"),
        _parameter("u1_max", "Vertical voltage limit", "V"),
        _parameter("u2_max", "Thigh voltage limit", "V"),
        Var("sample_period", "parameter", "Controller sample period (integer multiple of the "
            "communication step)", unit="s", start=5e-4),
    )

    def configure(self) -> None:
        params = self.parameters_as(IjsmcParameters)
        self._hip, self._thigh = params.hip_channel(), params.thigh_channel()
        self._clock = SampleClock(self.sample_period)

    def start(self) -> None:
        self._clock.reset()
        self._sample()

    def step(self, t: float, h: float) -> None:
        if self._clock.tick(h):
            self._sample()

    def _sample(self) -> None:
        self.u1, self.u2, self.s1, self.s2 = ijsmc_control(
            self._hip, self._thigh,
            (self.q1_ref, self.q2_ref), (self.q1_ref_dot, self.q2_ref_dot),
            (self.q1_ref_ddot, self.q2_ref_ddot), (self.q1, self.q2), (self.q1_dot, self.q2_dot))
