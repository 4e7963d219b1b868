"""The FMU adapter base and the build: generated modelDescription, hooks, guards."""

import ctypes
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.logging import addLoggerProxy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu

from prosthesis_rig_cosim.rig.build import build_fmu

SCRIPT = Path(__file__).parent / "scripts" / "prosthesis_rig_test_gain.py"
COMPONENTS = Path(__file__).parents[2] / "components"


@pytest.fixture(scope="module")
def gain_fmu(tmp_path_factory):
    return build_fmu(SCRIPT, tmp_path_factory.mktemp("adapter"))


def _collecting_callbacks(messages):
    """FMI callbacks whose logger appends (status, message) to ``messages``."""
    def logger(environment, instance_name, status, category, message):
        messages.append((status, message.decode()))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(callbacks))  # fmpy's C shim formats the printf message
    _KEEP.append((callbacks, logger))        # pythonfmu may call it after the instance is freed
    return callbacks


_KEEP = []


class Instance:
    """A started FMU2Slave with name -> value reference lookup and its log."""

    def __init__(self, path, name="g1", logging_on=True, stop_time=None, **parameters):
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(path),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.messages = []
        self.fmu.instantiate(callbacks=_collecting_callbacks(self.messages),
                             loggingOn=logging_on)
        self.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        for key, value in parameters.items():
            self.fmu.setReal([self.vr[key]], [value])

    def errors(self):
        return [text for status, text in self.messages if status >= 3]

    def real(self, name):
        return self.fmu.getReal([self.vr[name]])[0]

    def set(self, name, value):
        self.fmu.setReal([self.vr[name]], [value])

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def test_model_description_validates_with_no_problems(gain_fmu):
    assert validate_fmu(str(gain_fmu)) == []


def test_model_description_declares_units_descriptions_and_dependencies(gain_fmu):
    md = read_model_description(gain_fmu)
    assert all(v.description for v in md.modelVariables)
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["u"].declaredType is None and by_name["u"].unit == "m"
    assert by_name["y"].displayUnit == "mm"
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == {"y": ["u"], "x": [], "flag": []}
    assert [u.variable.name for u in md.initialUnknowns] == ["y", "x", "flag"]
    units = {u.name: u for u in md.unitDefinitions}
    assert units["m"].displayUnits[0].name == "mm" and units["m"].displayUnits[0].factor == 1000.0


def test_build_is_byte_reproducible(gain_fmu, tmp_path):
    again = build_fmu(SCRIPT, tmp_path)
    assert again.read_bytes() == gain_fmu.read_bytes(), "two builds of the same sources differ"


def test_build_bundles_components_and_adapter(gain_fmu):
    names = zipfile.ZipFile(gain_fmu).namelist()
    for member in ("resources/prosthesis_rig_test_gain.py", "resources/prosthesis_rig_fmi.py",
                   "resources/prosthesis_rig_components/__init__.py", "resources/pythonfmu/fmi2slave.py",
                   "resources/slavemodule.txt", "resources/build_stamp.txt",
                   "binaries/linux64/AdapterTestGain.so"):
        assert member in names, f"{member} missing from the FMU"


def test_output_with_feedthrough_follows_input_without_a_step(gain_fmu):
    inst = Instance(gain_fmu, k=3.0)
    try:
        inst.fmu.enterInitializationMode()
        inst.set("u", 2.0)
        assert inst.real("y") == 6.0, "initial output must be computed from the input"
        inst.fmu.exitInitializationMode()
        inst.set("u", -1.5)
        assert inst.real("y") == -4.5
        assert inst.real("x") == 0.0, "a state output must not change without doStep"
        inst.fmu.doStep(0.0, 0.5)
        assert inst.real("x") == -0.75
    finally:
        inst.close()


def test_one_set_of_several_variables_stores_each_in_order(gain_fmu):
    inst = Instance(gain_fmu)
    u, k = inst.vr["u"], inst.vr["k"]
    try:
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        inst.fmu.setReal([k, u], [4.0, 0.25])       # a tunable and an input in one call
        assert inst.real("y") == 1.0
        inst.fmu.setReal([u, k], [-2.0, 0.5])       # the same two in the other order
        assert inst.real("y") == -1.0
        inst.fmu.setReal([u, u], [3.0, 5.0])        # a name twice: the last value stays
        assert inst.real("y") == 2.5
        inst.fmu.setReal([], [])
        assert inst.real("y") == 2.5 and inst.errors() == []
    finally:
        inst.close()


