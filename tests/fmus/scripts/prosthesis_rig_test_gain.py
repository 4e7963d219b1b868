"""Tiny FMU for the adapter-base tests: a gain with direct feedthrough and an integrator."""
from prosthesis_rig_fmi import RigSlave, Var
class AdapterTestGain(RigSlave):
    MODEL_NAME = "AdapterTestGain"
    DESCRIPTION = "y = k*u, and an integrator x' = u"
    VARIABLES = (
        Var("u", "input", "input signal", unit="m", start=0.0),
        Var("k", "parameter", "gain", unit="1", start=2.0, variability="tunable"),
        Var("x0", "parameter", "initial value of x (fixed)", unit="m", start=0.0),
        Var("y", "output", "k*u", unit="m", display_unit="mm", depends_on=("u",)),
        Var("x", "output", "integral of u", unit="m"),
        Var("flag", "output", "u positive", type="Boolean", start=False),
    )
    def configure(self):
        if not self.k > 0: raise ValueError(f"parameter k must be positive; got {self.k!r}")
    def start(self):
        self.x = self.x0; self.feedthrough()
    def feedthrough(self):
        self.y = self.k*self.u; self.flag = self.u > 0
    def step(self, t, h):
        self.x += self.u*h
        self.feedthrough()
