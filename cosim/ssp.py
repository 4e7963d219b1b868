"""Read SSP 1.0 system descriptions (SSD, SSV, SSM) into plain data classes.

The reader validates each file against the SSP 1.0 XML schemas shipped with
fmpy (``fmpy/ssp/schema``) and then checks what the schemas cannot (unique
names, connections naming declared connectors, one source per input, units
defined, ...).  Problems are collected, not raised one by one: the public
``validate_*`` functions return a list of problem strings, and ``read_*``
raise :class:`~cosim.errors.SspError` with all of them.

Hierarchy (SSP 1.0, 5.3): systems may contain systems to any depth.  The
reader flattens them: a component is named by its dotted path
(``Sub.Inner.pump``), and a connection running through system connectors
(inputs, outputs, in either direction through any number of levels) becomes
one component-to-component :class:`Connection` whose ``via`` keeps the
pieces, so that units and transformations of each piece still apply.  The
ParameterBindings of every system are kept with their level (the root is 0):
their names are hierarchical relative to their system (``Inner.g2.k``,
``kin`` for a system connector), resolved by :mod:`prosthesis_rig_cosim.plan`.  Only the
root's DefaultExperiment and stepping annotation are read.

Tolerated and ignored content:

* ``version="2.0"`` (or any 2.x): accepted with one :class:`CosimWarning`
  per file (inline parameter sets included); schema violations of such a
  file are reported as warnings, since the SSP 1.0 schemas do not describe
  2.0 files, and content the reader cannot interpret is a clean problem.
* Elements the master does not use (geometry, unknown annotations, ...)
  give one warning per element kind and file.

Connections (SSP 1.0, 5.3.4): start and end do not give the direction; the
connectors' kinds do.  Values flow from an output or calculatedParameter to
an input or parameter; a system's own input and parameter connectors pass
values inward, its outputs outward.  A connection whose two ends both give
(or both take) values is a problem naming both; ``kind="inout"`` is refused
everywhere but on signal dictionary references.

Signal dictionaries (SSP 1.0, 5.3.7): ``ssd:SignalDictionaries`` of a system,
inline (``ssb:SignalDictionary``) or from an ``.ssb`` file, and
``ssd:SignalDictionaryReference`` elements in that system or systems below
it (the dictionary is looked up from the reference's system upwards).  Each
dictionary entry is one signal: the connection into it from any reference
is its one source, every connection out of it from any reference a target;
the entry's unit converts like a system connector's.

Archives: :func:`extract_ssp` unpacks an ``.ssp`` into a plain folder,
refusing absolute member names, ``..`` escapes (Zip Slip), members landing
outside the folder and archives larger than :data:`MAX_UNCOMPRESSED_SIZE`
uncompressed (zip bombs).  :func:`resolve_source` maps a component's
``source`` URI into that folder with the same rules; for a loose SSD on the
user's disk (``contained=False``) relative sources resolve normally, ``..``
included.  Absolute paths and URI schemes stay refused everywhere.

Step size annotation: the SSD's ``DefaultExperiment`` has no step size in SSP
1.0, so the reader takes it from our own annotation

* ``<ssc:Annotation type="org.cosim.experiment">
  <rig:Experiment stepSize="5e-4"/></ssc:Annotation>``,

else from the first annotation of the tools SSPs come from, in the
DefaultExperiment or on the root system:

* OSP's (libcosim) ``<osp:FixedStepAlgorithm baseStepSize="..."/>``
  (type ``com.opensimulationplatform``),
* Vico's ``<vico:FixedStepAlgorithm baseStepSize="..."/>``
  (type ``com.github.ntnu-ihb.vico``),
* OMSimulator's ``<oms:FixedStepMaster stepSize="..."/>``
  (type ``org.openmodelica``).

:attr:`DefaultExperiment.step_source` says which.

Stepping order annotation (read by :mod:`prosthesis_rig_cosim.plan`) on the system:
``<ssc:Annotation type="org.cosim.stepping">
<rig:Stepping order="hip_drive thigh_drive plant controller"/>
</ssc:Annotation>``.
"""

from __future__ import annotations

import io
import math
import os
import posixpath
import re
import urllib.parse
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from .errors import CosimWarning, SspError

__all__ = [
    "NS",
    "EXPERIMENT_ANNOTATION",
    "STEPPING_ANNOTATION",
    "MAX_UNCOMPRESSED_SIZE",
    "Unit",
    "Connector",
    "Transformation",
    "Connection",
    "Parameter",
    "MappingEntry",
    "ParameterBinding",
    "Component",
    "DefaultExperiment",
    "SystemStructure",
    "read_ssd",
    "validate_ssd",
    "read_ssv",
    "read_ssm",
    "extract_ssp",
    "extract_member",
    "ExtractionBudget",
    "resolve_source",
]

#: XML namespaces of SSP 1.0.
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}

#: Annotation type of our experiment settings (``stepSize``).
EXPERIMENT_ANNOTATION = "org.cosim.experiment"
#: Annotation type of the stepping order inside feedback loops.
STEPPING_ANNOTATION = "org.cosim.stepping"
#: Annotation type (SSD root) of the stepping algorithm that reproduces a system's timing
#: (its element's attributes ``algorithm`` and ``reason``): the master's default for the
#: system, printed by ``cosim info``.
FINDINGS_ANNOTATION = "org.cosim.findings"
#: Annotation type -> (element name or None for any, step size attribute,
#: whose annotation it is), in the DefaultExperiment or on the root system;
#: our own wins, else the first found (see the module docstring).
_STEP_ATTRIBUTES = {
    EXPERIMENT_ANNOTATION: (None, "stepSize", "this master's"),
    "com.opensimulationplatform": ("FixedStepAlgorithm", "baseStepSize",
                                   "OSP (libcosim)"),
    "com.github.ntnu-ihb.vico": ("FixedStepAlgorithm", "baseStepSize", "Vico"),
    "org.openmodelica": ("FixedStepMaster", "stepSize", "OMSimulator"),
}

#: Largest total uncompressed size of an archive that is extracted (bytes).
MAX_UNCOMPRESSED_SIZE = 2 * 1024**3

_SCHEMA_DIR = None
_SCHEMAS = {}
#: A Windows drive path (``C:\\x``, ``C:/x``).
_DRIVE = re.compile(r"[A-Za-z]:([\\/]|$)")
#: The encoding named in an XML declaration.
_ENCODING = re.compile(rb"\s*<\?xml[^>]*?encoding\s*=\s*[\"']([A-Za-z0-9._-]+)")
_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
_KINDS = ("input", "output", "parameter", "calculatedParameter", "inout")
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FMU_TYPE = "application/x-fmu-sharedlibrary"
_TRANSFORMATIONS = ("LinearTransformation", "BooleanMappingTransformation",
                    "IntegerMappingTransformation",
                    "EnumerationMappingTransformation")


@dataclass
class Unit:
    """An SSP unit: SI exponents plus ``factor`` and ``offset``.

    A value ``v`` in this unit is ``factor * v + offset`` in SI.
    """

    name: str
    exponents: dict = field(default_factory=dict)
    factor: float = 1.0
    offset: float = 0.0


