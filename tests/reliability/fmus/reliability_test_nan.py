"""Reliability test FMU: ``y`` counts steps until ``nan_time``, where the step
writes NaN into ``y`` (the adapter base then fails the step, naming ``y``);
``x`` integrates its input ``u``."""

import math

from prosthesis_rig_fmi import RigSlave, Var



class ReliabilityTestNan(RigSlave):
    MODEL_NAME = "ReliabilityTestNan"
    DESCRIPTION = "Produces NaN at a given time"
    VARIABLES = (
        Var("u", "input", "Integrated input", unit="1", start=0.0),
        Var("y", "output", "Steps done; NaN from nan_time on", unit="1", start=0.0),
        Var("x", "output", "Integral of u", unit="1", start=0.0),
        Var("nan_time", "parameter", "Time of the step that produces NaN", unit="s",
            start=1.0),
    )

    def start(self):
        self.y = 0.0
        self.x = 0.0

    def step(self, t, h):
        self.x += self.u * h
        self.y = math.nan if t >= self.nan_time - 1e-12 else self.y + 1.0
