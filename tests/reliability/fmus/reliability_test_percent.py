"""Reliability test FMU: every step logs a warning full of printf conversions
(``%s``, ``%n``, ``%d``, a lone ``%``) without escaping them, as a plain
PythonFMU script may; ``y`` counts the steps."""

from pythonfmu.enums import Fmi2Status

from prosthesis_rig_fmi import RigSlave, Var

#: What each step logs, unescaped.
MESSAGE = "load at 100% of %s, %n written, %d%% done, 50%"


class ReliabilityTestPercent(RigSlave):
    MODEL_NAME = "ReliabilityTestPercent"
    DESCRIPTION = "Logs messages holding unescaped '%'"
    VARIABLES = (
        Var("y", "output", "Steps done", unit="1", start=0.0),
    )

    def start(self):
        self.y = 0.0

    def step(self, t, h):
        self.log(MESSAGE, Fmi2Status.warning)
        self.y += 1.0