@dataclass
class Connector:
    """A connector of a component or system."""

    name: str
    kind: str
    type: str | None = None
    unit: str | None = None
    line: int | None = None


@dataclass
class Transformation:
    """A connection or mapping transformation.

    ``kind`` is ``"linear"`` (``target = factor * source + offset``),
    ``"boolean"``, ``"integer"`` or ``"enumeration"`` (``mapping`` from source
    value to target value; unmapped values pass unchanged).
    """

    kind: str
    factor: float = 1.0
    offset: float = 0.0
    mapping: dict = field(default_factory=dict)


@dataclass
class Hop:
    """One piece of a connection that runs through a system connector.

    The piece ends at system connector or signal dictionary entry
    ``connector`` (dotted name; on a parameter's way the last piece ends at
    the component connector), whose unit is ``unit`` (None: not declared,
    the value passes in the unit it has); ``transformation`` and
    ``suppress_unit_conversion`` are those of the piece.
    """

    connector: str
    unit: str | None = None
    transformation: Transformation | None = None
    suppress_unit_conversion: bool = False


@dataclass
class Connection:
    """A connection ``start_element.start_connector -> end_element.end_connector``.

    In a :class:`SystemStructure` both ends are components (dotted names in
    nested systems); ``via`` lists the pieces before the last one when the
    connection runs through system connectors, and ``transformation`` and
    ``suppress_unit_conversion`` belong to the last piece.  While parsing a
    system, an empty ``start_element``/``end_element`` means a connector of
    that system.
    """

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    transformation: Transformation | None = None
    suppress_unit_conversion: bool = False
    line: int | None = None
    via: list = field(default_factory=list)

    @property
    def label(self):
        """``a.y -> b.u`` (``a.y -> Sub.in -> Sub.b.u`` through systems)."""
        s = f"{self.start_element}.{self.start_connector}".lstrip(".")
        e = f"{self.end_element}.{self.end_connector}".lstrip(".")
        return " -> ".join([s] + [h.connector for h in self.via] + [e])


@dataclass
class Parameter:
    """A parameter value of an SSV parameter set.

    ``value`` is a Python ``float``, ``int``, ``bool`` or ``str`` (Enumeration:
    the item name); ``type`` is the SSV element name.
    """

    name: str
    type: str
    value: object
    unit: str | None = None
    origin: str = ""


@dataclass
class MappingEntry:
    """An SSM mapping entry ``source -> target``."""

    source: str
    target: str
    transformation: Transformation | None = None
    suppress_unit_conversion: bool = False


@dataclass
class ParameterBinding:
    """A ParameterBinding of a component or system, with its values resolved.

    ``owner`` is the dotted name of the component or system ("" for the root
    system).  ``level`` is its depth: 0 for the root system, 1 for its
    elements, 2 for theirs, ...: a binding with a smaller level wins over one
    with a larger level; within a level, later bindings win (SSP 1.0, 5.3.6).
    ``order`` is the position inside its element and ``sequence`` the
    position among all bindings of the SSD.
    """

    owner: str
    level: int
    order: int
    parameters: list = field(default_factory=list)
    prefix: str = ""
    mapping: list | None = None
    source: str | None = None
    units: dict = field(default_factory=dict)
    sequence: int = 0


@dataclass
class Component:
    """A component of the system: an FMU instance."""

    name: str
    source: str
    type: str = _FMU_TYPE
    implementation: str = "any"
    connectors: list = field(default_factory=list)
    bindings: list = field(default_factory=list)
    line: int | None = None

    def connector(self, name):
        """The connector called `name`, or None."""
        for c in self.connectors:
            if c.name == name:
                return c
        return None


@dataclass
class DefaultExperiment:
    """Experiment settings of the SSD; None means not given."""

    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None
    step_source: str | None = None


@dataclass
class SystemNode:
    """A system of the hierarchy, for display: ``path`` is its dotted name
    ("" for the root), ``components`` its own :class:`Component` objects and
    ``systems`` its subsystems."""

    name: str
    path: str = ""
    connectors: list = field(default_factory=list)
    components: list = field(default_factory=list)
    systems: list = field(default_factory=list)
    line: int | None = None


@dataclass
class SystemStructure:
    """An SSP system, flattened: components, connections, bindings, units.

    Components of nested systems are named by their dotted path
    (``Sub.Inner.pump``) and connections through system connectors are
    traced to the component outputs feeding them (see :class:`Connection`).
    ``bindings`` are the ParameterBindings of every system (root and nested;
    ``owner`` says which), ``connectors`` the root system's connectors,
    ``system_connectors`` every system's by dotted name, and
    ``connector_targets`` for each system connector the component connectors
    it feeds: ``[(component, connector, [Hop])]``, one :class:`Hop` per piece
    of the way.  ``tree`` is
    the hierarchy as parsed.
    """

    name: str
    version: str
    filename: Path
    system_name: str
    components: list = field(default_factory=list)
    connections: list = field(default_factory=list)
    connectors: list = field(default_factory=list)
    bindings: list = field(default_factory=list)
    units: dict = field(default_factory=dict)
    default_experiment: DefaultExperiment = field(
        default_factory=DefaultExperiment)
    stepping_order: list | None = None
    timing: tuple | None = None
    system_connectors: dict = field(default_factory=dict)
    connector_targets: dict = field(default_factory=dict)
    tree: SystemNode | None = None
    _by_name: dict = field(default_factory=dict, repr=False, compare=False)

    def component(self, name):
        """The component called `name` (the first, if two share it), or None."""
        found = self._by_name.get(name)
        if found is None or found.name != name:
            self._by_name.clear()
            for c in self.components:
                self._by_name.setdefault(c.name, c)
            found = self._by_name.get(name)
        return found


# -- public functions --------------------------------------------------------

def read_ssd(filename, *, contained=True):
    """Read and validate an SSD file.

    Parameters
    ----------
    filename : str or Path
        The ``.ssd`` file; ``.ssv``/``.ssm`` sources are resolved against its
        folder.
    contained : bool, optional
        Refuse sources outside the SSD's folder (default: an SSD extracted
        from an archive); False for a loose SSD on the user's disk, whose
        relative sources may use ``..``.

    Returns
    -------
    SystemStructure

    Raises
    ------
    SspError
        With every problem found.
    """
    ssd, problems = _parse_ssd(Path(filename), contained)
    if problems:
        raise SspError(problems)
    return ssd


def validate_ssd(filename):
    """Validate an SSD file and the files it references.

    Returns
    -------
    list of str
        The problems found; empty if the file is valid.
    """
    return _parse_ssd(Path(filename))[1]


def read_ssv(filename, *, validate=True):
    """Read an ``.ssv`` parameter set.

    Returns
    -------
    (list of Parameter, dict of Unit)

    Raises
    ------
    SspError
        If the file is missing, malformed or not schema-valid.
    """
    problems = []
    root = _load_xml(Path(filename), "SystemStructureParameterValues.xsd",
                     problems, validate)
    if root is None:
        raise SspError(problems)
    params, units = _parse_parameter_set(root, str(filename), problems)
    if problems:
        raise SspError(problems)
    return params, units


