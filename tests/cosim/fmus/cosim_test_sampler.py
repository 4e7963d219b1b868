"""Test FMU: a sampled-data "controller".  Each doStep samples ``r`` and ``x``
and holds ``r_s = r``, ``x_s = x``, ``u = gain * r`` until the next step."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestSampler(RigSlave):
    MODEL_NAME = "CosimTestSampler"
    DESCRIPTION = "Samples its inputs at each step"
    VARIABLES = (
        Var("r", "input", "Reference", start=0.0),
        Var("x", "input", "Measured state", start=0.0),
        Var("r_s", "output", "Sampled reference", start=0.0),
        Var("x_s", "output", "Sampled state", start=0.0),
        Var("u", "output", "gain times the sampled reference", start=0.0),
        Var("gain", "parameter", "Gain", start=1.0),
    )

    def start(self):
        self.r_s, self.x_s, self.u = 0.0, 0.0, 0.0

    def step(self, t, h):
        self.r_s, self.x_s, self.u = self.r, self.x, self.gain * self.r
