"""FMU instances: fmpy's ``FMU2Slave`` with the FMI 2.0 sequence as named steps.

The initialization sequence of FMI 2.0 co-simulation, one method each:

1. :meth:`Instance.instantiate` (``file:///`` resource URI, logging on, the
   process-wide logger callback, see below),
2. :meth:`Instance.setup_experiment`,
3. :meth:`Instance.set_values` with the ``"instantiated"`` assignments
   (parameters and variables with initial exact/approx),
4. :meth:`Instance.enter_initialization_mode`,
5. :meth:`Instance.set_values` with the ``"initialization"`` assignments
   (inputs), then the exchange of initial values (in :mod:`prosthesis_rig_cosim.stepping`),
6. :meth:`Instance.exit_initialization_mode`,

then ``fmi2DoStep`` per communication step (called by :mod:`prosthesis_rig_cosim.stepping`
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
what the discard-retry decision in :mod:`prosthesis_rig_cosim.stepping` reads.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import logging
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


_log = logging.getLogger("cosim.fmu")
_LEVELS = {0: logging.DEBUG, 1: logging.WARNING, 2: logging.WARNING,
           3: logging.ERROR, 4: logging.CRITICAL, 5: logging.INFO}
#: Statuses of the messages held until a failure report claims them
#: (fmi2Discard, fmi2Error, fmi2Fatal).
_FAILURE_STATUSES = (2, 3, 4)
#: Held failure messages per instance; more are logged at once.
_MAX_HELD = 32


def load_model_description(fmu_path, where="", unzip_dir=None):
    """Read an FMU's modelDescription.xml, requiring co-simulation.

    `unzip_dir`, the FMU already extracted, is read instead of the archive
    when it holds the file (the archive is not opened again); problems name
    `fmu_path` either way.

    Raises
    ------
    SspError
        If the file is unreadable, not FMI 2.0 or has no CoSimulation.
    """
    source = fmu_path
    if unzip_dir is not None and (Path(unzip_dir) / "modelDescription.xml").is_file():
        source = Path(unzip_dir) / "modelDescription.xml"
    version = _fmi_version(source)
    if version is not None and version != "2.0":
        raise SspError([f"{where}{fmu_path}: is an FMI {version} FMU; only "
                        "FMI 2.0 co-simulation is supported"])
    problems = model_description_problems(source, fmu_path)
    if problems:
        raise SspError([f"{where}{fmu_path}: modelDescription.xml{p}"
                        for p in problems])
    try:
        md = read_model_description(str(source), validate=False)
    except Exception as e:  # fmpy raises bare Exceptions
        detail = (number_problem(fmu_path) if isinstance(e, ValueError)
                  else None) or "content the FMI 2.0 schema allows but the " \
            f"reader cannot use ({type(e).__name__})"
        raise SspError([f"{where}{fmu_path}: cannot read the model "
                        f"description ({detail})"]) from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise SspError([f"{where}{fmu_path}: not an FMI 2.0 co-simulation "
                        "FMU"])
    _check_value_references(md, f"{where}{fmu_path}")
    return md


def model_description_problems(source, fmu_path=None):
    """What is wrong with a modelDescription.xml, in our words (empty: nothing found).

    `source` is the extracted file, or the FMU (`fmu_path`) is read.  Each
    problem reads `` (line L): ...`` or ``: ...``: not well-formed XML,
    what the FMI 2.0 schema (the one fmpy ships) finds, at most
    :data:`MAX_PROBLEMS`, and ModelStructure indices that name no variable.
    """
    try:
        if Path(source).is_file() and Path(source).name == "modelDescription.xml":
            data = Path(source).read_bytes()
        else:
            with zipfile.ZipFile(fmu_path or source) as zf:
                data = zf.read("modelDescription.xml")
    except (OSError, KeyError, zipfile.BadZipFile) as e:
        return [f": cannot be read ({type(e).__name__}: {e})"]
    try:
        root = etree.fromstring(data, etree.XMLParser(resolve_entities=False))
    except etree.XMLSyntaxError as e:
        line, column = (e.position + (None,))[:2] if e.position else (None, None)
        return [f" (line {line}, column {column}): not well-formed XML "
                f"({e.msg})"]
    for el in root.iter():   # malformed numbers first, in the words of number_problem
        problem = _element_number_problem(el) if isinstance(el.tag, str) else None
        if problem:
            return [f" (line {el.sourceline}): {problem}"]
    wide = [f"{v.get('name')} ({v.get('valueReference')})"
            for v in root.iterfind("ModelVariables/ScalarVariable")
            if not 0 <= int(v.get("valueReference") or 0) < UNDEFINED_VALUE_REFERENCE]
    if wide:
        return [f": {_RANGE_WORDS} " + ", ".join(wide[:5])
                + (f" and {len(wide) - 5} more" if len(wide) > 5 else "") + _RANGE_NOTE]
    schema = _fmi2_schema()
    if schema is not None and not schema.validate(root):
        found = [f" (line {e.line}): {e.message}" for e in schema.error_log]
        more = len(found) - MAX_PROBLEMS
        return found[:MAX_PROBLEMS] + ([f": ... and {more} more"] if more > 0 else [])
    return _structure_problems(root)


#: Problems of one model description listed at most.
MAX_PROBLEMS = 10


def _structure_problems(root):
    """ModelStructure entries whose ``index`` or ``dependencies`` name no variable."""
    count = len(root.findall("ModelVariables/ScalarVariable"))
    problems = []
    for el in root.iterfind("ModelStructure/*/Unknown"):
        refs = [el.get("index", "")] + (el.get("dependencies") or "").split()
        bad = [r for r in refs if not (r.isdigit() and 1 <= int(r) <= count)]
        if bad:
            problems.append(f" (line {el.sourceline}): ModelStructure entry "
                            f"names variable index {bad[0]}, but the "
                            f"variables are numbered 1 .. {count}")
    return problems[:MAX_PROBLEMS]


@functools.lru_cache(maxsize=1)
def _fmi2_schema():
    """The FMI 2.0 model description schema fmpy ships, or None without it."""
    import fmpy
    path = Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"
    try:
        return etree.XMLSchema(etree.parse(str(path)))
    except (OSError, etree.XMLSchemaParseError, etree.XMLSyntaxError):
        return None


#: fmi2UndefinedValueReference of fmi2TypesPlatform.h: names no variable.
UNDEFINED_VALUE_REFERENCE = 2 ** 32 - 1
_RANGE_WORDS = "valueReference outside 0 .. 2**32 - 2 of"
_RANGE_NOTE = " (2**32 - 1 is fmi2UndefinedValueReference)"


def _check_value_references(md, where):
    """Refuse valueReferences that would make the master read or write another
    variable than the one it means: outside what an fmi2ValueReference (32-bit
    unsigned) holds (passed to the FMU they would wrap),
    fmi2UndefinedValueReference, or one reference shared by two variables of
    the same FMI type (one get or set would serve both)."""
    bad = [f"{v.name} ({v.valueReference})" for v in md.modelVariables
           if not 0 <= int(v.valueReference) < UNDEFINED_VALUE_REFERENCE]
    if bad:
        raise SspError([f"{where}: {_RANGE_WORDS} " + ", ".join(bad[:5])
                        + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
                        + _RANGE_NOTE])
    owners, shared = {}, []
    for v in md.modelVariables:
        kind = "Integer" if v.type == "Enumeration" else v.type
        first = owners.setdefault((kind, int(v.valueReference)), v.name)
        if first != v.name:
            shared.append(f"{first} and {v.name} ({kind} valueReference "
                          f"{v.valueReference})")
    if shared:
        raise SspError([f"{where}: one valueReference for two variables of one "
                        "type: " + "; ".join(shared[:5])
                        + (f" and {len(shared) - 5} more" if len(shared) > 5 else "")
                        + " (each variable is read and set through its own)"])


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


def _fmi_version(path):
    """The fmiVersion attribute of a modelDescription.xml (of an FMU, or the file itself), or None."""
    try:
        if Path(path).suffix == ".xml":
            with open(path, "rb") as f:
                return _root_attribute(f, "fmiVersion")
        with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as f:
            return _root_attribute(f, "fmiVersion")
    except (OSError, KeyError, zipfile.BadZipFile, etree.XMLSyntaxError):
        return None


def _root_attribute(stream, name):
    """An attribute of the root element of an open XML file, parsed no further than that."""
    for _, element in etree.iterparse(stream, events=("start",)):
        return element.get(name)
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
    if head.startswith(b"\x7fELF") and _is_elf_executable(library):
        raise SspError([f"{where}{relative} is an executable program, not a "
                        "shared library (loading one can corrupt the process)"])
    if _is_pythonfmu(library):
        _check_pythonfmu_resources(where, Path(unzip_dir) / "resources")


class FMU2PrototypedSlave(FMU2Slave):
    """fmpy's ``FMU2Slave``, its C prototypes worked out once per process.

    fmpy derives each FMI function's argument and result types from the
    signature of its Python method, for every FMU it loads (2 ms each); the
    types are the same for every FMU, so the first load's are kept and only the
    library's symbols are looked up for the next.  (fmpy picks the FMI version
    by the class's name: it starts with ``FMU2``.)
    """

    _prototypes: dict | None = None   # function name -> (argnames, argtypes, restype)

    def _loadFunctions(self):
        known = FMU2PrototypedSlave._prototypes
        if known is None:
            super()._loadFunctions()
            FMU2PrototypedSlave._prototypes = {
                name: (f.argnames, f.argtypes, f.restype) for name, f in self._functions.items()}
            return
        for name, (argnames, argtypes, restype) in known.items():
            function = getattr(self.dll, name)
            function.argnames, function.argtypes, function.restype = argnames, argtypes, restype
            self._functions[name] = function


def _load_library(name, unzip_dir, model_description):
    """fmpy's ``FMU2Slave`` (it loads the library); SspError naming the member if that fails."""
    try:
        return FMU2PrototypedSlave(
            guid=model_description.guid, unzipDirectory=str(unzip_dir),
            modelIdentifier=model_description.coSimulation.modelIdentifier,
            instanceName=name)
    except Exception as e:  # fmpy raises a bare Exception holding dlopen's text
        library = _library(unzip_dir, model_description)
        reason = str(e).rpartition(f"{library}: ")[2] or str(e)
        raise SspError([f"component {name!r}: cannot load "
                        f"{library.relative_to(unzip_dir).as_posix()} "
                        f"({reason.replace(str(unzip_dir), '')})"]) from None