def ssv_bytes(name: str, values: dict) -> bytes:
    """An SSP 1.0 ``.ssv`` parameter set: ``values`` is ``{parameter name: (value, description)}``.

    The element follows the value's Python type: ``bool`` Boolean, ``int``
    Integer, ``str`` String, anything else Real (written with ``repr``, an
    exact round trip); parameters in sorted order.
    """
    from xml.etree import ElementTree as ET
    ssv = NS["ssv"]
    ET.register_namespace("ssv", ssv)
    root = ET.Element(f"{{{ssv}}}ParameterSet", {"version": "1.0", "name": name})
    params = ET.SubElement(root, f"{{{ssv}}}Parameters")
    for key in sorted(values):
        value, description = values[key]
        param = ET.SubElement(params, f"{{{ssv}}}Parameter", {"name": key, "description": description})
        if isinstance(value, bool):
            ET.SubElement(param, f"{{{ssv}}}Boolean", {"value": "true" if value else "false"})
        elif isinstance(value, int):
            ET.SubElement(param, f"{{{ssv}}}Integer", {"value": str(value)})
        elif isinstance(value, str):
            ET.SubElement(param, f"{{{ssv}}}String", {"value": value})
        else:
            ET.SubElement(param, f"{{{ssv}}}Real", {"value": repr(float(value))})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root) + b"\n"


def read_ssm(filename, *, validate=True):
    """Read an ``.ssm`` parameter mapping.

    Returns
    -------
    list of MappingEntry
    """
    problems = []
    root = _load_xml(Path(filename), "SystemStructureParameterMapping.xsd",
                     problems, validate)
    if root is None:
        raise SspError(problems)
    entries = _parse_mapping(root, str(filename), problems)
    if problems:
        raise SspError(problems)
    return entries


@dataclass
class ExtractionBudget:
    """The uncompressed bytes several extractions may still write together.

    One budget shared by every :func:`extract_ssp` of a run caps the sum, so
    that a small archive cannot unpack gigabytes through many FMUs.
    """

    limit: int = MAX_UNCOMPRESSED_SIZE
    used: int = 0

    def take(self, archive, size):
        """Reserve `size` bytes for `archive`; SspError if over the limit."""
        if self.used + size > self.limit:
            raise SspError([f"{archive}: uncompressed size {size} bytes would "
                            f"bring what this run extracts to "
                            f"{self.used + size} bytes, over the limit of "
                            f"{self.limit} bytes"])
        self.used += size


def extract_ssp(archive, dest, *, max_size=MAX_UNCOMPRESSED_SIZE, budget=None, defer=None):
    """Extract an ``.ssp`` (or ``.fmu``) archive safely into `dest`.

    Parameters
    ----------
    archive : str or Path
        The zip archive.
    dest : str or Path
        An existing, empty folder.
    max_size : int, optional
        Cap on the total uncompressed size in bytes.
    budget : ExtractionBudget, optional
        Shared with other extractions (their sum is capped too).
    defer : callable, optional
        ``defer(member name)`` true: the member is checked and counted like
        every other but not written; :func:`extract_member` writes it later,
        when it is needed.

    Returns
    -------
    Path
        `dest`, resolved.

    Raises
    ------
    SspError
        On absolute or escaping member names, a member outside `dest`, an
        archive that is too large, encrypted or not a zip file.
    """
    archive, dest = Path(archive), Path(dest).resolve()
    with _open_archive(archive) as zf:
        infos = zf.infolist()
        problems = _check_members(archive, infos, dest, max_size)
        if problems:
            raise SspError(problems)
        if budget is not None:
            budget.take(archive, sum(i.file_size for i in infos))
        for info in infos:
            if defer is None or not defer(info.filename):
                _extract_one(archive, zf, info, dest)
    return dest


def extract_member(archive, dest, name):
    """Write the member `name` of `archive` into `dest`, as :func:`extract_ssp`
    would have (which has checked it, and the folder, already)."""
    archive = Path(archive)
    with _open_archive(archive) as zf:
        _extract_one(archive, zf, zf.getinfo(name), Path(dest).resolve())


def _open_archive(archive):
    try:
        return zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as e:
        raise SspError([f"{archive}: not a readable zip archive "
                        f"({_os_reason(e)})"]) from None


def _extract_one(archive, zf, info, dest):
    try:
        zf.extract(info, dest)
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:
        raise SspError([f"{Path(archive).name}: member {info.filename!r} is "
                        f"corrupt ({e})"]) from None
    except OSError as e:
        raise SspError([f"{archive}: cannot extract member "
                        f"{info.filename!r} ({_os_reason(e)})"]) from None


def _os_reason(error):
    """An OSError's reason without errno and file name; other errors as they are."""
    if isinstance(error, OSError) and error.strerror:
        return error.strerror[:1].lower() + error.strerror[1:]
    return str(error)


def resolve_source(base_dir, source, *, what="source", contained=True):
    """Resolve a relative URI `source` against `base_dir`.

    Refuses absolute URIs and paths and URI schemes other than ``file``
    (which is absolute).  With `contained` (the default, for archives) also
    ``..`` escapes and symlinks leading out of `base_dir`.

    Returns
    -------
    Path

    Raises
    ------
    SspError
    """
    base = Path(base_dir).resolve()
    parsed = urllib.parse.urlparse(source)
    drive = len(parsed.scheme) == 1          # C:\\x.fmu
    if parsed.scheme and parsed.scheme != "file" and not drive:
        raise SspError([f"{what} {source!r} uses the URI scheme "
                        f"{parsed.scheme!r}; only relative sources (and no "
                        "scheme) are supported"])
    if parsed.scheme or parsed.netloc or source.startswith(("/", "\\")):
        raise SspError([f"{what} {source!r} is absolute; only sources "
                        "relative to the SSD are allowed"])
    rel = urllib.parse.unquote(parsed.path)
    if os.path.isabs(rel) or "\\" in rel:
        raise SspError([f"{what} {source!r} is not a relative URI"])
    path = (base / rel).resolve()
    if contained and path != base and base not in path.parents:
        raise SspError([f"{what} {source!r} points outside the system "
                        f"folder {base}"])
    return path


# -- XML loading and schemas -------------------------------------------------

def _schema(name):
    if name not in _SCHEMAS:
        import fmpy.ssp
        d = Path(fmpy.ssp.__file__).parent / "schema"
        _SCHEMAS[name] = etree.XMLSchema(etree.parse(str(d / name)))
    return _SCHEMAS[name]


