"""Drives the ideal LinearActuator through gets and sets of every kind, in a fresh process.

Usage: ``python direct_path_host.py DIRECTORY MODEL GUID``.  The drive is ideal
(no backlash, no inertia): every output follows the inputs algebraically, so
each reading can be checked against u_applied = clip(u, -u_max, u_max),
effort = gain u_applied, x_drive = x_load, v_drive = v_load.  Prints JSON: the
readings, the status of the step after a NaN input, and how many calls the lean
runtime's direct path did (``rigFmi2DirectCalls``; null for pythonfmu's binary),
on the last line of standard output (the slave's messages may come before it).
"""

import ctypes
import gc
import json
import math
import sys
from pathlib import Path

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

U, X_LOAD, V_LOAD, EFFORT, U_APPLIED, X_DRIVE, V_DRIVE, ENGAGED, GAIN = range(9)
STEPS = 6


def _move_every_entry(model: str) -> None:
    """Shift every entry of the slave's ``__dict__`` one place down (the values kept).

    The direct path finds a variable by its entry's place once and reads it there
    again; after this each of those places holds another key, so a read must
    notice and find the variable anew.  The first entry is taken out, the dict is
    made to grow (which packs its entries, closing the gap) and the entry is put
    back last.
    """
    slave, = (o for o in gc.get_objects() if type(o).__name__ == model)
    entries = slave.__dict__
    first = next(iter(entries))
    value = entries.pop(first)
    for i in range(4 * len(entries)):
        entries[f"_filler_{i}"] = i
    for i in range(4 * len(entries)):
        entries.pop(f"_filler_{i}", None)
    entries[first] = value


def main(directory: str, model: str, guid: str) -> None:
    fmu = FMU2Slave(guid=guid, unzipDirectory=directory, modelIdentifier=model,
                    instanceName="drive")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([U], [2.0])                       # initialization mode: the slave's method
    readings = [["init", [2.0, 0.0, 0.0], list(fmu.getReal([EFFORT, U_APPLIED]))]]
    fmu.exitInitializationMode()
    t, h = 0.0, 5e-4
    for k in range(STEPS):
        inputs = [4.0 * k - 10.0, 0.01 * k, -0.2 * k]   # u runs past u_max both ways
        fmu.setReal([U, X_LOAD, V_LOAD], inputs)
        after_set = list(fmu.getReal([EFFORT, U_APPLIED, X_DRIVE, V_DRIVE]))
        again = list(fmu.getReal([X_DRIVE]))
        engaged = [bool(b) for b in fmu.getBoolean([ENGAGED])]
        fmu.doStep(t, h)
        t += h
        after_step = list(fmu.getReal([EFFORT, U_APPLIED]))
        readings.append(["step", inputs, after_set, again, engaged, after_step])
    _move_every_entry(model)
    inputs = [3.0, 0.02, -0.1]
    fmu.setReal([U, X_LOAD, V_LOAD], inputs)
    readings.append(["moved", inputs, list(fmu.getReal([EFFORT, U_APPLIED, X_DRIVE, V_DRIVE])),
                     list(fmu.getReal([X_DRIVE, V_DRIVE]))])
    fmu.setReal([GAIN], [100.0])                  # a tunable parameter: the slave's method
    fmu.doStep(t, h)
    t += h
    readings.append(["gain 100", list(fmu.getReal([EFFORT, U_APPLIED]))])
    fmu.setReal([U], [math.nan])                  # not finite: the slave's method
    try:
        fmu.doStep(t, h)
        status = 0
    except FMICallException as refused:
        status = refused.status
    library = Path(directory) / "binaries" / "linux64" / f"{model}.so"
    try:
        calls = ctypes.c_ulong.in_dll(ctypes.CDLL(str(library)), "rigFmi2DirectCalls").value
    except ValueError:
        calls = None                              # pythonfmu's binary has no such symbol
    fmu.terminate()
    fmu.freeInstance()
    print(json.dumps({"readings": readings, "nan_step_status": status, "direct_calls": calls}))


if __name__ == "__main__":
    main(*sys.argv[1:4])
