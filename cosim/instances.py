"""FMU instances: fmpy's ``FMU2Slave`` with the FMI 2.0 sequence as named steps.

The initialization sequence of FMI 2.0 co-simulation, one method each:

1. :meth:`Instance.instantiate` (``file:///`` resource URI, logging on, the
   process-wide logger callback, see below),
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

FMU messages: every instance is given the same logger callback, and each
message is credited to the instance named by its ``instanceName`` argument
(the ``componentEnvironment`` pointer, a per-instance id, only breaks a tie
between live instances of the same name).  Which callback is called says
nothing: fmpy's C formatting shim keeps one callback for the whole process,
the one of the instance set up last.  Information and warning messages go to
the ``cosim.fmu`` log at once.  Failure messages (status discard, error or
fatal) are held by their instance until the master reports the failure they
explain, so that each is printed once, inside that report; those no failure
claimed are logged when the instance is closed.  Each instance counts the
error and fatal messages it sent (:attr:`Instance.errors_logged`), which is
what the discard-retry decision in :mod:`cosim.stepping` reads.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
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


_log = logging.getLogger("cosim.fmu")
_LEVELS = {0: logging.DEBUG, 1: logging.WARNING, 2: logging.WARNING,
           3: logging.ERROR, 4: logging.CRITICAL, 5: logging.INFO}
#: Statuses of the messages held until a failure report claims them
#: (fmi2Discard, fmi2Error, fmi2Fatal).
_FAILURE_STATUSES = (2, 3, 4)
#: Held failure messages per instance; more are logged at once.
_MAX_HELD = 32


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
    """The FMU's units by name: each Unit, then each DisplayUnit not named like a Unit.

    A DisplayUnit ``d`` of unit ``u`` (FMI 2.0: ``v_d = factor * v_u + offset``)
    becomes a unit of ``u``'s base units with SI value
    ``f_u * (v_d - offset) / factor + o_u``.
    """
    out = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        if b is None:
            out[u.name] = Unit(u.name)
            continue
        exps = {k: getattr(b, k) for k in ("kg", "m", "s", "A", "K", "mol",
                                           "cd", "rad") if getattr(b, k)}
        out[u.name] = Unit(u.name, exps, float(b.factor), float(b.offset))
    for u in md.unitDefinitions:
        base = out[u.name]
        for d in u.displayUnits:
            if d.name in out:
                continue
            factor, offset = float(d.factor), float(d.offset)
            out[d.name] = Unit(d.name, dict(base.exponents),
                               base.factor / factor,
                               base.offset - base.factor * offset / factor)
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
        self.last_message = None  # the last message this instance sent
        self.first_error = None   # its first message with status error or fatal
        self.errors_logged = 0    # its messages with status error or fatal
        self._held = []           # (status, text) of failure messages not yet reported
        self._callbacks = _ROUTER.register(self)

    # -- the FMI sequence --------------------------------------------------
    def instantiate(self):
        """fmi2Instantiate with logging on and a ``file:///`` resource URI."""
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:
            raise StepError(self.name, float("nan"), 3, "fmi2Instantiate",
                            self.take_failure_messages()) from None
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
        if self.errors_logged:
            # An FMU may report a failed initialization only through its log
            # (our pythonfmu FMUs do: see fmus/prosthesis_rig_fmi.py).
            raise StepError(self.name, time, 3, "fmi2ExitInitializationMode",
                            self.take_failure_messages() or self.first_error)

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
        """Terminate (if initialized) and free; safe to call twice.

        Failure messages that no report claimed are logged now.
        """
        try:
            self._close()
        finally:
            self._log_held()
            _ROUTER.unregister(self)

    def _close(self):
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

    # -- messages -----------------------------------------------------------
    def take_failure_messages(self):
        """The failure messages held for a report, joined (None if none).

        They count as reported: the caller puts them into its error.
        """
        if not self._held:
            return None
        text = "; ".join(t for _, t in self._held)
        self._held.clear()
        return text

    def receive(self, status, text):
        """Take one message this instance sent (called by the router)."""
        self.last_message = text
        if status in (3, 4):
            self.errors_logged += 1
            if self.first_error is None:
                self.first_error = text
        if status not in _FAILURE_STATUSES:
            _log.log(_LEVELS.get(status, logging.INFO), "%s: %s", self.name, text)
            return
        if len(self._held) >= _MAX_HELD:
            self._log_held()
        self._held.append((status, text))

    def _log_held(self):
        for status, text in self._held:
            _log.log(_LEVELS[status], "%s: %s", self.name, text)
        self._held.clear()

    # -- helpers ------------------------------------------------------------
    def _call(self, function, time, fn, *args, **kwargs):
        """Call `fn`; a failing status or an error logged during it raises StepError."""
        errors = self.errors_logged
        try:
            result = fn(*args, **kwargs)
        except FMICallException as e:
            raise StepError(self.name, time, e.status, function,
                            self.take_failure_messages()) from None
        if self.errors_logged != errors:
            # FMI 2.0: a message with status error means the FMU cannot go on,
            # even where (as in pythonfmu) the call itself returned fmi2OK.
            raise StepError(self.name, time, 3, function,
                            self.take_failure_messages())
        return result


class _Router:
    """The one logger callback of the process and the live instances it serves.

    Each instance gets its own ``fmi2CallbackFunctions`` (with a unique
    ``componentEnvironment``) holding the same logger function.  The structs
    are kept for the life of the process: pythonfmu 0.7.0 may call the logger
    of an instance after that instance was freed.
    """

    def __init__(self):
        self._by_name = {}     # instance name -> live Instances of that name
        self._by_env = {}      # componentEnvironment value -> live Instance
        self._ids = itertools.count(1)
        self._kept = []
        self.logger = fmi2CallbackLoggerTYPE(self._route)

    def register(self, inst):
        """The callbacks struct of a new instance."""
        env = next(self._ids)
        inst._env = env
        self._by_env[env] = inst
        self._by_name.setdefault(inst.name, []).append(inst)
        cb = fmi2CallbackFunctions()
        cb.logger = self.logger
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = env
        try:  # fmpy's C shim formats the printf-style message
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
        except Exception:
            pass
        self._kept.append(cb)
        return cb

    def unregister(self, inst):
        """Forget a closed instance (its late messages are logged, not credited)."""
        self._by_env.pop(getattr(inst, "_env", None), None)
        same = self._by_name.get(inst.name, [])
        if inst in same:
            same.remove(inst)
        if not same:
            self._by_name.pop(inst.name, None)

    def find(self, name, env):
        """The live instance named `name`; `env` picks it among namesakes."""
        inst = self._by_env.get(env)
        if inst is not None and inst.name == name:
            return inst
        same = self._by_name.get(name)
        return same[-1] if same else None

    def _route(self, env, instance_name, status, category, message):
        name = instance_name.decode("utf-8", "replace") if instance_name else ""
        text = message.decode("utf-8", "replace") if message else ""
        inst = self.find(name, env)
        if inst is None:
            _log.log(_LEVELS.get(status, logging.INFO), "%s: %s", name, text)
        else:
            inst.receive(status, text)


_ROUTER = _Router()
