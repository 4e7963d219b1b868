"""Test FMU: a point mass on a line, ``m x'' = F`` with ``F`` held over the
step, integrated exactly for a constant force."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestMass(RigSlave):
    MODEL_NAME = "CosimTestMass"
    DESCRIPTION = "Point mass"
    VARIABLES = (
        Var("F", "input", "Force", unit="N", start=0.0),
        Var("x", "output", "Position", unit="m", start=0.0),
        Var("v", "output", "Velocity", unit="m/s", start=0.0),
        Var("m", "parameter", "Mass", unit="kg", start=1.0, min=1e-9),
        Var("x0", "parameter", "Initial position", unit="m", start=0.0),
    )

    def start(self):
        self.x, self.v = self.x0, 0.0

    def step(self, t, h):
        a = self.F / self.m
        self.x = self.x + h * self.v + 0.5 * a * h * h
        self.v = self.v + a * h
