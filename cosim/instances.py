"""FMU instances: fmpy's ``FMU2Slave`` with the FMI 2.0 sequence as named steps.

The initialization sequence of FMI 2.0 co-simulation, one method each:

1. :meth:`Instance.instantiate` (``file:///`` resource URI, logging on, our
   logger callback so FMU messages reach the ``cosim.fmu`` log),
2. :meth:`Instance.setup_experiment`,
3. :meth:`Instance.set_values` with the ``"instantiated"`` assignments
   (parameters and variables with initial exact/approx),
4. :meth:`Instance.enter_initialization_mode`,
5. :meth:`Instance.set_values` with the ``"initialization"`` assignments
   (inputs), then the exchange of initial values (in :mod:`cosim.stepping`),
6. :meth:`Instance.exit_initialization_mode`,

then ``fmi2DoStep`` per communication step (called by :mod:`cosim.stepping`
through fmpy's ctypes functions directly), and :meth:`Instance.close`, which
terminates and frees the instance on every path and may be called twice.

:func:`read_interface` turns fmpy's ``ModelDescription`` into the pure
:class:`~cosim.plan.FmuInterface` the planner works on.
"""

from __future__ import annotations

import logging
import ctypes
import zipfile
from pathlib import Path

from lxml import etree

from fmpy import calloc, free, read_model_description
from fmpy import platform as fmpy_platform, sharedLibraryExtension
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE,
                       fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE)

from .errors import SspError, StepError
from .plan import FmuInterface, Variable
from .ssp import DefaultExperiment, Unit

__all__ = ["Instance", "read_interface", "load_model_description"]


#: Logger callbacks of every instance ever created (see ``_make_callbacks``).
_KEPT_CALLBACKS: list = []
_log = logging.getLogger("cosim.fmu")
_LEVELS = {0: logging.DEBUG, 1: logging.WARNING, 2: logging.WARNING,
           3: logging.ERROR, 4: logging.CRITICAL, 5: logging.INFO}


def load_model_description(fmu_path, where=""):
    """Read an FMU's modelDescription.xml, requiring co-simulation.

    Raises
    ------
    SspError
        If the file is unreadable, not FMI 2.0 or has no CoSimulation.
    """
    version = _fmi_version(fmu_path)
    if version is not None and version != "2.0":
        raise SspError([f"{where}{fmu_path}: is an FMI {version} FMU; only "
                        "FMI 2.0 co-simulation is supported"])
    try:
        md = read_model_description(str(fmu_path), validate=False)
    except Exception as e:  # fmpy raises bare Exceptions
        raise SspError([f"{where}{fmu_path}: cannot read the model "
                        f"description ({e})"]) from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise SspError([f"{where}{fmu_path}: not an FMI 2.0 co-simulation "
                        "FMU"])
    return md


def _fmi_version(fmu_path):
    """The fmiVersion attribute of the FMU's modelDescription.xml, or None."""
    try:
        with zipfile.ZipFile(fmu_path) as zf, zf.open("modelDescription.xml") as f:
            for _, element in etree.iterparse(f, events=("start",)):
                return element.get("fmiVersion")
    except (OSError, KeyError, zipfile.BadZipFile, etree.XMLSyntaxError):
        return None
    return None


def read_interface(md):
    """The :class:`~cosim.plan.FmuInterface` of a model description."""
    variables = {}
    for v in md.modelVariables:
        dt = v.declaredType
        unit = v.unit or (dt.unit if dt is not None else None)
        items = None
        if v.type == "Enumeration" and dt is not None:
            items = {it.name: int(it.value) for it in dt.items}
        variables[v.name] = Variable(
            name=v.name, valueReference=v.valueReference, type=v.type,
            causality=v.causality, variability=v.variability,
            initial=v.initial or _default_initial(v), start=_start(v),
            unit=unit, min=_num(v.min, dt, "min"), max=_num(v.max, dt, "max"),
            items=items)
    return FmuInterface(
        model_name=md.modelName, variables=variables, units=_units(md),
        dependencies=_deps(md.outputs),
        initial_dependencies=_deps(md.initialUnknowns),
        default_experiment=_experiment(md.defaultExperiment),
        can_get_set_state=bool(md.coSimulation.canGetAndSetFMUstate),
        can_handle_variable_step=bool(
            md.coSimulation.canHandleVariableCommunicationStepSize))


def _default_initial(v):
    if v.causality in ("parameter",):
        return "exact"
    if v.causality in ("output", "local", "calculatedParameter"):
        return "calculated"
    return None


def _start(v):
    s = v.start
    if s is None:
        return None
    if v.type == "Real":
        return float(s)
    if v.type in ("Integer", "Enumeration"):
        return int(s)
    if v.type == "Boolean":
        return s in ("true", "1", True)
    return s


def _num(value, dt, attr):
    value = value if value is not None else getattr(dt, attr, None)
    return None if value is None else float(value)


def _units(md):
    out = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        if b is None:
            out[u.name] = Unit(u.name)
            continue
        exps = {k: getattr(b, k) for k in ("kg", "m", "s", "A", "K", "mol",
                                           "cd", "rad") if getattr(b, k)}
        out[u.name] = Unit(u.name, exps, float(b.factor), float(b.offset))
    return out


