"""Reliability test FMU whose module sleeps for an hour when pythonfmu imports
it inside ``fmi2Instantiate`` (from the FMU's ``resources`` folder; the
build, which imports it from here, is not held up)."""

import time
from pathlib import Path

from prosthesis_rig_fmi import RigSlave, Var

if Path(__file__).resolve().parent.name == "resources":
    time.sleep(3600)


class ReliabilityTestImportHang(RigSlave):
    MODEL_NAME = "ReliabilityTestImportHang"
    DESCRIPTION = "Hangs while its module is imported"
    VARIABLES = (Var("y", "output", "Zero", unit="1", start=0.0),)

    def step(self, t, h):
        pass
