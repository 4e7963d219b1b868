"""Cost of the adapter base's fmi2GetReal / fmi2SetReal on the Plant FMU.

Not a test (speed goals are benchmarks).  Two measurements, each the best of
``--repeat`` rounds of ``--calls`` calls while the FMU is in step mode, in CPU
time of this process (so that other load on the machine counts less):

* ``python``: the adapter's own ``get_real`` / ``set_real`` called on the slave
  object in this process (what the base class adds, without pythonfmu and
  ctypes);
* ``fmi``: the same calls through the FMU binary, with fmpy's raw ctypes
  functions as the master calls them (ctypes + pythonfmu's C++ layer + the
  adapter).

Each is timed with 1 and with 10 variables (the Plant's Real outputs) so that
the fixed and the per-variable part can be told apart:

    python benchmarks/adapter_get_set.py [--calls 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from ctypes import POINTER, c_double, c_uint
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "fmus"))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from cosim.rig.build import build_fmu  # noqa: E402

#: The Plant's Real outputs.
OUTPUTS = ("q1", "q2", "q3", "q1_dot", "q2_dot", "q3_dot", "Fe", "Fx", "z_foot", "energy")


def _best(call, calls, repeat):
    """Best time of one call in microseconds over `repeat` rounds of `calls` calls."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(calls):
            call()
        best = min(best, (time.process_time() - t0) / calls)
    return best * 1e6


def _python_side(vr, calls, repeat):
    from prosthesis_rig_plant import PlantFmu

    slave = PlantFmu(instance_name="plant", resources=None)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    many, one = [vr[n] for n in OUTPUTS], [vr["q1"]]
    inputs = [vr["F1"], vr["tau2"]]
    return {
        "get 1": _best(lambda: slave.get_real(one), calls, repeat),
        "get all": _best(lambda: slave.get_real(many), calls, repeat),
        "set 2": _best(lambda: slave.set_real(inputs, [1.0, 2.0]), calls, repeat),
    }


def _fmi_side(fmu_path, md, vr, calls, repeat):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu_path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    fmu.instantiate(loggingOn=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    get, set_ = fmu._functions["fmi2GetReal"], fmu._functions["fmi2SetReal"]
    c = fmu.component
    many = (c_uint * len(OUTPUTS))(*[vr[n] for n in OUTPUTS])
    one = (c_uint * 1)(vr["q1"])
    inputs = (c_uint * 2)(vr["F1"], vr["tau2"])
    out = (c_double * len(OUTPUTS))()
    out_ptr = POINTER(c_double)(out)
    values = (c_double * 2)(1.0, 2.0)
    values_ptr = POINTER(c_double)(values)
    result = {
        "get 1": _best(lambda: get(c, one, 1, out_ptr), calls, repeat),
        "get all": _best(lambda: get(c, many, len(OUTPUTS), out_ptr), calls, repeat),
        "set 2": _best(lambda: set_(c, inputs, 2, values_ptr), calls, repeat),
    }
    fmu.terminate()
    fmu.freeInstance()
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="calls per round (default 20000)")
    parser.add_argument("--repeat", type=int, default=5, help="rounds, the best is kept (default 5)")
    args = parser.parse_args(argv)
    fmu_path = build_fmu(ROOT / "fmus" / "prosthesis_rig_plant.py", tempfile.mkdtemp())
    md = read_model_description(fmu_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    for label, times in (("python", _python_side(vr, args.calls, args.repeat)),
                         ("fmi", _fmi_side(fmu_path, md, vr, args.calls, args.repeat))):
        per_variable = (times["get all"] - times["get 1"]) / (len(OUTPUTS) - 1)
        fixed = times["get 1"] - per_variable
        print(f"{label:6s}: getReal 1 var {times['get 1']:.3f} us, {len(OUTPUTS)} vars "
              f"{times['get all']:.3f} us "
              f"(fixed {fixed:.3f} us + {per_variable:.3f} us per variable); "
              f"setReal 2 vars {times['set 2']:.3f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