def _load_xml(path, schema_name, problems, validate=True, warn=None):
    """Parse `path`, validate it; None if it cannot be parsed."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        problems.append(f"{path}: file not found")
        return None
    except OSError as e:
        problems.append(f"{path}: cannot read the file ({_os_reason(e)})")
        return None
    bad = _utf8_error(data)
    if bad:
        problems.append(f"{path} {bad}")
        return None
    try:
        tree = etree.parse(io.BytesIO(data), base_url=str(path))
    except etree.XMLSyntaxError as e:
        problems.append(f"{path}: not well-formed XML ({e})")
        return None
    root = tree.getroot()
    if validate:
        _validate_element(root, schema_name, str(path), problems,
                          warn or _Ignored(path.name))
    return root


#: How a UTF-16 or UTF-32 XML file starts (XML 1.0, Appendix F): a byte order mark or "<?".
_WIDE_STARTS = (b"\xff\xfe", b"\xfe\xff", b"\x00\x00\xfe\xff", b"<\x00?\x00",
                b"\x00<\x00?", b"\x00\x00\x00<", b"<\x00\x00\x00")


def _utf8_error(data):
    """``(line L, column C): not valid UTF-8 ...`` for a file meant as UTF-8, else None.

    A file is meant as UTF-8 when its XML declaration names no encoding or
    UTF-8 (XML 1.0, 4.3.3); the column counts characters from 1.
    """
    if data.startswith(_WIDE_STARTS):   # UTF-16 or UTF-32 (a BOM or "<?"): the parser reads it
        return None
    declared = _ENCODING.match(data)
    if declared and declared.group(1).lower().replace(b"_", b"-") not in (
            b"utf-8", b"utf8"):
        return None
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as e:
        line_start = data.rfind(b"\n", 0, e.start) + 1
        line = data.count(b"\n", 0, e.start) + 1
        column = len(data[line_start:e.start].decode("utf-8", "replace")) + 1
        return (f"(line {line}, column {column}): not valid UTF-8 (byte "
                f"0x{data[e.start]:02x})")
    return None


def _validate_element(element, schema_name, where, problems, ignored):
    """Schema-validate `element`; an SSP 2.x element warns once per file."""
    version = element.get("version", "")
    v2 = version.startswith("2.")
    if v2:
        ignored.once("version", f"{where}: SSP version {version!r} read as "
                     "SSP 1.0; features beyond SSP 1.0 are ignored")
        element = _copy_with_version(element)
    schema = _schema(schema_name)
    if schema.validate(element):
        return
    found = [f"{where} (line {e.line}): {e.message}" for e in schema.error_log]
    if v2:
        for f in found:
            warnings.warn(f, CosimWarning, stacklevel=3)
    else:
        problems.extend(found)


def _copy_with_version(element):
    copy = etree.fromstring(etree.tostring(element))
    copy.set("version", "1.0")
    return copy


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _local(tag):
    return etree.QName(tag).localname if isinstance(tag, str) else str(tag)


class _Ignored:
    """Warn once per kind of ignored element."""

    def __init__(self, where):
        self.where = where
        self.seen = set()

    def __call__(self, what):
        self.once(what, f"{self.where}: {what} is ignored")

    def once(self, key, message):
        """Warn `message` unless a warning with `key` was given already."""
        if key not in self.seen:
            self.seen.add(key)
            warnings.warn(message, CosimWarning, stacklevel=4)


# -- SSD ---------------------------------------------------------------------

class _Context:
    """What the parse of one SSD shares: its file, problems, warnings, rules."""

    def __init__(self, path, contained):
        self.path = path
        self.problems = []
        self.ignored = _Ignored(path.name)
        self.contained = contained
        self.bindings = 0       # ParameterBindings seen so far (document order)
        self.dictionary_units = {}  # units defined in signal dictionaries

    def where(self, el):
        return f"{self.path} (line {el.sourceline})"


def _parse_ssd(path, contained=True):
    ctx = _Context(path, contained)
    problems = ctx.problems
    root = _load_xml(path, "SystemStructureDescription.xsd", problems,
                     warn=ctx.ignored)
    if root is None:
        return None, problems
    if root.tag != _q("ssd", "SystemStructureDescription"):
        return None, [f"{path}: root element is {_local(root.tag)}, expected "
                      "SystemStructureDescription"]
    system = root.find(_q("ssd", "System"))
    if system is None:
        return None, problems + [f"{path}: no System element"]
    ssd = SystemStructure(
        name=root.get("name", ""), version=root.get("version", ""),
        filename=path, system_name=system.get("name", ""))
    ssd.units = _parse_units(root.find(_q("ssd", "Units")), str(path),
                             problems)
    flat = _Flat()
    ssd.tree = _parse_system(system, "", 0, flat, ctx)
    ssd.stepping_order = _parse_stepping(system, ctx)
    ssd.default_experiment = _parse_experiment(root, system, ctx)
    ssd.timing = _parse_timing(root)
    _ignore_children(root, ("System", "Units", "DefaultExperiment",
                            "Annotations", "Enumerations"), ctx.ignored)
    ssd.components, ssd.bindings = flat.components, flat.bindings
    ssd.system_connectors = flat.connectors
    ssd.connectors = list(ssd.tree.connectors)
    for name, unit in ctx.dictionary_units.items():
        ssd.units.setdefault(name, unit)
    ssd.connections, ssd.connector_targets = _flatten_connections(flat, ctx)
    if not ssd.components:
        problems.append(f"{path.name}: system {ssd.system_name!r} has no "
                        "components: there is nothing to simulate")
    _check_units(ssd, problems)
    _check_order(ssd, problems)
    return ssd, problems


class _Flat:
    """The hierarchy flattened: components, bindings, connector graph."""

    def __init__(self):
        self.components = []
        self.bindings = []
        self.connectors = {}        # dotted name -> Connector (systems)
        self.dictionaries = {}      # dotted name -> {entry: Connector} or None
        self.edges = []             # (source key, target key, local Connection)

    def node(self, key):
        """The system connector or dictionary entry of a ``"s"``/``"d"`` key."""
        if key[0] == "d":
            return (self.dictionaries.get(key[1]) or {}).get(key[2])
        return self.connectors.get(_key_name(key))


def _dotted(prefix, name):
    return f"{prefix}.{name}" if prefix else name


def _parse_system(system, prefix, depth, flat, ctx):
    """Parse `system` (dotted path `prefix`) into `flat`; return its node."""
    node = SystemNode(name=system.get("name", ""), path=prefix,
                      connectors=_parse_connectors(system, ctx),
                      line=system.sourceline)
    for c in node.connectors:
        flat.connectors[_dotted(prefix, c.name)] = c
        _refuse_inout(c, f"system {node.name!r}", ctx)
    flat.bindings.extend(_parse_bindings(system, prefix, depth, ctx))
    _parse_dictionaries(system, prefix, flat, ctx)
    local = {}      # local element name -> (key kind, {connector: kind}, path)
    elements = system.find(_q("ssd", "Elements"))
    for el in (elements if elements is not None else ()):
        if not isinstance(el.tag, str):
            continue
        name = el.get("name", "")
        if name in local:
            ctx.problems.append(f"{ctx.where(el)}: element name {name!r} is "
                                f"used twice in system {node.name!r}")
        full = _dotted(prefix, name)
        if el.tag == _q("ssd", "Component"):
            comp = _parse_component(el, full, depth + 1, ctx)
            flat.components.append(comp)
            node.components.append(comp)
            local[name] = ("c", _kinds(comp.connectors), full)
        elif el.tag == _q("ssd", "System"):
            sub = _parse_system(el, full, depth + 1, flat, ctx)
            node.systems.append(sub)
            local[name] = ("s", _kinds(sub.connectors), full)
            _ignore_annotations(el, ctx)
        elif el.tag == _q("ssd", "SignalDictionaryReference"):
            local[name] = _dictionary_reference(el, prefix, flat, ctx)
        else:
            ctx.ignored(f"element {_local(el.tag)}")
    own = _kinds(node.connectors)
    conns = system.find(_q("ssd", "Connections"))
    for c in (conns if conns is not None else ()):
        if isinstance(c.tag, str) and c.tag == _q("ssd", "Connection"):
            conn = _parse_connection(c, ctx)
            ends = [_endpoint(prefix, local, own, e, n, conn, ctx)
                    for e, n in ((conn.start_element, conn.start_connector),
                                 (conn.end_element, conn.end_connector))]
            if None not in ends:
                edge = _orient(ends, conn, ctx)
                if edge is not None:
                    flat.edges.append(edge)
    _ignore_children(system, ("Connectors", "ParameterBindings", "Elements",
                              "Connections", "SignalDictionaries",
                              "Annotations"), ctx.ignored)
    return node


def _kinds(connectors):
    return {c.name: c.kind for c in connectors}


def _refuse_inout(con, owner, ctx):
    if con.kind == "inout":
        ctx.problems.append(f"{ctx.path.name} (line {con.line}): connector "
                            f"{con.name!r} of {owner} has kind 'inout', "
                            "which SSP 1.0 allows only on signal dictionary "
                            "references")


#: Which way a connector passes values, by where the connection sees it from:
#: an element's connector (a component's, a subsystem's seen from outside)
#: or a connector of the connection's own system (seen from inside).
_ROLE = {"element": {"input": "sink", "parameter": "sink",
                     "output": "source", "calculatedParameter": "source"},
         "own": {"input": "source", "parameter": "source",
                 "output": "sink", "calculatedParameter": "sink"}}


def _orient(ends, conn, ctx):
    """``(source key, target key, connection)`` with the data flowing from source to target.

    SSP 1.0: start and end of a connection do not give its direction; the
    connectors' kinds do (output or calculatedParameter to input or
    parameter, a system's input and parameter inward, its output outward).
    A signal dictionary entry takes the direction of what it is connected
    to.  Two ends that both give or both take a value are a problem; two
    ends that could each be either keep the written order.
    """
    (start, start_role, start_what), (end, end_role, end_what) = ends
    if start_role == end_role != "either":
        verb = "give" if start_role == "source" else "take"
        ctx.problems.append(
            f"{ctx.path.name} (line {conn.line}): connection {conn.label}: "
            f"both ends {verb} values ({start_what} and {end_what}); one "
            f"must be an {'input' if verb == 'give' else 'output'}")
        return None
    if start_role == "sink" or end_role == "source":
        return end, start, _reversed(conn)
    return start, end, conn


def _reversed(conn):
    return Connection(
        start_element=conn.end_element, start_connector=conn.end_connector,
        end_element=conn.start_element, end_connector=conn.start_connector,
        transformation=conn.transformation,
        suppress_unit_conversion=conn.suppress_unit_conversion,
        line=conn.line)


def _endpoint(prefix, local, own, element, connector, conn, ctx):
    """One end of a connection inside system `prefix`: ``(key, role, text)``.

    The key is ``("c", component, connector)``, ``("s", system path,
    connector)`` or ``("d", dictionary path, entry)``; the role ``"source"``,
    ``"sink"`` or ``"either"`` (see :func:`_orient`); the text names the
    connector and its kind for messages.  None (and a problem) if the end
    names nothing.
    """
    where = f"{ctx.path.name} (line {conn.line}): connection {conn.label}"
    if not element:
        if connector not in own:
            ctx.problems.append(f"{where}: the system has no connector "
                                f"{connector!r}")
            return None
        kind = own[connector]
        return (("s", prefix, connector), _ROLE["own"].get(kind, "either"),
                f"{connector} is an {kind} of the system")
    if element not in local:
        ctx.problems.append(f"{where} names unknown component {element!r}")
        return None
    key_kind, kinds, path = local[element]
    if connector not in kinds:
        what = {"c": "component", "s": "system",
                "d": "signal dictionary reference"}[key_kind]
        ctx.problems.append(f"{where}: {what} {element!r} has no connector "
                            f"{connector!r}")
        return None
    kind = kinds[connector]
    role = _ROLE["element"].get(kind, "either")
    text = f"{element}.{connector} is an {kind}"
    if key_kind == "d" and not path:
        return None             # its unknown dictionary is reported
    return (key_kind, path, connector), role, text


# -- signal dictionaries -----------------------------------------------------

def _parse_dictionaries(system, prefix, flat, ctx):
    """Read the system's signal dictionaries (inline or ``.ssb``) into `flat`."""
    sds = system.find(_q("ssd", "SignalDictionaries"))
    for sd in (sds if sds is not None else ()):
        if not isinstance(sd.tag, str):
            continue
        name, where = sd.get("name", ""), ctx.where(sd)
        path = _dotted(prefix, name)
        if path in flat.dictionaries:
            ctx.problems.append(f"{where}: signal dictionary {name!r} is "
                                "defined twice in the system")
        kind = sd.get("type", "application/x-ssp-signal-dictionary")
        if kind != "application/x-ssp-signal-dictionary":
            ctx.problems.append(f"{where}: signal dictionary {name!r} has "
                                f"type {kind!r}; only SSB dictionaries "
                                "(application/x-ssp-signal-dictionary) are "
                                "supported")
            continue
        root = _dictionary_root(sd, where, ctx)
        # None: unreadable (reported); its references are not checked
        flat.dictionaries[path] = (None if root is None else
                                   _dictionary_entries(root, ctx))


