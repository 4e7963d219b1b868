"""Reliability test FMU with FMU state that fails for good from ``fail_time`` on:
the step raises (the adapter base logs the error and discards), whatever the
step size.  Each failing attempt is counted outside the rolled-back state and
named in the message, so a master that retries shows ``attempt 2`` and more."""

from prosthesis_rig_fmi import RigSlave, Var

#: Failing attempts so far in this process (survives rollback).
_ATTEMPTS = [0]


class ReliabilityTestBrokenState(RigSlave):
    MODEL_NAME = "ReliabilityTestBrokenState"
    DESCRIPTION = "Supports FMU state; every step from fail_time on fails"
    CAN_GET_AND_SET_STATE = True
    VARIABLES = (
        Var("y", "output", "Steps done", unit="1", start=0.0),
        Var("fail_time", "parameter", "First time whose step fails", unit="s", start=0.5),
    )

    def start(self):
        self.y = 0.0

    def step(self, t, h):
        if t >= self.fail_time - 1e-12:
            _ATTEMPTS[0] += 1
            raise RuntimeError(f"broken for good (failing attempt {_ATTEMPTS[0]})")
        self.y += 1.0
