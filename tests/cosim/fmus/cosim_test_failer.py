"""Test FMU: counts steps (``y``) and fails from ``fail_time`` on: doStep
returns fmi2Discard (``mode = 0``) or its step raises (``mode = 1``).  A
negative ``fail_time`` fails the initialization."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestFailer(RigSlave):
    MODEL_NAME = "CosimTestFailer"
    DESCRIPTION = "Fails at a given time"
    VARIABLES = (
        Var("y", "output", "Steps done", start=0.0),
        Var("fail_time", "parameter", "Time of the failing step", unit="s", start=1.0),
        Var("mode", "parameter", "0 discard, 1 error", type="Integer", start=0),
    )

    def configure(self):
        if not self.fail_time >= 0.0:
            raise ValueError(f"parameter fail_time must be >= 0; got {self.fail_time!r}")

    def start(self):
        self.y = 0.0

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_time - 1e-12 and self.mode == 0:
            return False
        return super().do_step(current_time, step_size)

    def step(self, t, h):
        if t >= self.fail_time - 1e-12:
            raise RuntimeError("failing on purpose")
        self.y += 1.0