def _dictionary_root(sd, where, ctx):
    if sd.get("source"):
        f = _binding_file(sd, "signal dictionary source", where, ctx)
        return None if f is None else _load_xml(
            f, "SystemStructureSignalDictionary.xsd", ctx.problems)
    inline = sd.find(_q("ssb", "SignalDictionary"))
    if inline is None:
        ctx.problems.append(f"{where}: signal dictionary {sd.get('name')!r} "
                            "has neither a source nor an inline "
                            "ssb:SignalDictionary")
        return None
    _validate_element(inline, "SystemStructureSignalDictionary.xsd",
                      str(ctx.path), ctx.problems, ctx.ignored)
    return inline


def _dictionary_entries(root, ctx):
    """Entry name -> :class:`Connector` (its type and unit); the units join the SSD's."""
    where = f"{ctx.path.name} (line {root.sourceline})"
    for name, unit in _parse_units(root.find(_q("ssb", "Units")), where,
                                   ctx.problems).items():
        ctx.dictionary_units.setdefault(name, unit)
    entries = {}
    for e in root.findall(_q("ssb", "DictionaryEntry")):
        typ, unit = None, None
        for t in e:
            if isinstance(t.tag, str) and _local(t.tag) in _TYPES:
                typ, unit = _local(t.tag), t.get("unit")
        entries[e.get("name", "")] = Connector(
            name=e.get("name", ""), kind="inout", type=typ, unit=unit,
            line=e.sourceline)
    return entries


