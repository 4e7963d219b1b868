"""Glue between pythonfmu's ``Fmi2Slave`` and a table of FMI variables.

Every FMU of this project is a subclass of :class:`RigSlave` that declares

* ``MODEL_NAME``: the FMI modelIdentifier (the FMU becomes ``<MODEL_NAME>.fmu``);
* ``DESCRIPTION``: one line for modelDescription.xml;
* ``VARIABLES``: a tuple of :class:`Var`, the single source of truth from which
  the pythonfmu registration *and* the complete modelDescription.xml (units,
  display units, variabilities, InitialUnknowns, ModelStructure dependencies)
  are generated (see :func:`model_description_xml`);

and implements up to four hooks, with no FMI in them:

``configure()``
    Read the parameters from the attributes (``self.<name>``), validate them
    and build the component.  Raise ``ValueError`` naming the parameter and its
    value.  Called before ``start`` and again before the next step after a
    tunable parameter was set.
``start()``
    Set the initial state and every output attribute.  Called when
    initialization mode is left and, lazily, when outputs are read during
    initialization mode.
``step(t, h)``
    Advance from ``t`` to ``t + h`` with the current inputs and write the outputs.
``feedthrough()``
    Optional: recompute the outputs that have direct feedthrough
    (``Var.depends_on``) from the current inputs.  Called lazily when such an
    output is read after an input was set.

Optional FMU state (``fmi2GetFMUstate``/``fmi2SetFMUstate``, used by a master
to roll a discarded step back): a subclass that sets
``CAN_GET_AND_SET_STATE = True`` is declared with
``canGetAndSetFMUstate="true"``.  Its saved state holds the value of every
variable, the base's own bookkeeping (mode, time, dirty flags, failure) and
whatever the hook ``get_state()`` returns for the model's internal state that
lives outside the variables (a copy, not a reference to mutable objects);
``set_state(state)`` gets that value back.  The defaults save nothing.
Without the flag a state call logs an error and fails the FMU.

Every variable's value lives in the attribute of the same name.

The base class keeps the FMI 2.0 contract: a fixed parameter set after
``exitInitializationMode`` is refused (the value does not change, an error
message names it, the FMU fails); ``do_step`` is guarded the way the Modelica
Reference-FMUs do (the communication point must continue where the last step
ended, the step must be positive, and it must not end past a stop time given
to ``setupExperiment``); every Real input and output must be finite (one check
of both after each step: a non-finite input fails the step naming the input,
even where the model raised on it, then a non-finite output naming the output);
and an exception from a hook becomes a message on the FMU logger (status
fmi2Error).  Warnings and errors reach the host's logger even with logging
off, as FMI 2.0 expects (see ``RigSlave.report``).

Failures are never raised into pythonfmu: pythonfmu 0.7.0 turns a Python
exception into fmi2Fatal and mishandles the reference counts on that path, so
that a later instantiation or garbage collection in the same process crashes.
Instead a failed FMU logs the reason with status fmi2Error, stays in a failed
state, and answers the next ``fmi2DoStep`` with fmi2Discard and the terminated
flag set (pythonfmu's mapping of ``do_step`` returning False).  A failure during
initialization is therefore reported by the log message at
``fmi2ExitInitializationMode`` (our master stops there, naming the message) and,
for any master, by the discard of the first step.

This module is bundled into every FMU next to its script, together with the
``components`` package.  pythonfmu runs all FMUs of a process in one Python
interpreter, so a module loaded by one FMU is seen by all: at instantiation
each FMU compares the source stamp written into its own ``resources/`` at build
time with the stamp of the ``components`` package and of this module actually
loaded in the process, and refuses to run on a mismatch; the stamp's second
word names the compiled kernels built in, which must not differ from compiled
kernels already running (``prosthesis_rig_components.kernel_loader.compatibility``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import operator
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterable, Sequence
from xml.etree.ElementTree import Element, SubElement, tostring

__all__ = [
    "Var",
    "with_ranges",
    "RigSlave",
    "kept_by",
    "UNITS",
    "DISPLAY_UNITS",
    "model_description_xml",
    "source_stamp",
    "BUILD_STAMP_FILE",
]

#: Name of the file in ``resources/`` that holds the build's source stamp.
BUILD_STAMP_FILE = "build_stamp.txt"

#: SI base-unit exponents of every unit an FMU of this project may declare
#: (FMI 2.0 ``BaseUnit`` attributes: kg, m, s, A, K, mol, cd, rad).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "kg": {"kg": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2},
    "1/s": {"s": -1},
    "Hz": {"s": -1},
    "kg.m": {"kg": 1, "m": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N/V": {"s": 1, "A": 1, "m": -1},
    "N.m/V": {"s": 1, "A": 1},
    "V/m": {"kg": 1, "m": 1, "s": -3, "A": -1},
    "V/rad": {"kg": 1, "m": 2, "s": -3, "A": -1, "rad": -1},
    "V.s/m": {"kg": 1, "m": 1, "s": -2, "A": -1},
    "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1},
    "m/s2/V": {"m": -1, "s": 1, "A": 1, "kg": -1},
    "rad/s2/V": {"rad": 1, "m": -2, "s": 1, "A": 1, "kg": -1},
    "kg.m2/s": {"kg": 1, "m": 2, "s": -1},
}

#: Display units: name -> (unit it displays, factor), value_display = value / factor.
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "mm": ("m", 1e-3),
    "mm/s": ("m/s", 1e-3),
    "deg": ("rad", math.pi / 180.0),
    "deg/s": ("rad/s", math.pi / 180.0),
    "deg/s2": ("rad/s2", math.pi / 180.0),
}

_CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")
_TYPES = ("Real", "Integer", "Boolean", "String")
_VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")


@dataclass(frozen=True)
class Var:
    """One FMI scalar variable of an FMU's table.

    Parameters
    ----------
    name : str
        FMI variable name, also the attribute that holds the value.
    causality : str
        ``"parameter"``, ``"calculatedParameter"``, ``"input"``, ``"output"`` or ``"local"``.
    description : str
        Human-readable description (required: every variable has one).
    start : float, int, bool or str
        Start value (for outputs: the value before the first computation).
    unit : str, optional
        SI unit name from :data:`UNITS` (Real only); ``""`` means none.
    display_unit : str, optional
        A key of :data:`DISPLAY_UNITS` whose base is ``unit``.
    type : str
        ``"Real"``, ``"Integer"``, ``"Boolean"`` or ``"String"``.
    variability : str, optional
        Default: ``fixed`` for parameters, ``continuous`` for Real inputs,
        outputs and locals, ``discrete`` for the other types.
    depends_on : tuple of str
        Outputs only: the inputs this output depends on directly within a
        communication point (step-mode direct feedthrough).  Empty: none.
    initial_depends_on : tuple of str or None
        Outputs only: the inputs this output depends on during initialization
        mode.  ``None`` means the same as ``depends_on``.  Parameters (and
        calculated parameters) are always added.
    min, max : float, optional
        Declared range (Real and Integer), inclusive: where physics or the rig
        bounds a parameter.  The master refuses a value outside it before
        initialization, and the FMU refuses it too when initialization ends
        (or a tunable one changes).
    """

    name: str
    causality: str
    description: str
    start: Any = 0.0
    unit: str = ""
    display_unit: str = ""
    type: str = "Real"
    variability: str = ""
    depends_on: tuple[str, ...] = ()
    initial_depends_on: tuple[str, ...] | None = None
    min: float | None = None
    max: float | None = None

    def __post_init__(self):
        problems = []
        if self.causality not in _CAUSALITIES:
            problems.append(f"causality {self.causality!r} is not one of {_CAUSALITIES}")
        if self.type not in _TYPES:
            problems.append(f"type {self.type!r} is not one of {_TYPES}")
        if self.variability and self.variability not in _VARIABILITIES:
            problems.append(f"variability {self.variability!r} is not one of {_VARIABILITIES}")
        if not self.description:
            problems.append("has no description")
        if self.unit and self.unit not in UNITS:
            problems.append(f"unit {self.unit!r} is not defined in UNITS")
        if self.unit and self.type != "Real":
            problems.append(f"is of type {self.type} and cannot have a unit")
        if self.display_unit:
            base = DISPLAY_UNITS.get(self.display_unit, (None,))[0]
            if base != self.unit:
                problems.append(
                    f"display unit {self.display_unit!r} does not display unit {self.unit!r}")
        low = -math.inf if self.min is None else self.min
        high = math.inf if self.max is None else self.max
        if (self.min is not None or self.max is not None) and not low <= self.start <= high:
            problems.append(f"start {self.start!r} is outside its range [{low!r}, {high!r}]")
        if (self.depends_on or self.initial_depends_on) and self.causality != "output":
            problems.append("only outputs can declare dependencies")
        if problems:
            raise ValueError(f"variable {self.name!r} " + "; ".join(problems))

    @property
    def effective_variability(self) -> str:
        """The declared variability, or the default for its causality and type."""
        if self.variability:
            return self.variability
        if self.causality in ("parameter", "calculatedParameter"):
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"


def with_ranges(variables: Iterable[Var], ranges: dict[str, tuple[float, float]]) -> tuple[Var, ...]:
    """`variables` with ``min``/``max`` set from ``ranges`` (name -> (min, max)).

    Raises ``ValueError`` for a name of ``ranges`` that is not in the table.
    """
    table = tuple(variables)
    unknown = sorted(set(ranges) - {v.name for v in table})
    if unknown:
        raise ValueError(f"ranges for unknown variables {unknown}")
    return tuple(dataclasses.replace(v, min=ranges[v.name][0], max=ranges[v.name][1])
                 if v.name in ranges else v for v in table)


def _check_table(variables: Sequence[Var]) -> None:
    names = [v.name for v in variables]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"duplicate variable names {duplicates}")
    inputs = {v.name for v in variables if v.causality == "input"}
    for var in variables:
        for dep in var.depends_on + (var.initial_depends_on or ()):
            if dep not in inputs:
                raise ValueError(
                    f"output {var.name!r} depends on {dep!r}, which is not an input")


# ---------------------------------------------------------------------------
# modelDescription.xml
# ---------------------------------------------------------------------------

def _format_start(var: Var) -> str:
    if var.type == "Boolean":
        return "true" if var.start else "false"
    if var.type == "Real":
        return repr(float(var.start))
    if var.type == "Integer":
        return str(int(var.start))
    return str(var.start)


def _needs_start(var: Var) -> bool:
    # Outputs are "calculated" (listed in InitialUnknowns) and carry no start.
    return var.causality in ("parameter", "input") or var.effective_variability == "constant"


def _unit_definitions(root: Element, variables: Iterable[Var]) -> None:
    used = sorted({v.unit for v in variables if v.unit})
    if not used:
        return
    displays: dict[str, list[str]] = {}
    for var in variables:
        if var.display_unit:
            displays.setdefault(var.unit, [])
            if var.display_unit not in displays[var.unit]:
                displays[var.unit].append(var.display_unit)
    units = SubElement(root, "UnitDefinitions")
    for name in used:
        unit = SubElement(units, "Unit", name=name)
        SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
        for display in sorted(displays.get(name, ())):
            factor = DISPLAY_UNITS[display][1]
            # FMI: value_unit = factor * value_display_unit  ->  display = value / factor
            SubElement(unit, "DisplayUnit", name=display, factor=repr(1.0 / factor))


def _scalar_variable(var: Var, value_reference: int) -> Element:
    attrib = {
        "name": var.name,
        "valueReference": str(value_reference),
        "description": var.description,
        "causality": var.causality,
        "variability": var.effective_variability,
    }
    if var.causality in ("output", "calculatedParameter", "local"):
        attrib["initial"] = "calculated"
    sv = Element("ScalarVariable", attrib)
    type_attrib: dict[str, str] = {}
    if var.unit:
        type_attrib["unit"] = var.unit
    if var.display_unit:
        type_attrib["displayUnit"] = var.display_unit
    if var.min is not None:
        type_attrib["min"] = repr(var.min) if var.type == "Real" else str(int(var.min))
    if var.max is not None:
        type_attrib["max"] = repr(var.max) if var.type == "Real" else str(int(var.max))
    if _needs_start(var):
        type_attrib["start"] = _format_start(var)
    SubElement(sv, var.type, type_attrib)
    return sv


def _model_structure(root: Element, variables: Sequence[Var]) -> None:
    index = {v.name: i + 1 for i, v in enumerate(variables)}
    parameters = [index[v.name] for v in variables if v.causality == "parameter"]
    structure = SubElement(root, "ModelStructure")
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        node = SubElement(structure, "Outputs")
        for var in outputs:
            deps = " ".join(str(index[d]) for d in var.depends_on)
            SubElement(node, "Unknown", index=str(index[var.name]), dependencies=deps)
    calculated = [v for v in variables if v.causality in ("output", "calculatedParameter")]
    if calculated:
        node = SubElement(structure, "InitialUnknowns")
        for var in calculated:
            init_inputs = var.depends_on if var.initial_depends_on is None else var.initial_depends_on
            deps = sorted({index[d] for d in init_inputs} | set(parameters))
            SubElement(node, "Unknown", index=str(index[var.name]),
                       dependencies=" ".join(map(str, deps)))


def model_description_xml(slave_class: type, guid: str, generation_tool: str) -> bytes:
    """Return the complete modelDescription.xml of a :class:`RigSlave` subclass.

    Parameters
    ----------
    slave_class : type
        The FMU class (its ``MODEL_NAME``, ``DESCRIPTION``, ``VARIABLES``,
        ``DEFAULT_STEP_SIZE`` and ``DEFAULT_STOP_TIME`` are read).
    guid : str
        The GUID to write (the build derives it from the FMU's content).
    generation_tool : str
        Written to ``generationTool``.

    Returns
    -------
    bytes
        UTF-8 XML, deterministic for the same arguments (no date is written).
    """
    variables = slave_class.VARIABLES
    _check_table(variables)
    root = Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": slave_class.MODEL_NAME,
        "guid": guid,
        "description": slave_class.DESCRIPTION,
        "generationTool": generation_tool,
        "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0",
    })
    SubElement(root, "CoSimulation", {
        "modelIdentifier": slave_class.MODEL_NAME,
        "needsExecutionTool": "true",
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true" if getattr(slave_class, "CAN_GET_AND_SET_STATE", False)
        else "false",
        "canSerializeFMUstate": "false",
    })
    _unit_definitions(root, variables)
    categories = SubElement(root, "LogCategories")
    for name, text in _LOG_CATEGORIES.items():
        SubElement(categories, "Category", name=name, description=text)
    SubElement(root, "DefaultExperiment", {
        "startTime": "0.0",
        "stopTime": repr(float(slave_class.DEFAULT_STOP_TIME)),
        "stepSize": repr(float(slave_class.DEFAULT_STEP_SIZE)),
    })
    model_variables = SubElement(root, "ModelVariables")
    for value_reference, var in enumerate(variables):
        model_variables.append(_scalar_variable(var, value_reference))
    _model_structure(root, variables)
    _indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8") + b"\n"


def _indent(element: Element, level: int = 0) -> None:
    pad = "\n" + "  " * level
    if len(element):
        element.text = pad + "  "
        for child in element:
            _indent(child, level + 1)
        child.tail = pad
    if level:
        element.tail = pad


_LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusError": "Log messages with fmi2Error status.",
    "logStatusFatal": "Log messages with fmi2Fatal status.",
    "logAll": "Log all messages.",
}


# ---------------------------------------------------------------------------
# Source stamps (one interpreter per process: see module docstring)
# ---------------------------------------------------------------------------

def source_stamp(paths: Iterable[str]) -> str:
    """SHA-256 (first 16 hex digits) of the given files' bytes, in sorted path order.

    Parameters
    ----------
    paths : iterable of str
        Files; each contributes its base name and its bytes, in the order of their
        base names with this module's own file last (whatever folders they lie in:
        the checkout's, site-packages' or an FMU's resources/).
    """
    digest = hashlib.sha256()
    own = os.path.basename(__file__)
    for path in sorted(paths, key=lambda p: (os.path.basename(p) == own, os.path.basename(p))):
        digest.update(os.path.basename(path).encode())
        with open(path, "rb") as handle:
            digest.update(handle.read())
    return digest.hexdigest()[:16]


def _package_files(package_dir: str) -> list[str]:
    return [os.path.join(package_dir, name) for name in os.listdir(package_dir)
            if name.endswith(".py")]


def loaded_stamp() -> str:
    """Stamp of the ``components`` package, this module and its hot paths' source as
    loaded in this process."""
    import prosthesis_rig_components as components  # the bundled copy, or whichever was imported first

    here = os.path.abspath(__file__)
    files = _package_files(os.path.dirname(components.__file__)) + [
        here, os.path.join(os.path.dirname(here), HOT_SOURCE)]
    return source_stamp(files)


_STAMP_CACHE: dict[str, str] = {}


def _check_stamp(resources: str | None) -> str:
    """Refuse other sources or other compiled kernels; return a note to log, or ''."""
    if not resources:
        return ""
    stamp_path = os.path.join(resources, BUILD_STAMP_FILE)
    if not os.path.exists(stamp_path):
        return ""
    with open(stamp_path, encoding="utf-8") as handle:
        expected, _, kernels = handle.read().strip().partition(" ")
    if "loaded" not in _STAMP_CACHE:
        _STAMP_CACHE["loaded"] = loaded_stamp()
    actual = _STAMP_CACHE["loaded"]
    if actual != expected:
        import prosthesis_rig_components as components

        raise RuntimeError(
            f"this FMU was built with components/adapter sources {expected}, but sources "
            f"{actual} are already loaded in this process (components from "
            f"{os.path.dirname(components.__file__)}); rebuild the FMUs from one checkout "
            f"(cosim build) or run them in separate processes")
    from prosthesis_rig_components import kernel_loader

    error, note = kernel_loader.compatibility(kernels or "interpreted")
    if error:
        raise RuntimeError(error)
    return note


# ---------------------------------------------------------------------------
# The slave
# ---------------------------------------------------------------------------

def _pythonfmu():
    import pythonfmu
    from pythonfmu import enums

    return pythonfmu, enums


def _no_values(values: dict) -> tuple:
    return ()


#: The reader of no variables (compared by identity to skip empty checks).
_NO_VALUES = _no_values


def _tuple_getter(names: list[str]) -> Callable[[dict], tuple]:
    """A fast reader of several keys of a dict as a tuple (one name gives a 1-tuple).

    Used on an instance's ``__dict__``: a key lookup skips the class-hierarchy
    search of an attribute lookup (half the time).
    """
    if not names:
        return _NO_VALUES
    getter = operator.itemgetter(*names)
    return getter if len(names) > 1 else (lambda values: (getter(values),))


def _store_nothing(d: dict, values: Sequence) -> None:
    return None


def _dict_storer(names: Sequence[str]) -> Callable[[dict, Sequence], None]:
    """A fast writer of several keys of a dict: ``store(d, values)`` does
    ``d[names[i]] = values[i]`` for each ``i``, in order.

    The writer is one unpacking statement generated for the names (string
    constants in its code, so any name works): about a quarter of the time
    of ``d.update(zip(names, values))``, which pays for a zip and a pair per key.
    Used on an instance's ``__dict__``, like :func:`_tuple_getter`.
    """
    if not names:
        return _store_nothing
    targets = ", ".join(f"d[{name!r}]" for name in names)
    namespace: dict[str, Any] = {}
    exec(f"def store(d, values):\n    {targets}, = values\n", namespace)  # noqa: S102
    return namespace["store"]


#: Module namespaces kept alive on purpose (see ``RigSlave.__init_subclass__``).
_NAMESPACE_REFS: list[dict] = []

_TYPE_CAST: dict[str, Callable[[Any], Any]] = {
    "Real": float, "Integer": int, "Boolean": bool, "String": str,
}

#: The hot paths' source, and its compiled copy and manifest beside it (see hot_paths_module).
HOT_SOURCE = "prosthesis_rig_hot.py"
HOT_COMPILED = "prosthesis_rig_hot_compiled"
HOT_MANIFEST = "prosthesis_rig_hot_compiled.json"


def hot_paths_module(folder: str) -> tuple[Any, str, str]:
    """The module of the adapter's hot paths in `folder`: (module, note, identity).

    The compiled copy where the build made one from this very
    ``prosthesis_rig_hot.py`` for this Python (checked as the kernels are, by
    ``prosthesis_rig_components.kernel_loader.load_compiled``), else the source beside this
    module; `note` says why a compiled copy is there but not used.
    """
    from prosthesis_rig_components.kernel_loader import load_compiled

    module, note, identity = load_compiled(folder, HOT_SOURCE, HOT_COMPILED, HOT_MANIFEST, "",
                                           "adapter hot paths")
    if module is None:
        module = sys.modules.get(HOT_SOURCE[:-3])
        if module is None:
            import importlib.util

            spec = importlib.util.spec_from_file_location(HOT_SOURCE[:-3],
                                                          os.path.join(folder, HOT_SOURCE))
            module = importlib.util.module_from_spec(spec)
            sys.modules[HOT_SOURCE[:-3]] = module
            spec.loader.exec_module(module)
    return module, note, identity


HOT_PATHS, HOT_NOTE, HOT_IDENTITY = hot_paths_module(os.path.dirname(os.path.abspath(__file__)))
# What setting a variable implies, per value reference (bit flags, see prosthesis_rig_hot).
_SETS_INPUT = HOT_PATHS.SETS_INPUT
_SETS_TUNABLE = HOT_PATHS.SETS_TUNABLE
_SETS_FIXED = HOT_PATHS.SETS_FIXED
#: The flags of the direct path of this project's runtime, per value reference (the
#: ``DIRECT_*`` of ``fmus/runtime/rig_fmi2.c``; see ``RigSlave._direct_offer``).
_DIRECT_REAL, _DIRECT_BOOLEAN, _DIRECT_GET, _DIRECT_FEEDTHROUGH = 1, 2, 4, 8
_DIRECT_SET, _DIRECT_MARKS_INPUT = 16, 32
#: Readers cached per slave (one per distinct list of value references asked for).
_MAX_READERS = 64
#: A doStep may end this much past the stop time, relative to the run's length.
_STOP_TOLERANCE = 1e-9


def kept_by(paths: str, name: str, doc: str) -> property:
    """A slave attribute kept as the attribute `name` of its hot-path object `paths`
    (``"_hot"``: :class:`prosthesis_rig_hot.HotPaths`), where every call reads it typed."""
    def get(self):
        return getattr(getattr(self, paths), name)

    def set_(self, value):
        setattr(getattr(self, paths), name, value)
    return property(get, set_, doc=doc)


class RigSlave(_pythonfmu()[0].Fmi2Slave):
    """Base class of this project's FMUs: a variable table plus four hooks.

    See the module docstring for the contract of ``configure``, ``start``,
    ``step`` and ``feedthrough``.
    """

    MODEL_NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    VARIABLES: ClassVar[tuple[Var, ...]] = ()
    DEFAULT_STEP_SIZE: ClassVar[float] = 5e-4
    DEFAULT_STOP_TIME: ClassVar[float] = 1.0
    #: Declare and implement fmi2GetFMUstate/fmi2SetFMUstate (see the module docstring).
    CAN_GET_AND_SET_STATE: ClassVar[bool] = False

    # The bookkeeping every FMI call reads, kept typed by the hot paths.
    _mode = kept_by("_hot", "mode", "instantiated | initialization | stepping | failed | "
                    "terminated")
    _time = kept_by("_hot", "time", "The communication point reached, s")
    _end_limit = kept_by("_hot", "end_limit", "No doStep may end after this time, s")
    _dirty_init = kept_by("_hot", "dirty_init", "Something was set since start() ran in "
                          "initialization mode")
    _dirty_inputs = kept_by("_hot", "dirty_inputs", "An input was set since feedthrough() ran")
    _dirty_tunables = kept_by("_hot", "dirty_tunables", "A tunable parameter was set since "
                              "the last step")

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # pythonfmu 0.7.0 re-executes the FMU script in its module's namespace at
        # every fmi2Instantiate and then releases a reference to that namespace it
        # never took (findClass in PySlaveInstance.cpp): without one extra reference
        # per execution, a second instance in the same process frees the module and
        # crashes.  A class statement runs once per execution, so keep its namespace.
        # (The class is created through ABCMeta.__new__, and pythonfmu may execute
        # the file in a namespace of its own: keep the globals of the module-level
        # code that runs the class statement.)
        frame = sys._getframe(1)
        while frame is not None and frame.f_code.co_name != "<module>":
            frame = frame.f_back
        if frame is not None:
            _NAMESPACE_REFS.append(frame.f_globals)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = self.MODEL_NAME
        self.description = self.DESCRIPTION
        table = self.VARIABLES
        self._names = [v.name for v in table]
        self._readers: dict[tuple, Callable[[dict], tuple] | str] = {}   # see _new_reader
        self._read_all = _tuple_getter(self._names)
        self._set_flags = [_set_flags(v, table) for v in table]
        self._feedthrough_vrs = frozenset(
            i for i, v in enumerate(table) if v.causality == "output" and v.depends_on)
        self._output_vrs = frozenset(i for i, v in enumerate(table) if v.causality == "output")
        self._real_outputs = [v.name for v in table if v.causality == "output" and v.type == "Real"]
        self._real_inputs = [v.name for v in table if v.causality == "input" and v.type == "Real"]
        self._read_real_inputs = _tuple_getter(self._real_inputs)
        self._read_real_io = _tuple_getter(self._real_inputs + self._real_outputs)
        self._set_plans: dict[tuple, tuple[int, Callable, tuple]] = {}   # see _new_set_plan
        self._ranged = [v for v in table if v.causality == "parameter"
                        and (v.min is not None or v.max is not None)]
        for var in table:
            setattr(self, var.name, var.start)
        self._register_table()
        self._bind_hot_paths()   # before the bookkeeping below, which it keeps
        self._mode = "instantiated"
        self._time = 0.0
        self._start_time = 0.0
        self._stop_time = None           # fmi2SetupExperiment's stop time, if defined
        self._end_limit = math.inf
        self._dirty_init = True
        self._dirty_inputs = False
        self._dirty_tunables = False
        self.failure = ""                # why the FMU failed, once it has
        self._host_logger = _HostLogger.find(kwargs.get("logger"), self.instance_name)
        if self.resources:
            self._guard_native_exit()
        # At instantiation FMI has no other way to refuse than a failing call.
        notes = []
        self._guarded(lambda: notes.append(_check_stamp(self.resources)), "instantiation")
        for note in (notes[0], HOT_NOTE if self.resources else ""):
            if note and note not in _STAMP_CACHE:  # each note once per process
                _STAMP_CACHE[note] = "logged"
                self.log(note.replace("%", "%%"), _pythonfmu()[1].Fmi2Status.warning)

    def _guard_native_exit(self) -> None:
        """Make pythonfmu's native library release its state once at exit (see
        ``prosthesis_rig_native_exit``); a warning, once, where that cannot be done."""
        import prosthesis_rig_native_exit as native_exit

        answer = native_exit.guard(self.resources, self.MODEL_NAME)
        quiet = (native_exit.GUARDED, native_exit.NOT_NEEDED, native_exit.NOT_LOADED)
        if answer not in quiet and answer not in _STAMP_CACHE:
            _STAMP_CACHE[answer] = "logged"
            self.log(f"no exit guard for pythonfmu's native library ({answer}): a C host "
                     f"may crash at exit".replace("%", "%%"), _pythonfmu()[1].Fmi2Status.warning)

    # -- registration -------------------------------------------------------
    def _register_table(self) -> None:
        pythonfmu, enums = _pythonfmu()
        classes = {"Real": pythonfmu.Real, "Integer": pythonfmu.Integer,
                   "Boolean": pythonfmu.Boolean, "String": pythonfmu.String}
        for var in self.VARIABLES:
            variable = classes[var.type](
                var.name,
                causality=enums.Fmi2Causality[var.causality],
                variability=enums.Fmi2Variability[var.effective_variability],
                description=var.description,
                getter=(lambda name=var.name: getattr(self, name)),
                setter=(lambda value, name=var.name: setattr(self, name, value)),
            )
            self.register_variable(variable)

    # -- values -------------------------------------------------------------
    # A get reads the attributes through a reader made once per list of value
    # references (a host asks for the same few lists every step): one C-level
    # ``operator.itemgetter`` over the instance ``__dict__``, so a variable
    # costs a dict-key lookup and nothing is copied after the hooks run.
    # A set likewise looks up, per list of value references, its plan made once
    # (what setting them implies, and a writer of the names: see _new_set_plan).
    # pythonfmu passes each set_* the Python type of its FMI type, and hands a
    # Real to the host with PyFloat_AsDouble, so nothing is converted on the
    # way in or out of a Real.
    def _new_reader(self, vrs) -> Callable[[dict], tuple] | str:
        """The reader of `vrs` for the hot paths (``prosthesis_rig_hot.HotPaths._read``):
        a :func:`_tuple_getter` of their names, or the name itself for one variable
        (read there without a call)."""
        key = tuple(vrs)
        names = [self._names[vr] for vr in key]
        reader = names[0] if len(names) == 1 else _tuple_getter(names)
        if len(self._readers) < _MAX_READERS:
            self._readers[key] = reader
        return reader

    def _refresh(self, vrs) -> None:
        """Run the lazy hooks the variables `vrs` need: ``start()`` in initialization
        mode after a set, ``feedthrough()`` in stepping mode after an input was set.

        A failure is logged; the next doStep reports it (see module docstring).
        """
        mode = self._mode
        if mode == "stepping":
            self._hot.refresh_feedthrough(vrs)   # every step for an ideal drive: not via _guarded
        elif mode == "initialization" and self._dirty_init:
            if not self._output_vrs.isdisjoint(vrs):
                try:
                    self._guarded(self._prepare, "initialization")
                except _FmuFailure:
                    pass

    def _feedthrough_raised(self, error: Exception) -> None:
        """A failure of ``feedthrough()`` in a get: logged (a failure already reported
        is not again); the next doStep reports it."""
        if not isinstance(error, _FmuFailure):
            self._fail_quietly(f"feedthrough: {error}")

    def _fail_quietly(self, message: str) -> None:
        """``_fail`` for a call that cannot report failure itself (a get): logged only."""
        try:
            self._fail(message)
        except _FmuFailure:
            pass

    def _bind_hot_paths(self) -> None:
        """Make this slave's :class:`prosthesis_rig_hot.HotPaths` and hand its methods
        to pythonfmu as instance attributes (found before the class's methods), each
        unless a subclass overrides the method (which then calls the base's)."""
        read_io = self._read_real_io
        hot = HOT_PATHS.HotPaths(self, None if read_io is _NO_VALUES else read_io)
        self._hot = hot
        cls = type(self)
        bound = set()
        for name, method in (("get_real", hot.get_real), ("get_boolean", hot.get_real),
                             ("get_integer", hot.get_integer), ("get_string", hot.get_string),
                             ("set_real", hot.set), ("set_integer", hot.set),
                             ("set_boolean", hot.set), ("set_string", hot.set),
                             ("do_step", hot.do_step)):
            if getattr(cls, name) is getattr(RigSlave, name):
                setattr(self, name, method)
                bound.add(name)
        if bound >= {"get_real", "get_boolean", "set_real"}:   # what the direct path replaces
            self._fmi2_direct = self._direct_offer()

    def _direct_offer(self) -> tuple:
        """What this project's runtime may read and store itself in stepping mode
        (the direct path of ``fmus/runtime/rig_fmi2.c``): (the ``__dict__``, the
        variables' names by value reference, their ``_DIRECT_*`` flags, the hot paths).

        Every Real and Boolean is read there as the hot paths read it, an output
        that depends on an input only while no input was set since
        ``feedthrough()`` ran; a Real input whose set implies no more than that
        (``_SETS_INPUT`` or nothing) is stored there as the hot paths store it,
        when finite.  pythonfmu's binary ignores the offer.
        """
        kinds = bytearray(len(self.VARIABLES))
        for vr, var in enumerate(self.VARIABLES):
            kind = {"Real": _DIRECT_REAL, "Boolean": _DIRECT_BOOLEAN}.get(var.type, 0)
            if not kind:
                continue
            kind |= _DIRECT_GET
            if vr in self._feedthrough_vrs:
                kind |= _DIRECT_FEEDTHROUGH
            flags = self._set_flags[vr]
            if var.type == "Real" and var.causality == "input" and flags in (0, _SETS_INPUT):
                kind |= _DIRECT_SET | (_DIRECT_MARKS_INPUT if flags else 0)
            kinds[vr] = kind
        return (self.__dict__, tuple(self._names), bytes(kinds), self._hot)

    # The class's own get, set and doStep methods call the hot paths too (the
    # instance attributes above skip this level).  The hooks store Booleans as
    # bool, and pythonfmu reads each value with PyObject_IsTrue: a Boolean is
    # read like a Real, with no cast.
    def get_real(self, vrs):
        return self._hot.get_real(vrs)

    def get_integer(self, vrs):
        return self._hot.get_integer(vrs)

    def get_boolean(self, vrs):
        return self._hot.get_real(vrs)

    def get_string(self, vrs):
        return self._hot.get_string(vrs)

    def _new_set_plan(self, key: tuple) -> tuple[int, Callable[[dict, Sequence], None], tuple]:
        """What setting the value references `key` implies, and how: (``_SETS_*``
        flags, a :func:`_dict_storer` of their names, the names)."""
        flags = 0
        for vr in key:
            flags |= self._set_flags[vr]
        names = tuple(self._names[vr] for vr in key)
        plan = (flags, _dict_storer(names), names)
        if len(self._set_plans) < _MAX_READERS:
            self._set_plans[key] = plan
        return plan

    def _set(self, vrs, values) -> None:
        self._hot.set(vrs, values)

    set_real = _set
    set_integer = _set
    set_boolean = _set
    set_string = _set

    def _refuse_fixed(self, vrs) -> None:
        """FMI 2.0: a fixed parameter cannot change after exitInitializationMode."""
        fixed = [self._names[vr] for vr in vrs if self._set_flags[vr] & _SETS_FIXED]
        try:
            self._fail(f"fmi2Set refused in state {self._mode!r}: fixed parameter"
                       f"{'s' if len(fixed) > 1 else ''} {', '.join(fixed)} can only be set "
                       f"before exitInitializationMode; the value is unchanged")
        except _FmuFailure:
            pass  # logged with status error; the next doStep returns discard

    def parameters_as(self, cls: type):
        """Build dataclass ``cls`` from the attributes named like its fields."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(cls)
                  if hasattr(self, f.name)}
        return cls(**values)

    # -- hooks (overridden by the FMUs) -----------------------------------------
    def configure(self) -> None:
        """Read and validate parameters; build the component."""

    def start(self) -> None:
        """Set the initial state and all outputs."""

    def step(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def feedthrough(self) -> None:
        """Recompute direct-feedthrough outputs from the current inputs."""

    def get_state(self) -> Any:
        """A copy of the internal state kept outside the variables (FMU state)."""
        return None

    def set_state(self, state: Any) -> None:
        """Restore what :meth:`get_state` returned."""

    # -- FMU state (pythonfmu calls these for fmi2GetFMUstate/fmi2SetFMUstate) ---
    def _get_fmu_state(self):
        try:
            self._check_state_support("fmi2GetFMUstate")
            state = {}

            def save():
                state["model"] = self.get_state()
            self._guarded(save, "fmi2GetFMUstate")
            state["variables"] = self._read_all(self.__dict__)
            state["base"] = (self._mode, self._time, self._start_time, self._dirty_init,
                             self._dirty_inputs, self._dirty_tunables, self.failure)
            return state
        except _FmuFailure:
            return None  # logged; the next doStep reports it

    def _set_fmu_state(self, state) -> None:
        try:
            self._check_state_support("fmi2SetFMUstate")
            if not (isinstance(state, dict) and {"model", "variables", "base"} <= set(state)):
                self._fail(f"fmi2SetFMUstate: not a state of this FMU ({type(state).__name__})")
            self.__dict__.update(zip(self._names, state["variables"]))
            self._hot.inputs_suspect = True   # the next step checks the inputs again
            (self._mode, self._time, self._start_time, self._dirty_init,
             self._dirty_inputs, self._dirty_tunables, self.failure) = state["base"]
            self._guarded(lambda: self.set_state(state["model"]), "fmi2SetFMUstate")
        except _FmuFailure:
            pass  # logged; the next doStep reports it

    def _check_state_support(self, function: str) -> None:
        if not self.CAN_GET_AND_SET_STATE:
            self._fail(f"{function}: this FMU does not support FMU states "
                       f"(canGetAndSetFMUstate is false)")

    # -- FMI life cycle -----------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start_time = float(start_time)
        self._time = float(start_time)
        self._stop_time = None if stop_time is None else float(stop_time)
        self._end_limit = math.inf if stop_time is None else self._stop_time + (
            _STOP_TOLERANCE * max(1.0, abs(self._stop_time - self._start_time)))

    def enter_initialization_mode(self):
        self._mode = "initialization"
        self._dirty_init = True

    def exit_initialization_mode(self):
        if self._mode == "failed":
            return
        try:
            self._check_inputs_finite(self._start_time, "initialization: ")
            self._guarded(self._prepare, "initialization")
        except _FmuFailure:
            return  # logged with status error; the first doStep returns discard
        self._mode = "stepping"
        self._dirty_inputs = False

    def _prepare(self) -> None:
        self._configure_in_range()
        self.start()
        self._dirty_init = False


    def do_step(self, current_time, step_size):
        """Advance one communication step; False (fmi2Discard, terminated) on failure.

        ``step()``, then one finiteness check of every Real input and output (one
        sum): see ``prosthesis_rig_hot.HotPaths.do_step``.  The inputs are
        checked after the step, together with the outputs: a non-finite input
        fails the step naming that input, whatever the model made of it, and so
        does a model error the step raised when an input is non-finite.
        """
        return self._hot.do_step(current_time, step_size)

    def _step_preconditions(self, current_time, step_size) -> bool:
        """The checks of a doStep off the common path, with their messages; False if one fails.

        The communication point must continue where the last step ended (within
        1e-12 s, a master's t0 + k h against our sum of steps, or else as judged
        by isclose), the step must be positive and must not end past the stop
        time; a tunable parameter changed since the last step reconfigures first.
        """
        try:
            if current_time != self._time and not (
                    -1e-12 <= current_time - self._time <= 1e-12) and not math.isclose(
                    current_time, self._time, rel_tol=1e-12, abs_tol=1e-12):
                self._fail(f"expected currentCommunicationPoint = {self._time!r} but was "
                           f"{current_time!r}")
            if not step_size > 0.0:
                self._fail(f"communicationStepSize must be positive but is {step_size!r}")
            if current_time + step_size > self._end_limit:
                self._fail(f"doStep from t = {current_time!r} s by {step_size!r} s ends past "
                           f"the stop time {self._stop_time!r} s given to setupExperiment")
            if self._dirty_tunables:
                self._dirty_tunables = False
                self._guarded(self._configure_in_range,
                              f"t = {current_time!r} s (tunable parameter change)")
        except _FmuFailure:
            return False
        return True

    def _step_raised(self, current_time, step_size, error: BaseException) -> bool:
        """A step whose ``step()`` raised `error`: failed (the reason logged unless it was)."""
        if isinstance(error, _FmuFailure):
            return False   # logged already
        return self._reject_step(current_time, current_time + step_size,
                                 f"t = {current_time!r} s: {error}")

    def _reject_step(self, current_time: float, end_time: float, message: str | None) -> bool:
        """Fail the step naming a non-finite input, else the model error `message`,
        else a non-finite output at `end_time`."""
        try:
            self._check_inputs_finite(current_time)
            if message is not None:
                self._fail(message)
            self._check_outputs_finite(end_time)
        except _FmuFailure:
            return False
        return True

    def _refuse_step(self) -> bool:
        """doStep outside stepping mode: report it (failing the FMU unless it failed already)."""
        if self._mode == "failed":
            self.report(f"{self.MODEL_NAME} instance {self.instance_name!r} failed earlier: "
                        f"{self.failure}", _pythonfmu()[1].Fmi2Status.error)
            return False
        try:
            self._fail(f"doStep called in state {self._mode!r}; expected after "
                       f"exitInitializationMode")
        except _FmuFailure:
            pass
        return False

    def terminate(self):
        self._mode = "terminated"

    # -- guards ---------------------------------------------------------------
    def _configure_in_range(self) -> None:
        """``configure()`` after checking every parameter against its declared min and max."""
        for var in self._ranged:
            value = getattr(self, var.name)
            low = -math.inf if var.min is None else var.min
            high = math.inf if var.max is None else var.max
            if value == value and not low <= value <= high:  # NaN: configure names it
                unit = f" {var.unit}" if var.unit else ""
                raise ValueError(f"parameter {var.name} = {value!r} is outside its declared "
                                 f"range [{low!r}, {high!r}]{unit}")
        self.configure()

    def _check_inputs_finite(self, t: float, where: str = "") -> None:
        # A sum of floats is finite only if every term is (NaN and inf propagate);
        # the per-variable search runs only when it is not.
        if self._real_inputs and not math.isfinite(sum(self._read_real_inputs(self.__dict__))):
            self._fail_first_non_finite(self._real_inputs, f"{where}at t = {t!r} s: input")

    def _check_outputs_finite(self, t: float) -> None:
        self._fail_first_non_finite(self._real_outputs, f"at t = {t!r} s: output")

    def _fail_first_non_finite(self, names: list[str], what: str) -> None:
        for name in names:
            value = getattr(self, name)
            if not math.isfinite(value):
                self._fail(f"{what} {name} is {value!r}")

    def _guarded(self, action: Callable[[], None], where: str) -> None:
        try:
            action()
            return
        except _FmuFailure:
            raise
        except Exception as exc:  # report any model error through the FMU logger
            message = f"{where}: {exc}"
        # Raised outside the handler on purpose: pythonfmu 0.7.0 mishandles the
        # reference counts of chained exceptions (a later instantiation segfaults).
        self._fail(message)

    def _fail(self, message: str) -> None:
        _, enums = _pythonfmu()
        self._mode = "failed"
        text = f"{self.MODEL_NAME} instance {self.instance_name!r}: {message}"
        self.report(text, enums.Fmi2Status.error)
        self.failure = text
        raise _FmuFailure(text)

    # -- messages -------------------------------------------------------------
    def warn(self, text: str) -> None:
        """Send `text` to the host's logger as an fmi2Warning (see :meth:`report`)."""
        self.report(f"{self.MODEL_NAME} instance {self.instance_name!r}: {text}",
                    _pythonfmu()[1].Fmi2Status.warning)

    def report(self, text: str, status) -> None:
        """Send `text` to the host's logger with `status` (an ``Fmi2Status``).

        FMI 2.0 (section 2.1.3) expects the logger to have shown the message
        of every fmi2Warning, fmi2Error and fmi2Fatal, while ``loggingOn``
        (fmi2Instantiate, fmi2SetDebugLogging) switches only debug logging,
        and a message explaining fmi2Discard or plain information only in
        debug mode.  pythonfmu 0.7.0 drops every message while logging is
        off, so warnings, errors and fatal errors then go to the host's
        logger directly (see :class:`_HostLogger`); everything else follows
        pythonfmu's queue, which delivers it after the FMI call returns.
        """
        host = self._host_logger
        if int(status) in (1, 3, 4) and host is not None and not host.logging_on():
            host.send(int(status), f"logStatus{status.name.capitalize()}", text)
            return
        # pythonfmu passes log messages to the host as printf formats: escape '%'.
        self.log(text.replace("%", "%%"), status)


def _set_flags(var: Var, table: Sequence[Var]) -> int:
    """The ``_SETS_*`` flags of setting `var` (see ``RigSlave._set``)."""
    if var.causality == "input":
        has_feedthrough = any(v.causality == "output" and v.depends_on for v in table)
        return _SETS_INPUT if has_feedthrough else 0
    if var.causality == "parameter":
        return _SETS_TUNABLE if var.effective_variability == "tunable" else _SETS_FIXED
    return 0


class _HostLogger:
    """The host's fmi2CallbackLogger, reached past pythonfmu 0.7.0's logging switch.

    pythonfmu passes each slave the address of its C++ logger object
    (``logger=`` keyword).  In pythonfmu 0.7.0 on 64-bit Linux (libstdc++)
    that object holds, after its vtable pointer, the debug-logging flag
    (offset 8), the instance name as a ``std::string`` (16), the categories
    (48) and the host's ``fmi2CallbackFunctions*`` (72).  The layout is
    checked against the instance name before it is used; for any other
    version or platform, or when the check fails, there is no host logger
    and messages follow pythonfmu's queue only.
    """

    _VERSION = "0.7.0"
    _FLAG, _NAME, _FUNCTIONS = 8, 16, 72

    def __init__(self, address: int, name: bytes):
        import ctypes

        self._ctypes = ctypes
        self._address = address
        self._name = name
        self._logger_type = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p,
                                             ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)

    @classmethod
    def find(cls, address: Any, instance_name: str) -> "_HostLogger | None":
        """The host logger behind `address`, or None unless the layout checks out."""
        import ctypes

        if not (sys.platform.startswith("linux") and ctypes.sizeof(ctypes.c_void_p) == 8
                and isinstance(address, int) and address > 0
                and _pythonfmu()[0].__version__ == cls._VERSION):
            return None
        name = instance_name.encode("utf-8")
        word = (lambda offset: ctypes.c_size_t.from_address(address + offset).value)
        data, size = word(cls._NAME), word(cls._NAME + 8)
        if size != len(name) or ctypes.c_ubyte.from_address(address + cls._FLAG).value > 1:
            return None
        if size < 16:  # libstdc++ keeps a short string in the object itself
            if data != address + cls._NAME + 16:
                return None
        elif not data or word(cls._NAME + 16) < size or ctypes.string_at(data, size) != name:
            return None
        functions = word(cls._FUNCTIONS)
        if not functions or not ctypes.c_size_t.from_address(functions).value:
            return None
        return cls(address, name)

    def logging_on(self) -> bool:
        """The instance's debug-logging flag (loggingOn / fmi2SetDebugLogging)."""
        return bool(self._ctypes.c_ubyte.from_address(self._address + self._FLAG).value)

    def send(self, status: int, category: str, text: str) -> None:
        """Call the host's logger now, as pythonfmu would with logging on."""
        ctypes = self._ctypes
        functions = ctypes.c_size_t.from_address(self._address + self._FUNCTIONS).value
        logger = ctypes.c_size_t.from_address(functions).value
        environment = ctypes.c_size_t.from_address(functions + 32).value
        # the message is a printf format for the host: escape '%'
        self._logger_type(logger)(environment, self._name, status, category.encode(),
                                  text.replace("%", "%%").encode("utf-8"))


class _FmuFailure(RuntimeError):
    """Raised (and turned into fmi2Error by pythonfmu) after the reason was logged."""
