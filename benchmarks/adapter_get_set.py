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
the fixed and the per-variable part can be told apart.

A third measurement isolates what pythonfmu's C++ layer costs per call, apart
from the Python it calls and from ctypes: ``fmi2GetReal`` (1 variable),
``fmi2SetReal`` (1) and ``fmi2DoStep`` of a pythonfmu slave whose methods do
nothing (built with pythonfmu's own builder, no project code in it), less the
same methods called in process, less a ctypes call of a C function with the
same signature that does nothing (compiled here with ``cc``; skipped without
one):

    python benchmarks/adapter_get_set.py [--calls 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from ctypes import CDLL, POINTER, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "fmus"))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from prosthesis_rig_cosim.rig.build import build_fmu  # noqa: E402

#: The Plant's Real outputs.
OUTPUTS = ("q1", "q2", "q3", "q1_dot", "q2_dot", "q3_dot", "Fe", "Fx", "z_foot", "energy")


def _best_of_each(functions, calls, repeat):
    """Best time of one call of each function (us) over `repeat` rounds of `calls` calls.

    The functions take turns within a round, so a change of the host's speed during
    the measurement touches all of them alike."""
    best = [float("inf")] * len(functions)
    for _ in range(repeat):
        for i, call in enumerate(functions):
            t0 = time.process_time()
            for _ in range(calls):
                call()
            best[i] = min(best[i], (time.process_time() - t0) / calls)
    return [b * 1e6 for b in best]


def _best(call, calls, repeat):
    """Best time of one call in microseconds over `repeat` rounds of `calls` calls."""
    return _best_of_each([call], calls, repeat)[0]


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


def _stepping(fmu_path, md, name):
    """An fmpy instance of the FMU at `fmu_path`, in step mode, unpacked beside it."""
    unzipped = extract(fmu_path, Path(fmu_path).parent / f"{name}-unzipped")
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate(loggingOn=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def _fmi_side(fmu_path, md, vr, calls, repeat):
    fmu = _stepping(fmu_path, md, "plant")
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


#: A pythonfmu slave that does nothing: what is left of a call through its binary is
#: pythonfmu's crossing and ctypes.
_IDLE_SLAVE = """
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Idle(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self._values = [0.0]

    def get_real(self, vrs):
        return self._values

    def set_real(self, vrs, values):
        pass

    def do_step(self, current_time, step_size):
        return True
"""

#: C functions of fmi2GetReal's / fmi2SetReal's and fmi2DoStep's signatures that do nothing.
_NO_OP_C = """#include <stddef.h>
int get_or_set(void *c, const unsigned *vr, size_t n, double *v) { return 0; }
int do_step(void *c, double t, double h, int last) { return 0; }
"""


def _crossing(folder, calls, repeat):
    """pythonfmu's own cost per call (us): through the binary, less Python, less ctypes.

    The idle slave, its FMU and the no-op C library are made in `folder`."""
    from pythonfmu.builder import FmuBuilder

    (folder / "idle_slave.py").write_text(_IDLE_SLAVE)
    (folder / "no_op.c").write_text(_NO_OP_C)
    try:
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(folder / "no_op.so"),
                        str(folder / "no_op.c")], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    no_op = CDLL(str(folder / "no_op.so"))
    no_op.get_or_set.argtypes = [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double)]
    no_op.do_step.argtypes = [c_void_p, c_double, c_double, c_int]
    fmu_path = FmuBuilder.build_FMU(folder / "idle_slave.py", dest=folder)
    fmu = _stepping(fmu_path, read_model_description(fmu_path), "idle")
    c, f = fmu.component, fmu._functions
    vr, value = (c_uint * 1)(0), (c_double * 1)(1.0)
    pointer = POINTER(c_double)(value)
    sys.path.insert(0, str(folder))
    idle = __import__("idle_slave").Idle(instance_name="idle", resources=None)
    # per call: (through the binary, the no-op C function, the slave's method in process)
    calls_by_name = {
        "get": (lambda: f["fmi2GetReal"](c, vr, 1, pointer),
                lambda: no_op.get_or_set(c, vr, 1, pointer), lambda: idle.get_real([0])),
        "set": (lambda: f["fmi2SetReal"](c, vr, 1, pointer),
                lambda: no_op.get_or_set(c, vr, 1, pointer), lambda: idle.set_real([0], [1.0])),
        "doStep": (lambda: f["fmi2DoStep"](c, 0.0, 5e-4, 1),
                   lambda: no_op.do_step(c, 0.0, 5e-4, 1), lambda: idle.do_step(0.0, 5e-4)),
    }
    return {name: tuple(_best_of_each(three, calls, repeat))
            for name, three in calls_by_name.items()}


def _measure(work: Path, calls: int, repeat: int) -> None:
    """Print the three measurements, with every file made in `work`."""
    (work / "plant").mkdir()
    fmu_path = build_fmu(ROOT / "fmus" / "prosthesis_rig_plant.py", work / "plant")
    md = read_model_description(fmu_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    for label, times in (("python", _python_side(vr, calls, repeat)),
                         ("fmi", _fmi_side(fmu_path, md, vr, calls, repeat))):
        per_variable = (times["get all"] - times["get 1"]) / (len(OUTPUTS) - 1)
        fixed = times["get 1"] - per_variable
        print(f"{label:6s}: getReal 1 var {times['get 1']:.3f} us, {len(OUTPUTS)} vars "
              f"{times['get all']:.3f} us "
              f"(fixed {fixed:.3f} us + {per_variable:.3f} us per variable); "
              f"setReal 2 vars {times['set 2']:.3f} us")
    (work / "crossing").mkdir()
    crossing = _crossing(work / "crossing", calls, repeat)
    if crossing is None:
        print("crossing: skipped (no C compiler to build the no-op C function)")
    for name, (through, ctypes_only, in_process) in (crossing or {}).items():
        print(f"crossing {name:6s}: {through:.3f} us through pythonfmu's binary = "
              f"{ctypes_only:.3f} ctypes + {in_process:.3f} Python + "
              f"{through - ctypes_only - in_process:.3f} pythonfmu")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="calls per round (default 20000)")
    parser.add_argument("--repeat", type=int, default=5, help="rounds, the best is kept (default 5)")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="cosim-adapter-bench-"))
    try:
        _measure(work, args.calls, args.repeat)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's native teardown can abort at interpreter exit


if __name__ == "__main__":
    sys.exit(main())