def _dictionary_reference(el, prefix, flat, ctx):
    """``("d", {entry: kind}, dictionary path)`` of a SignalDictionaryReference.

    The dictionary is looked up in the reference's system, then in each
    enclosing one (SSP 1.0); every connector of the reference must name an
    entry of it.
    """
    name, wanted = el.get("name", ""), el.get("dictionary", "")
    path, scope = None, prefix
    while path is None:
        if _dotted(scope, wanted) in flat.dictionaries:
            path = _dotted(scope, wanted)
        elif not scope:
            break
        scope = scope.rpartition(".")[0]
    connectors = _parse_connectors(el, ctx)
    if path is None:
        ctx.problems.append(f"{ctx.where(el)}: signal dictionary reference "
                            f"{name!r} names dictionary {wanted!r}, which "
                            "neither its system nor an enclosing one defines")
        return ("d", {}, "")
    entries = flat.dictionaries[path]
    for c in (connectors if entries is not None else ()):
        where = (f"{ctx.path.name} (line {c.line}): signal dictionary "
                 f"reference {name!r}")
        entry = entries.get(c.name)
        if entry is None:
            ctx.problems.append(f"{where}: dictionary {wanted!r} has no entry "
                                f"{c.name!r} (its entries: "
                                f"{', '.join(entries) or 'none'})")
        elif c.unit and entry.unit and c.unit != entry.unit:
            ctx.problems.append(f"{where}: connector {c.name!r} has unit "
                                f"{c.unit!r}, but the entry of dictionary "
                                f"{wanted!r} has unit {entry.unit!r}")
    return ("d", _kinds(connectors), path)


def _key_name(key):
    return _dotted(key[1], key[2])


def _flatten_connections(flat, ctx):
    """Component-to-component connections, traced through system connectors.

    Returns ``(connections, connector_targets)``: the flat connections in
    document order of their last piece, and for each system connector the
    component connectors it feeds (for parameter values given to it).
    """
    incoming, outgoing = {}, {}
    components = {c.name: c for c in flat.components}
    for start, end, conn in flat.edges:
        if end in incoming:
            first = incoming[end][1]
            what = ("signal dictionary entry" if end[0] == "d" else "input")
            ctx.problems.append(
                f"{ctx.path.name} (line {conn.line}): {what} "
                f"{_key_name(end)} has a second source ({conn.label}; the "
                f"first is line {first.line})")
            continue
        incoming[end] = (start, conn)
        outgoing.setdefault(start, []).append((end, conn))
    connections = []
    for start, end, conn in flat.edges:
        if end[0] != "c" or incoming.get(end, (None, None))[1] is not conn:
            continue
        source, via = _trace_back(start, incoming, flat)
        if source is None:
            continue
        connections.append(Connection(
            start_element=source[1], start_connector=source[2],
            end_element=end[1], end_connector=end[2],
            transformation=conn.transformation,
            suppress_unit_conversion=conn.suppress_unit_conversion,
            line=conn.line, via=via))
    targets = {}
    for name in flat.connectors:
        key = ("s",) + _split_connector(name)
        targets[name] = _trace_forward(key, outgoing, flat, components)
    return connections, targets


def _hop(key, conn, flat):
    """The piece `conn` ending at system connector or dictionary entry `key`."""
    node = flat.node(key)
    return Hop(_key_name(key), None if node is None else node.unit,
               conn.transformation, conn.suppress_unit_conversion)


def _split_connector(name):
    path, _, conn = name.rpartition(".")
    return path, conn


def _trace_back(key, incoming, flat):
    """The component output feeding `key`, and the hops on the way."""
    via, seen = [], set()
    while key[0] != "c" and key not in seen:
        seen.add(key)
        if key not in incoming:
            return None, via        # a system connector nobody feeds
        start, conn = incoming[key]
        via.insert(0, _hop(key, conn, flat))
        key = start
    return (key if key[0] == "c" else None), via


def _trace_forward(key, outgoing, flat, components, seen=None):
    """Component connectors reached from system connector `key`: ``(comp, conn, hops)``.

    Each hop is a piece of the way, ending at a system connector, a
    dictionary entry or (the last) the component connector, with that
    connector's unit.
    """
    seen = seen or set()
    out = []
    for end, conn in outgoing.get(key, ()):
        if end[0] == "c":
            con = components[end[1]].connector(end[2])
            out.append((end[1], end[2], [Hop(
                _key_name(end), con.unit, conn.transformation,
                conn.suppress_unit_conversion)]))
        elif end not in seen:
            seen.add(end)
            first = _hop(end, conn, flat)
            out.extend((c, n, [first] + more) for c, n, more in
                       _trace_forward(end, outgoing, flat, components, seen))
    return out


def _ignore_children(element, used, ignored):
    for child in element:
        if isinstance(child.tag, str) and _local(child.tag) not in used:
            ignored(f"element {_local(child.tag)}")


def _ignore_annotations(el, ctx):
    anns = el.find(_q("ssd", "Annotations"))
    for a in (anns if anns is not None else ()):
        if isinstance(a.tag, str):
            ctx.ignored(f"annotation {a.get('type')!r}")


def _parse_component(el, full_name, level, ctx):
    comp = Component(
        name=full_name, source=el.get("source", ""),
        type=el.get("type", _FMU_TYPE),
        implementation=el.get("implementation", "any"),
        connectors=_parse_connectors(el, ctx), line=el.sourceline)
    where = ctx.where(el)
    if comp.type != _FMU_TYPE:
        ctx.problems.append(f"{where}: component {full_name!r} has type "
                            f"{comp.type!r}; only FMUs are supported")
    if comp.implementation == "ModelExchange":
        ctx.problems.append(f"{where}: component {full_name!r} asks for "
                            "ModelExchange; only CoSimulation is supported")
    if not comp.source:
        ctx.problems.append(f"{ctx.path.name} (line {el.sourceline}): "
                            f"component {full_name!r} has no source")
    comp.bindings = _parse_bindings(el, full_name, level, ctx)
    for con in comp.connectors:
        _refuse_inout(con, f"component {full_name!r}", ctx)
    _ignore_children(el, ("Connectors", "ParameterBindings"), ctx.ignored)
    return comp


def _parse_connectors(el, ctx):
    out, names = [], set()
    conns = el.find(_q("ssd", "Connectors"))
    for c in (conns if conns is not None else ()):
        if not isinstance(c.tag, str):
            continue
        typ, unit = None, None
        for t in c:
            if not isinstance(t.tag, str):
                continue
            if _local(t.tag) in _TYPES:
                typ, unit = _local(t.tag), t.get("unit")
            else:
                ctx.ignored(f"element {_local(t.tag)}")
        con = Connector(name=c.get("name", ""), kind=c.get("kind", ""),
                        type=typ, unit=unit, line=c.sourceline)
        if con.kind not in _KINDS:
            ctx.problems.append(f"{ctx.path.name} (line {c.sourceline}): "
                                f"connector {con.name!r} has unknown kind "
                                f"{con.kind!r}")
        if con.name in names:
            ctx.problems.append(f"{ctx.path.name} (line {c.sourceline}): "
                                f"connector name {con.name!r} is used twice")
        names.add(con.name)
        out.append(con)
    return out


