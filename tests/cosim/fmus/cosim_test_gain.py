"""Test FMU: direct feedthrough ``y = k * u`` (declared in ModelStructure)."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestGain(RigSlave):
    MODEL_NAME = "CosimTestGain"
    DESCRIPTION = "Static gain"
    VARIABLES = (
        Var("u", "input", "Input", unit="1", start=0.0),
        Var("y", "output", "k * u", unit="1/s", start=0.0, depends_on=("u",)),
        Var("k", "parameter", "Gain", unit="1/s", start=1.0),
    )

    def start(self):
        self.y = self.k * self.u

    def feedthrough(self):
        self.y = self.k * self.u

    def step(self, t, h):
        self.y = self.k * self.u
