"""Test FMU: ``x' = u`` with the input held over the step (exact for a held
input): ``x(t + h) = x(t) + h * u``; ``x(start) = x0``."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestIntegrator(RigSlave):
    MODEL_NAME = "CosimTestIntegrator"
    DESCRIPTION = "Integrates its input"
    DEFAULT_STEP_SIZE = 0.1
    VARIABLES = (
        Var("u", "input", "Rate", unit="1/s", start=0.0),
        Var("x", "output", "Integral of u", unit="1", start=0.0),
        Var("x0", "parameter", "Initial value of x", unit="1", start=0.0),
    )

    def start(self):
        self.x = self.x0

    def step(self, t, h):
        self.x = self.x + h * self.u
