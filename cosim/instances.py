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
import mmap
import os
import re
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
        detail = (number_problem(fmu_path) if isinstance(e, ValueError)
                  else None) or str(e)
        raise SspError([f"{where}{fmu_path}: cannot read the model "
                        f"description ({detail})"]) from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise SspError([f"{where}{fmu_path}: not an FMI 2.0 co-simulation "
                        "FMU"])
    return md


#: Numeric attributes of modelDescription.xml and their conversion; by
#: element for ``start``/``min``/``max``/``nominal`` (the variable's type).
_NUMBER_ATTRIBUTES = {
    "valueReference": int, "numberOfEventIndicators": int, "derivative": int,
    "index": int, "factor": float, "offset": float, "startTime": float,
    "stopTime": float, "tolerance": float, "stepSize": float,
    **{k: int for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")},
}
_TYPED_ATTRIBUTES = ("start", "min", "max", "nominal")
_TYPE_CONVERSION = {"Real": float, "Integer": int, "Enumeration": int,
                    "Boolean": lambda s: {"true": 1, "false": 0, "1": 1,
                                          "0": 0}[s]}


def number_problem(fmu_path):
    """The first number of the FMU's modelDescription.xml that is none, or None.

    ``modelDescription.xml (line 12): attribute start='abc' of Real is not a
    valid number``: what fmpy's "could not convert string to float" lacks.
    """
    try:
        with zipfile.ZipFile(fmu_path) as zf, zf.open("modelDescription.xml") as f:
            for _, el in etree.iterparse(f, events=("start",)):
                problem = _element_number_problem(el)
                if problem:
                    return f"modelDescription.xml (line {el.sourceline}): {problem}"
    except (OSError, KeyError, zipfile.BadZipFile, etree.XMLSyntaxError):
        return None
    return None


def _element_number_problem(el):
    tag = etree.QName(el).localname
    for attr, raw in el.attrib.items():
        conv = _NUMBER_ATTRIBUTES.get(attr)
        if attr in _TYPED_ATTRIBUTES:
            conv = _TYPE_CONVERSION.get(tag)
        if conv is None:
            continue
        try:
            conv(raw)
        except (KeyError, ValueError):
            return (f"attribute {attr}={raw!r} of {tag} is not a valid "
                    f"{'Boolean' if tag == 'Boolean' else 'number'}")
    return None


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


#: What a modelIdentifier may be: a C identifier (FMI 2.0, 2.2.1), so never a path.
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
#: The first bytes of a shared library, by platform prefix.
_LIBRARY_MAGIC = {"linux": (b"\x7fELF",), "win": (b"MZ",),
                  "darwin": (b"\xcf\xfa\xed\xfe", b"\xca\xfe\xba\xbe")}
#: A library exported by PythonFMU reads this file of resources/ (and crashes without it).
PYTHONFMU_MODULE_FILE = "slavemodule.txt"


def check_binary(name, unzip_dir, model_description):
    """Raise SspError unless the extracted FMU has a loadable-looking binary for this platform.

    Checked before any library is loaded: the modelIdentifier is a C
    identifier (so the library cannot lie outside the FMU), the library is a
    file that starts like a shared library of this platform, and a library
    exported by PythonFMU finds ``resources/slavemodule.txt`` and the module
    that file names.
    """
    where = f"component {name!r}: "
    identifier = model_description.coSimulation.modelIdentifier or ""
    if not _IDENTIFIER.match(identifier):
        raise SspError([f"{where}modelIdentifier {identifier!r} is not a C "
                        "identifier (FMI 2.0); refused"])
    library = _library(unzip_dir, model_description)
    relative = library.relative_to(unzip_dir).as_posix()
    if not library.is_file():
        raise SspError([f"{where}the FMU has no binary for {fmpy_platform} "
                        f"(expected {relative})"])
    with open(library, "rb") as f:
        head = f.read(4)
    magic = next((m for p, m in _LIBRARY_MAGIC.items()
                  if fmpy_platform.startswith(p)), None)
    if magic and not head.startswith(magic):
        raise SspError([f"{where}{relative} is not a shared library for "
                        f"{fmpy_platform}"])
    if _is_pythonfmu(library):
        _check_pythonfmu_resources(where, Path(unzip_dir) / "resources")


def _load_library(name, unzip_dir, model_description):
    """fmpy's ``FMU2Slave`` (it loads the library); SspError naming the member if that fails."""
    try:
        return FMU2Slave(
            guid=model_description.guid, unzipDirectory=str(unzip_dir),
            modelIdentifier=model_description.coSimulation.modelIdentifier,
            instanceName=name)
    except Exception as e:  # fmpy raises a bare Exception holding dlopen's text
        library = _library(unzip_dir, model_description)
        reason = str(e).rpartition(f"{library}: ")[2] or str(e)
        raise SspError([f"component {name!r}: cannot load "
                        f"{library.relative_to(unzip_dir).as_posix()} "
                        f"({reason.replace(str(unzip_dir), '')})"]) from None


def _library(unzip_dir, model_description):
    """Path of the FMU's co-simulation library for this platform."""
    identifier = model_description.coSimulation.modelIdentifier
    return (Path(unzip_dir) / "binaries" / fmpy_platform
            / f"{identifier}{sharedLibraryExtension}")


def _is_pythonfmu(library):
    """Whether the library is PythonFMU's export layer (it names slavemodule.txt)."""
    with open(library, "rb") as f:
        if not os.fstat(f.fileno()).st_size:
            return False
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            return data.find(PYTHONFMU_MODULE_FILE.encode()) >= 0


def _check_pythonfmu_resources(where, resources):
    listing = resources / PYTHONFMU_MODULE_FILE
    if not listing.is_file():
        raise SspError([f"{where}the FMU was exported by PythonFMU but has no "
                        f"resources/{PYTHONFMU_MODULE_FILE}"])
    try:
        module = listing.read_text("utf-8").strip()
    except (OSError, UnicodeDecodeError):
        module = ""
    if not (_IDENTIFIER.match(module) and (
            (resources / f"{module}.py").is_file()
            or (resources / module / "__init__.py").is_file())):
        raise SspError([f"{where}resources/{PYTHONFMU_MODULE_FILE} names "
                        f"{module!r}, which is no Python module in resources/"])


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
        # PythonFMU passes each message as a printf format without arguments:
        # formatting it in C would read arguments that do not exist.
        self.printf_messages = not _is_pythonfmu(
            _library(self.unzip_dir, model_description))
        self.fmu = _load_library(name, self.unzip_dir, model_description)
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
            if not self.printf_messages:
                text = text.replace("%%", "%")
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
        if self.printf_messages:
            try:  # fmpy's C shim formats the printf-style message
                from fmpy.logging import addLoggerProxy
                addLoggerProxy(ctypes.byref(cb))
            except Exception:
                pass
        # Kept for the life of the process, not of this instance: pythonfmu 0.7.0
        # may call the logger of an instance after that instance was freed.
        _KEPT_CALLBACKS.append((cb, logger))
        return cb