def test_impossible_parameter_fails_initialization_naming_it(gain_fmu):
    inst = Instance(gain_fmu, k=-1.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()  # the reason is logged with status error
    assert inst.errors() == ["AdapterTestGain instance 'g1': initialization: parameter k must "
                             "be positive; got -1.0"]
    with pytest.raises(FMICallException) as failure:
        inst.fmu.doStep(0.0, 0.5)
    assert failure.value.status == 2, "a failed FMU must discard its first step"
    assert inst.fmu.getBooleanStatus(3), "a failed FMU must set fmi2Terminated"
    inst.fmu.freeInstance()


@pytest.mark.parametrize("logging_on", [False, True], ids=["logging-off", "logging-on"])
@pytest.mark.parametrize("name", ["g1", "an instance name longer than sixteen bytes",
                                  "100% %s sure"])  # the runtime passes printf formats
def test_failure_reaches_the_logger_once_even_with_logging_off(gain_fmu, logging_on, name):
    # FMI 2.0 expects the logger to have shown every error message whatever
    # loggingOn says (it switches debug logging only).
    inst = Instance(gain_fmu, name=name, logging_on=logging_on, k=-1.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    # (a warning may come first: a note on the kernels, which FMI 2.0 also shows)
    assert [m for m in inst.messages if m[0] >= 3] == [
        (3, f"AdapterTestGain instance {name!r}: initialization: "
            "parameter k must be positive; got -1.0")]
    with pytest.raises(FMICallException):
        inst.fmu.doStep(0.0, 0.5)
    assert len(inst.errors()) == 2 and "failed earlier" in inst.errors()[1]
    inst.fmu.freeInstance()


def test_fixed_parameter_is_set_in_initialization_but_refused_after(gain_fmu):
    inst = Instance(gain_fmu, x0=1.0)
    inst.fmu.enterInitializationMode()
    inst.set("x0", 2.0)                   # initialization mode: allowed
    inst.fmu.exitInitializationMode()
    assert inst.real("x") == 2.0 and inst.errors() == []
    inst.set("k", 4.0)                    # tunable: allowed while stepping
    assert inst.errors() == []
    inst.set("x0", 5.0)                   # fixed: refused, visibly
    assert inst.real("x0") == 2.0, "a refused value must not change"
    assert inst.errors() == ["AdapterTestGain instance 'g1': fmi2Set refused in state "
                             "'stepping': fixed parameter x0 can only be set before "
                             "exitInitializationMode; the value is unchanged"]
    with pytest.raises(FMICallException) as failure:
        inst.fmu.doStep(0.0, 0.5)
    assert failure.value.status == 2, "the refusal fails the FMU (FMI: status error)"
    inst.fmu.freeInstance()


def test_master_reports_a_refused_fixed_parameter(gain_fmu):
    from types import SimpleNamespace

    from prosthesis_rig_cosim.errors import StepError
    from prosthesis_rig_cosim.instances import Instance as MasterInstance

    md = read_model_description(gain_fmu)
    x0 = next(v.valueReference for v in md.modelVariables if v.name == "x0")
    inst = MasterInstance("g", extract(gain_fmu), md)
    try:
        inst.instantiate()
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        with pytest.raises(StepError) as failure:
            inst.set_values([SimpleNamespace(type="Real", valueReference=x0, value=3.0)], 0.25)
        assert failure.value.status == 3 and failure.value.function == "fmi2SetReal"
        assert str(failure.value).startswith("g: fmi2SetReal failed with status 3 (error) at "
                                             "t = 0.25 s: AdapterTestGain instance 'g': fmi2Set "
                                             "refused in state 'stepping': fixed parameter x0")
        assert inst.get("Real", [x0])[0] == 0.0
    finally:
        inst.close()


def test_do_step_refuses_to_pass_the_stop_time(gain_fmu):
    inst = Instance(gain_fmu, stop_time=1.0)
    inst.fmu.enterInitializationMode()
    inst.set("u", 1.0)
    inst.fmu.exitInitializationMode()
    for k in range(10):                   # ends at 9 * 0.1 + 0.1, a rounding past 1.0
        inst.fmu.doStep(k * 0.1, 0.1)
    assert inst.real("x") == pytest.approx(1.0, rel=1e-12) and inst.errors() == []
    with pytest.raises(FMICallException) as failure:
        inst.fmu.doStep(10 * 0.1, 0.1)
    assert failure.value.status == 2
    assert inst.errors() == ["AdapterTestGain instance 'g1': doStep from t = 1.0 s by 0.1 s "
                             "ends past the stop time 1.0 s given to setupExperiment"]
    assert inst.real("x") == pytest.approx(1.0, rel=1e-12), "the refused step did nothing"
    inst.fmu.freeInstance()


def test_do_step_refuses_a_discontinuous_communication_point(gain_fmu):
    inst = Instance(gain_fmu)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    inst.fmu.doStep(0.0, 0.25)
    with pytest.raises(FMICallException) as failure:
        inst.fmu.doStep(0.5, 0.25)
    assert failure.value.status == 2
    assert any("expected currentCommunicationPoint = 0.25 but was 0.5" in m
               for m in inst.errors()), inst.messages
    inst.fmu.freeInstance()


def test_failures_leave_the_process_usable(gain_fmu):
    # pythonfmu 0.7.0 corrupts its process when a Python exception reaches it;
    # the adapter never lets one through, so failing and healthy instances mix.
    for i in range(20):
        bad = Instance(gain_fmu, name=f"bad{i}", k=-1.0)
        bad.fmu.enterInitializationMode()
        bad.fmu.exitInitializationMode()
        bad.fmu.freeInstance()
        good = Instance(gain_fmu, name=f"good{i}")
        good.fmu.enterInitializationMode()
        good.set("u", 1.0)
        good.fmu.exitInitializationMode()
        good.fmu.doStep(0.0, 0.5)
        assert good.real("x") == 0.5
        good.close()


def test_fmu_refuses_to_run_beside_other_components_sources(tmp_path):
    # In a fresh process (pythonfmu shares one interpreter per process, which is
    # exactly the trap under test): load the project's components, then an FMU
    # built from a changed copy of them.
    changed = tmp_path / "components"
    shutil.copytree(COMPONENTS, changed, ignore=shutil.ignore_patterns("__pycache__"))
    with open(changed / "__init__.py", "a") as handle:
        handle.write("\n# a different version\n")
    other = build_fmu(SCRIPT, tmp_path / "fmu", components_dir=changed)
    program = f"""
import prosthesis_rig_components as components
from fmpy import calloc, extract, free, read_model_description
from fmpy.logging import addLoggerProxy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
md = read_model_description({str(other)!r})
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(other)!r}),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="other")
try:
    fmu.instantiate(loggingOn=True)
except Exception as exc:
    print("refused:", exc)
"""
    run = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                         timeout=120)
    assert "refused:" in run.stdout, run.stdout + run.stderr
    assert "are already loaded in this process" in run.stdout
    assert str(COMPONENTS) in run.stdout, "the message must say where the loaded sources are"


IGNORING = '''"""An FMU whose output ignores one of its inputs."""
from prosthesis_rig_fmi import RigSlave, Var
class AdapterTestIgnoring(RigSlave):
    MODEL_NAME = "AdapterTestIgnoring"
    DESCRIPTION = "y = u; the input w is never used"
    VARIABLES = (
        Var("u", "input", "used", unit="m", start=0.0),
        Var("w", "input", "ignored", unit="m", start=0.0),
        Var("y", "output", "u after the step", unit="m"),
    )
    def step(self, t, h):
        self.y = self.u
'''


#: The steps of the test below, in a process of their own (an FMU in this one would run
#: the interpreted hot paths: the tests have imported ``components`` from the checkout).
_IGNORING_RUN = '''
import json, sys
sys.path.insert(0, sys.argv[2])
from test_adapter import Instance
from fmpy.fmi1 import FMICallException
bad = float(sys.argv[3])
inst = Instance(sys.argv[1])
u, w = inst.vr["u"], inst.vr["w"]
inst.fmu.enterInitializationMode()
inst.fmu.exitInitializationMode()
inst.fmu.doStep(0.0, 0.5)
inst.fmu.setReal([w, u], [bad, 1.0])
inst.fmu.setReal([w], [2.0])            # set over before the step: no failure
inst.fmu.doStep(0.5, 0.5)
first = [inst.real("y"), inst.errors()]
inst.fmu.setReal([u, w], [3.0, bad])
try:
    inst.fmu.doStep(1.0, 0.5)
    refused = False
except FMICallException:
    refused = True
print(json.dumps({"first": first, "refused": refused, "errors": inst.errors(),
                  "compiled": "prosthesis_rig_hot_compiled" in sys.modules}))
'''


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_a_non_finite_input_no_output_shows_still_fails_the_step(tmp_path, bad):
    """Every Real input is checked at each step (also those no output depends on),
    whichever way it was set, and a value set over the bad one clears it; with the
    compiled hot paths where the FMU carries them."""
    import json

    script = tmp_path / "prosthesis_rig_test_ignoring.py"
    script.write_text(IGNORING)
    fmu = build_fmu(script, tmp_path / "out")
    run = subprocess.run([sys.executable, "-c", _IGNORING_RUN, str(fmu), str(Path(__file__).parent),
                          bad], capture_output=True, text=True, check=True)
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["first"] == [1.0, []]
    assert result["refused"]
    assert any(f"at t = 1.0 s: input w is {float(bad)!r}" in e for e in result["errors"]), result
    carries = "resources/prosthesis_rig_hot_compiled.json" in zipfile.ZipFile(fmu).namelist()
    assert result["compiled"] == carries