def _parse_connection(c, ctx):
    conn = Connection(
        start_element=c.get("startElement", ""),
        start_connector=c.get("startConnector", ""),
        end_element=c.get("endElement", ""),
        end_connector=c.get("endConnector", ""),
        suppress_unit_conversion=c.get("suppressUnitConversion") == "true",
        line=c.sourceline)
    for t in c:
        if not isinstance(t.tag, str):
            continue
        if _local(t.tag) in _TRANSFORMATIONS:
            conn.transformation = _parse_transformation(t, ctx.path.name,
                                                        ctx.problems)
        else:
            ctx.ignored(f"element {_local(t.tag)}")
    return conn


def _parse_experiment(root, system, ctx):
    exp = DefaultExperiment()
    de = root.find(_q("ssd", "DefaultExperiment"))
    steps = []
    if de is not None:
        where = ctx.where(de)
        exp.start_time = _number(de, "startTime", float, where, ctx.problems)
        exp.stop_time = _number(de, "stopTime", float, where, ctx.problems)
        steps = _annotation_steps(de, ctx, warn=True)
    steps += _annotation_steps(system, ctx, warn=False)
    ours = [s for s in steps if s[0] == EXPERIMENT_ANNOTATION]
    if steps:
        _, exp.step_size, exp.step_source = (ours or steps)[0]
    return exp


def _annotation_steps(el, ctx, warn):
    """``(type, step size, where it comes from)`` of each step annotation of `el`."""
    anns = el.find(_q("ssd", "Annotations"))
    found = []
    for a in (anns if anns is not None else ()):
        if not isinstance(a.tag, str):
            continue
        typ = a.get("type", "")
        if typ not in _STEP_ATTRIBUTES:
            if warn:
                ctx.ignored(f"annotation {typ!r}")
            continue
        element, attr, tool = _STEP_ATTRIBUTES[typ]
        for e in a.iter():
            if (e.get(attr) is not None and isinstance(e.tag, str)
                    and element in (None, _local(e.tag))):
                step = _number(e, attr, float, ctx.where(e), ctx.problems)
                found.append((typ, step, f"{tool} annotation {typ!r} "
                              f"({_local(e.tag)} {attr}, line {e.sourceline})"))
                break
    return found


def _parse_stepping(system, ctx):
    anns = system.find(_q("ssd", "Annotations"))
    order = None
    for a in (anns if anns is not None else ()):
        if not isinstance(a.tag, str):
            continue
        if a.get("type") != STEPPING_ANNOTATION:
            if a.get("type") not in _STEP_ATTRIBUTES:
                ctx.ignored(f"annotation {a.get('type')!r}")
            continue
        for e in a.iter():
            if e is not a and e.get("order") is not None:
                order = e.get("order").split()
        if order is None:
            ctx.problems.append(f"{ctx.where(a)}: annotation "
                                f"{STEPPING_ANNOTATION!r} has no 'order' "
                                "attribute")
    return order


def _parse_timing(root):
    """``(algorithm, reason)`` of the root's :data:`FINDINGS_ANNOTATION`, or None."""
    for a in root.findall(f"{_q('ssd', 'Annotations')}/{_q('ssc', 'Annotation')}"):
        if a.get("type") == FINDINGS_ANNOTATION:
            for e in a:
                if e.get("algorithm"):
                    return e.get("algorithm"), e.get("reason", "")
    return None


def _number(el, attr, conv, where, problems, default=None):
    """Attribute `attr` of `el` converted by `conv`; a problem if malformed."""
    raw = el.get(attr)
    if raw is None:
        return default
    try:
        return conv(raw)
    except (TypeError, ValueError):
        problems.append(f"{where}: attribute {attr}={raw!r} is not a valid "
                        f"{'number' if conv in (int, float) else 'value'}")
        return default


# -- ParameterBindings, SSV, SSM --------------------------------------------

def _parse_bindings(el, owner, level, ctx):
    out = []
    pbs = el.find(_q("ssd", "ParameterBindings"))
    for i, pb in enumerate(pbs if pbs is not None else ()):
        if not isinstance(pb.tag, str):
            continue
        where = ctx.where(pb)
        ctx.bindings += 1
        b = ParameterBinding(owner=owner, level=level, order=i,
                             prefix=pb.get("prefix", ""),
                             source=pb.get("source"), sequence=ctx.bindings)
        if pb.get("sourceBase", "SSD") == "component":
            ctx.problems.append(f"{where}: sourceBase=\"component\" is not "
                                "supported")
        b.parameters, b.units = _binding_values(pb, where, ctx)
        if ctx.contained:
            _contain_paths(b.parameters, ctx)
        b.mapping = _binding_mapping(pb, where, ctx)
        out.append(b)
    return out


def _binding_file(pb, what, where, ctx):
    """The file named by `pb`'s source attribute, or None (a problem)."""
    try:
        return resolve_source(ctx.path.parent, pb.get("source"), what=what,
                              contained=ctx.contained)
    except SspError as e:
        ctx.problems.extend(f"{where}: {p}" for p in e.problems)
        return None


def _contain_paths(params, ctx):
    """Keep the file paths of an archive's String parameters inside it.

    A String value from an archive that is an absolute path or ``file:``
    URI is refused, and so is a relative one whose ``..`` leaves the
    archive; a relative one naming a file or folder of the archive becomes
    its absolute path (relative to the SSD, as ``source`` attributes are),
    so that the FMU reads the archive's file, not one of the working
    directory; one naming only a file of the working directory is refused.
    Other values stay as they are.  A path given on the command line
    (``--set``) may point anywhere.
    """
    base = ctx.path.parent.resolve()
    for p in params:
        if p.type != "String" or not p.value:
            continue
        text = p.value
        what = f"{p.origin}: String parameter {p.name!r} = {text!r}"
        if (text.startswith(("/", "\\", "~", "file:"))
                or os.path.isabs(text) or _DRIVE.match(text)):
            ctx.problems.append(f"{what} is an absolute path; an archive may "
                                "only name its own files (give a file outside "
                                "it with --set)")
            continue
        target = (base / text.replace("\\", "/")).resolve()
        if target != base and base not in target.parents:
            ctx.problems.append(f"{what} points outside the archive")
        elif target.exists():
            p.value = str(target)
        elif os.path.exists(text):
            ctx.problems.append(f"{what} names a file of the working "
                                "directory, not of the archive")


def _binding_values(pb, where, ctx):
    problems = ctx.problems
    if pb.get("source"):
        f = _binding_file(pb, "parameter source", where, ctx)
        root = None if f is None else _load_xml(
            f, "SystemStructureParameterValues.xsd", problems)
        if root is None:
            return [], {}
        return _parse_parameter_set(root, f.name, problems)
    pv = pb.find(_q("ssd", "ParameterValues"))
    ps = None if pv is None else pv.find(_q("ssv", "ParameterSet"))
    if ps is None:
        problems.append(f"{where}: ParameterBinding has neither a source nor "
                        "an inline ssv:ParameterSet")
        return [], {}
    _validate_element(ps, "SystemStructureParameterValues.xsd", str(ctx.path),
                      problems, ctx.ignored)
    return _parse_parameter_set(ps, where, problems)


