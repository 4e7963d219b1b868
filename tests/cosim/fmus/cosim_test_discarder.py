"""Test FMU with FMU state: integrates ``rate`` (``x``) and discards every
step longer than ``max_step``.

A discarded step first spoils the internal accumulator and the base's time,
as a real FMU that gave up half-way would, so only a rollback through
``fmi2SetFMUstate`` (variables, base bookkeeping and the ``get_state`` /
``set_state`` hooks) lets a master retry it.  ``x`` is computed from the
internal accumulator, ``steps`` counts the accepted steps and ``discards``
(not part of the rolled-back state) the refused ones.  From ``fail_time``
on its step raises: the adapter base logs the reason with status error and
discards, and a master must not retry that discard."""

from prosthesis_rig_fmi import RigSlave, Var



class CosimTestDiscarder(RigSlave):
    MODEL_NAME = "CosimTestDiscarder"
    DESCRIPTION = "Discards steps longer than max_step; supports FMU state"
    CAN_GET_AND_SET_STATE = True
    VARIABLES = (
        Var("x", "output", "Integral of rate", start=0.0),
        Var("steps", "output", "Accepted steps", type="Integer", start=0),
        Var("discards", "output", "Refused steps (survives rollback)", type="Integer",
            start=0),
        Var("rate", "parameter", "Slope of x", unit="1/s", start=1.0),
        Var("max_step", "parameter", "Longest step accepted", unit="s", start=0.1),
        Var("fail_time", "parameter", "Time from which every step fails", unit="s",
            start=1e30),
    )

    def start(self):
        self._acc = 0.0
        self._refused = 0
        self.x, self.steps, self.discards = 0.0, 0, 0

    def get_state(self):
        return self._acc

    def set_state(self, state):
        self._acc = state
        self.discards = self._refused

    def do_step(self, current_time, step_size):
        if self._mode == "stepping" and step_size > self.max_step * (1 + 1e-12):
            self._acc += 1000.0                 # spoilt half-way ...
            self._time = current_time + step_size / 2
            self._refused += 1
            self.discards = self._refused
            return False                        # ... and given up: fmi2Discard
        return super().do_step(current_time, step_size)

    def step(self, t, h):
        if t >= self.fail_time - 1e-12:
            raise RuntimeError("failing on purpose")
        self._acc += self.rate * h
        self.x = self._acc
        self.steps += 1
