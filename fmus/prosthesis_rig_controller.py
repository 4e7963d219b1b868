"""What the two controller FMUs (RPBC, IJSMC) share: inputs, outputs, sampling.

A helper module (no ``MODEL_NAME``): the build bundles it into every FMU.

Sampled data and timing (docs/architecture.md, section 3): at initialization the outputs are computed
from the initial inputs, so their InitialUnknowns depend on every input;
``doStep(t, h)`` samples the inputs set before the call (with the master's
Gauss-Seidel order gait, drives, plant, controller they belong to t + h) when a
sample is due, computes, and holds the outputs until the next sample.  A sample
is due in the step whose end t + h - t0 is a multiple of ``sample_period``, an
integer multiple of the communication step counted with integers
(``components.sampling.SampleClock``).  Within a step the outputs do not depend on
the inputs (no direct feedthrough).
"""

from prosthesis_rig_fmi import RigSlave, Var

from components.sampling import SAMPLE_PERIOD, SampleClock

__all__ = ["reference_inputs", "measured_inputs", "held_output", "sample_period_parameter",
           "SampledController"]

_HANGING = 1.5707963267948966  # q2 of a thigh hanging straight down, rad


def reference_inputs() -> tuple[Var, ...]:
    """The six references of the gait reference: q_a^d and its two derivatives."""
    return (
        Var("q1_ref", "input", "Hip slide position reference (positive down)", unit="m",
            display_unit="mm", start=0.0),
        Var("q1_ref_dot", "input", "Hip slide velocity reference", unit="m/s", start=0.0),
        Var("q1_ref_ddot", "input", "Hip slide acceleration reference", unit="m/s2", start=0.0),
        Var("q2_ref", "input", "Thigh angle reference from the horizontal", unit="rad",
            display_unit="deg", start=_HANGING),
        Var("q2_ref_dot", "input", "Thigh angular velocity reference", unit="rad/s", start=0.0),
        Var("q2_ref_ddot", "input", "Thigh angular acceleration reference", unit="rad/s2",
            start=0.0),
    )


def measured_inputs(with_knee_and_force: bool) -> tuple[Var, ...]:
    """The measured state (drive side for q1, q2), optionally with the knee and Fe."""
    knee = (Var("q3", "input", "Measured knee angle, flexion positive", unit="rad",
                display_unit="deg", start=0.0),)
    knee_rate = (Var("q3_dot", "input", "Measured knee angular velocity", unit="rad/s",
                     start=0.0),
                 Var("Fe", "input", "Measured vertical ground reaction magnitude (>= 0)",
                     unit="N", start=0.0))
    return (
        Var("q1", "input", "Measured hip slide position (drive side, positive down)", unit="m",
            display_unit="mm", start=0.0),
        Var("q2", "input", "Measured thigh angle from the horizontal (drive side)", unit="rad",
            display_unit="deg", start=_HANGING),
        *(knee if with_knee_and_force else ()),
        Var("q1_dot", "input", "Measured hip slide velocity", unit="m/s", start=0.0),
        Var("q2_dot", "input", "Measured thigh angular velocity", unit="rad/s", start=0.0),
        *(knee_rate if with_knee_and_force else ()),
    )


def held_output(name: str, description: str, unit: str, inputs: tuple[Var, ...]) -> Var:
    """A sampled-and-held output: computed from all ``inputs`` at initialization only."""
    return Var(name, "output", description, unit=unit, start=0.0,
               initial_depends_on=tuple(v.name for v in inputs))


def sample_period_parameter() -> Var:
    """The controller's sample period (default: the rig's, ``SAMPLE_PERIOD``)."""
    return Var("sample_period", "parameter", "Controller sample period (integer multiple of "
               "the communication step)", unit="s", start=SAMPLE_PERIOD, min=0.0, max=1.0)


class SampledController(RigSlave):
    """A controller FMU: ``configure_law()`` and ``sample()`` are the law's two hooks."""

    def configure(self) -> None:
        self.configure_law()
        self._clock = SampleClock(self.sample_period)

    def start(self) -> None:
        self._clock.reset()
        self.reset_law()
        self.sample()

    def step(self, t: float, h: float) -> None:
        if self._clock.tick(h):
            self.sample()

    def configure_law(self) -> None:
        """Build the control law from the parameters."""

    def reset_law(self) -> None:
        """Reset the law's own state (estimators) before the first sample."""

    def sample(self) -> None:  # pragma: no cover - abstract
        """Compute the outputs from the current inputs."""
        raise NotImplementedError
