"""Test FMU: a stair. After doStep number n, ``y = n * step_value`` and ``n``
counts the steps (Integer).  No inputs."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestCounter(RigSlave):
    MODEL_NAME = "CosimTestCounter"
    DESCRIPTION = "Counts communication steps"
    DEFAULT_STEP_SIZE = 0.5
    DEFAULT_STOP_TIME = 4.0
    VARIABLES = (
        Var("y", "output", "Number of steps done times step_value", start=0.0),
        Var("n", "output", "Number of steps done", type="Integer", start=0),
        Var("step_value", "parameter", "Increment per step", start=1.0),
    )

    def start(self):
        self.y, self.n = 0.0, 0

    def step(self, t, h):
        self.n += 1
        self.y = self.n * self.step_value