def _deps(unknowns):
    out = {}
    for u in unknowns:
        out[u.variable.name] = (None if u.dependencies is None else
                                tuple(d.name for d in u.dependencies
                                      if d.causality == "input"))
    return out


def _experiment(de):
    if de is None:
        return DefaultExperiment()
    f = (lambda s: None if s is None else float(s))
    return DefaultExperiment(f(de.startTime), f(de.stopTime), f(de.stepSize))


def check_binary(name, unzip_dir, model_description):
    """Raise SspError unless the extracted FMU has a binary for this platform."""
    identifier = model_description.coSimulation.modelIdentifier
    library = Path(unzip_dir) / "binaries" / fmpy_platform / f"{identifier}{sharedLibraryExtension}"
    if not library.is_file():
        raise SspError([f"component {name!r}: the FMU has no binary for {fmpy_platform} "
                        f"(expected binaries/{fmpy_platform}/{library.name})"])


class Instance:
    """One FMU instance.

    Parameters
    ----------
    name : str
        Instance name (the SSD component name).
    unzip_dir : Path
        The extracted FMU.
    model_description : fmpy ModelDescription
    """

    def __init__(self, name, unzip_dir, model_description):
        self.name = name
        self.md = model_description
        self.unzip_dir = Path(unzip_dir)
        check_binary(name, self.unzip_dir, model_description)
        self.fmu = FMU2Slave(
            guid=model_description.guid, unzipDirectory=str(unzip_dir),
            modelIdentifier=model_description.coSimulation.modelIdentifier,
            instanceName=name)
        self.instantiated = False
        self.initialized = False
        self.last_message = None
        self.first_error = None   # first message logged with status error or fatal
        self.errors_logged = 0    # messages logged with status error or fatal
        self._callbacks = self._make_callbacks()

    # -- the FMI sequence --------------------------------------------------
    def instantiate(self):
        """fmi2Instantiate with logging on and a ``file:///`` resource URI."""
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:
            raise StepError(self.name, float("nan"), 3, "fmi2Instantiate",
                            self.last_message) from None
        self.instantiated = True

    def setup_experiment(self, start_time, stop_time=None):
        """fmi2SetupExperiment without tolerance."""
        self._call("fmi2SetupExperiment", start_time, self.fmu.setupExperiment,
                   startTime=start_time, stopTime=stop_time)

    def set_values(self, assignments, time=0.0):
        """Set a list of :class:`~cosim.plan.Assignment` values."""
        setters = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                   "Boolean": self.fmu.setBoolean,
                   "String": self.fmu.setString}
        for a in assignments:
            self._call(f"fmi2Set{a.type}", time, setters[a.type],
                       [a.valueReference], [a.value])

    def enter_initialization_mode(self, time=0.0):
        """fmi2EnterInitializationMode."""
        self._call("fmi2EnterInitializationMode", time,
                   self.fmu.enterInitializationMode)

    def exit_initialization_mode(self, time=0.0):
        """fmi2ExitInitializationMode."""
        self._call("fmi2ExitInitializationMode", time,
                   self.fmu.exitInitializationMode)
        self.initialized = True
        if self.first_error is not None:
            # An FMU may report a failed initialization only through its log
            # (our pythonfmu FMUs do: see fmus/prosthesis_rig_fmi.py).
            raise StepError(self.name, time, 3, "fmi2ExitInitializationMode",
                            self.first_error)

    def get(self, type_, vrs, time=0.0):
        """Get values of one type (slow path, for initialization)."""
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                  "Boolean": self.fmu.getBoolean,
                  "String": self.fmu.getString}[type_]
        return self._call(f"fmi2Get{type_}", time, getter, list(vrs))

    def terminated(self):
        """fmi2GetBooleanStatus(fmi2Terminated), False if unsupported."""
        try:
            return self.fmu.getBooleanStatus(3)
        except Exception:
            return False

    def close(self):
        """Terminate (if initialized) and free; safe to call twice."""
        if self.instantiated:
            if self.initialized:
                try:
                    self.fmu.terminate()
                except Exception as e:
                    _log.warning("%s: fmi2Terminate failed: %s", self.name, e)
            try:
                self.fmu.freeInstance()
            except Exception as e:
                _log.warning("%s: fmi2FreeInstance failed: %s", self.name, e)
            self.instantiated = self.initialized = False
        else:
            try:
                self.fmu.freeLibrary()
            except Exception:
                pass

    # -- helpers ------------------------------------------------------------
    def _call(self, function, time, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FMICallException as e:
            raise StepError(self.name, time, e.status, function,
                            self.last_message) from None

    def _make_callbacks(self):
        def logger(env, instance_name, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            self.last_message = text
            if status >= 3:  # fmi2Error, fmi2Fatal
                self.errors_logged += 1
                if self.first_error is None:
                    self.first_error = text
            _log.log(_LEVELS.get(status, logging.INFO), "%s: %s", self.name,
                     text)
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # fmpy's C shim formats the printf-style message
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
        except Exception:
            pass
        # Kept for the life of the process, not of this instance: pythonfmu 0.7.0
        # may call the logger of an instance after that instance was freed.
        _KEPT_CALLBACKS.append((cb, logger))
        return cb
