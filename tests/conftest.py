"""Session-wide test set-up.

pythonfmu 0.7.0 keeps calling the logger callback that an earlier, already
freed instance was given: once fmpy's ``FMU2Slave`` object that owned that
callback is garbage-collected, the next message any pythonfmu FMU logs jumps
into freed memory and the process crashes.  The master keeps its callbacks
alive for the life of the process (``cosim.instances``); tests that drive
FMUs through fmpy's ``FMU2Slave`` directly get the same treatment here.
"""

import fmpy.fmi2

_KEPT_CALLBACKS = []
_instantiate = fmpy.fmi2.FMU2Slave.instantiate


def _instantiate_keeping_callbacks(self, *args, **kwargs):
    try:
        return _instantiate(self, *args, **kwargs)
    finally:
        _KEPT_CALLBACKS.append(self.callbacks)


fmpy.fmi2.FMU2Slave.instantiate = _instantiate_keeping_callbacks
