"""Test FMU with FMU state: direct feedthrough ``y = k * u`` that counts in
``evaluations`` how often it computed ``y`` from a new input.  The count is
a variable, so it is part of the saved state: a master that rolls the FMU
back between the sweeps of a loop iteration leaves one evaluation per
solve, one that does not leaves one per sweep."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestCountingGain(RigSlave):
    MODEL_NAME = "CosimTestCountingGain"
    DESCRIPTION = "Static gain counting its evaluations; supports FMU state"
    CAN_GET_AND_SET_STATE = True
    VARIABLES = (
        Var("u", "input", "Input", start=0.0),
        Var("y", "output", "k * u", start=0.0, depends_on=("u",)),
        Var("evaluations", "output", "Evaluations of y after an input was set",
            type="Integer", start=0),
        Var("k", "parameter", "Gain", start=1.0),
    )

    def start(self):
        self.y = self.k * self.u

    def feedthrough(self):
        self.y = self.k * self.u
        self.evaluations += 1

    def step(self, t, h):
        self.y = self.k * self.u
