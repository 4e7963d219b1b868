"""Test FMU: a linear spring between two masses; ``fa = k (xb - xa)``,
``fb = -fa``, direct feedthrough from the positions."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestSpring(RigSlave):
    MODEL_NAME = "CosimTestSpring"
    DESCRIPTION = "Linear spring"
    VARIABLES = (
        Var("xa", "input", "Position of end a", unit="m", start=0.0),
        Var("xb", "input", "Position of end b", unit="m", start=0.0),
        Var("fa", "output", "Force on a", unit="N", start=0.0,
            depends_on=("xa", "xb")),
        Var("fb", "output", "Force on b", unit="N", start=0.0,
            depends_on=("xa", "xb")),
        Var("k", "parameter", "Stiffness", unit="N/m", start=1.0),
    )

    def feedthrough(self):
        self.fa = self.k * (self.xb - self.xa)
        self.fb = -self.fa

    start = feedthrough

    def step(self, t, h):
        self.feedthrough()