def _binding_mapping(pb, where, ctx):
    problems = ctx.problems
    pm = pb.find(_q("ssd", "ParameterMapping"))
    if pm is None:
        return None
    if pm.get("source"):
        f = _binding_file(pm, "parameter mapping source", where, ctx)
        root = None if f is None else _load_xml(
            f, "SystemStructureParameterMapping.xsd", problems)
        return [] if root is None else _parse_mapping(root, f.name, problems)
    inline = pm.find(_q("ssm", "ParameterMapping"))
    if inline is None:
        problems.append(f"{where}: ParameterMapping has neither a source nor "
                        "an inline ssm:ParameterMapping")
        return []
    _validate_element(inline, "SystemStructureParameterMapping.xsd", str(ctx.path),
                      problems, ctx.ignored)
    return _parse_mapping(inline, where, problems)


def _parse_parameter_set(ps, where, problems):
    params = []
    plist = ps.find(_q("ssv", "Parameters"))
    for p in (plist if plist is not None else ()):
        if not isinstance(p.tag, str):
            continue
        for v in p:
            if not isinstance(v.tag, str) or _local(v.tag) not in _TYPES:
                continue
            param = _parameter(p.get("name", ""), v, where, problems)
            if param is not None:
                params.append(param)
    units = _parse_units(ps.find(_q("ssv", "Units")), where, problems)
    return params, units


def _parameter(name, v, where, problems):
    typ = _local(v.tag)
    if typ == "Binary":
        problems.append(f"{where}: parameter {name!r} is Binary, which FMI 2.0 "
                        "has no variables of")
        return None
    raw = v.get("value")     # an Enumeration's too: the item's name
    if raw is None:
        problems.append(f"{where}: parameter {name!r} has no value")
        return None
    try:
        value = {"Real": float, "Integer": int, "Boolean": _bool,
                 "String": str, "Enumeration": str}[typ](raw)
    except (KeyError, TypeError, ValueError):
        problems.append(f"{where}: parameter {name!r} has an invalid "
                        f"{typ} value {raw!r}")
        return None
    if typ == "Real" and not math.isfinite(value):
        problems.append(f"{where}: parameter {name!r} has the non-finite "
                        f"value {raw!r}")
        return None
    return Parameter(name=name, type=typ, value=value, unit=v.get("unit"),
                     origin=where)


def _parse_mapping(root, where, problems):
    entries = []
    for e in root.findall(_q("ssm", "MappingEntry")):
        t = None
        for child in e:
            if isinstance(child.tag, str) and _local(child.tag) in \
                    _TRANSFORMATIONS:
                t = _parse_transformation(child, where, problems)
        entries.append(MappingEntry(
            source=e.get("source", ""), target=e.get("target", ""),
            transformation=t,
            suppress_unit_conversion=e.get("suppressUnitConversion")
            == "true"))
    return entries


def _parse_transformation(t, where, problems):
    """A Transformation from one of :data:`_TRANSFORMATIONS`; None if malformed."""
    kind = _local(t.tag)
    at = f"{where} (line {t.sourceline})"
    if kind == "LinearTransformation":
        return Transformation(
            "linear", _number(t, "factor", float, at, problems, 1.0),
            _number(t, "offset", float, at, problems, 0.0))
    name, fn = {"BooleanMappingTransformation": ("boolean", _bool),
                "IntegerMappingTransformation": ("integer", int),
                "EnumerationMappingTransformation": ("enumeration", str)}[kind]
    mapping = {}
    for e in t.findall(_q("ssc", "MapEntry")):
        try:
            mapping[fn(e.get("source"))] = fn(e.get("target"))
        except (TypeError, ValueError):
            problems.append(f"{where} (line {e.sourceline}): MapEntry "
                            f"source={e.get('source')!r} target="
                            f"{e.get('target')!r} is not a valid {name} "
                            "mapping")
    return Transformation(name, mapping=mapping)


def _parse_units(units_el, where, problems):
    units = {}
    for u in (units_el if units_el is not None else ()):
        if not isinstance(u.tag, str):
            continue
        b = u.find(_q("ssc", "BaseUnit"))
        b = b if b is not None else etree.Element("none")
        at = f"{where} (line {b.sourceline or u.sourceline})"
        exps = {k: _number(b, k, int, at, problems, 0) for k in _BASE_UNITS}
        units[u.get("name")] = Unit(
            name=u.get("name"),
            exponents={k: v for k, v in exps.items() if v},
            factor=_number(b, "factor", float, at, problems, 1.0),
            offset=_number(b, "offset", float, at, problems, 0.0))
    return units


def _bool(s):
    if s in ("true", "1"):
        return True
    if s in ("false", "0"):
        return False
    raise ValueError(f"not a Boolean: {s!r}")


# -- structural checks -------------------------------------------------------

def _check_units(ssd, problems):
    where = ssd.filename.name
    named = [(f"{c.name}.{con.name}", con) for c in ssd.components
             for con in c.connectors]
    for label, con in named + list(ssd.system_connectors.items()):
        if con.unit and con.unit not in ssd.units:
            problems.append(f"{where} (line {con.line}): connector {label} "
                            f"uses unit {con.unit!r}, which the SSD's Units "
                            "do not define")


def _check_order(ssd, problems):
    if ssd.stepping_order is None:
        return
    names = [c.name for c in ssd.components]
    for n in ssd.stepping_order:
        if n not in names:
            problems.append(f"{ssd.filename.name}: stepping order names "
                            f"unknown component {n!r}")


# -- archives ----------------------------------------------------------------

def _check_members(archive, infos, dest, max_size):
    problems, total = [], 0
    # A normalised relative name stays inside `dest` by itself; resolving it on
    # disk matters only where a link inside `dest` could redirect it, so only
    # a folder that already holds something pays for that (zipfile makes no links).
    try:
        with os.scandir(dest) as entries:
            follow_links = next(entries, None) is not None
    except FileNotFoundError:
        follow_links = False    # the extraction makes it: nothing is in it
    except OSError:
        follow_links = True
    for info in infos:
        name = info.filename
        total += info.file_size
        if info.flag_bits & 0x1:
            problems.append(f"{archive}: member {name!r} is encrypted")
        norm = posixpath.normpath(name.replace("\\", "/"))
        if (name.startswith(("/", "\\")) or os.path.isabs(name)
                or norm == ".." or norm.startswith("../")
                or (len(name) > 1 and name[1] == ":")):
            problems.append(f"{archive}: member {name!r} would be extracted "
                            "outside the target folder (zip slip)")
            continue
        if not follow_links:
            continue
        target = (dest / norm).resolve()
        if target != dest and dest not in target.parents:
            problems.append(f"{archive}: member {name!r} would be extracted "
                            "outside the target folder (zip slip)")
    if total > max_size:
        problems.append(f"{archive}: uncompressed size {total} bytes exceeds "
                        f"the limit of {max_size} bytes")
    return problems