def _is_elf_executable(library):
    """Whether an ELF file is a program: type EXEC, or a PIE (DYN with an interpreter).

    A shared library has type DYN and, but for a few (libc itself), no
    PT_INTERP segment; dlopen may map a program before refusing it.
    """
    import struct
    with open(library, "rb") as f:
        ident = f.read(64)
        if len(ident) < 64 or ident[4] not in (1, 2) or ident[5] not in (1, 2):
            return False
        wide, order = ident[4] == 2, "<" if ident[5] == 1 else ">"
        e_type = struct.unpack_from(order + "H", ident, 16)[0]
        if e_type == 2:  # ET_EXEC
            return True
        if wide:
            phoff, = struct.unpack_from(order + "Q", ident, 32)
            phentsize, phnum = struct.unpack_from(order + "HH", ident, 54)
        else:
            phoff, = struct.unpack_from(order + "I", ident, 28)
            phentsize, phnum = struct.unpack_from(order + "HH", ident, 42)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
    types = (struct.unpack_from(order + "I", table, k * phentsize)[0]
             for k in range(len(table) // phentsize if phentsize else 0))
    return e_type == 3 and 3 in types  # ET_DYN with PT_INTERP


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
        if inst.printf_messages:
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
            if not inst.printf_messages:  # unformatted: only '%%' to undo
                text = text.replace("%%", "%")
            inst.receive(status, text)


_ROUTER = _Router()
