"""Read SSP 1.0 system descriptions (SSD, SSV, SSM) into plain data classes.

The reader validates each file against the SSP 1.0 XML schemas shipped with
fmpy (``fmpy/ssp/schema``) and then checks what the schemas cannot (unique
names, connections naming declared connectors, one source per input, units
defined, ...).  Problems are collected, not raised one by one: the public
``validate_*`` functions return a list of problem strings, and ``read_*``
raise :class:`~cosim.errors.SspError` with all of them.

Tolerated and ignored content:

* ``version="2.0"`` (or any 2.x): accepted with a :class:`CosimWarning`;
  schema violations of such a file are reported as warnings, since the SSP 1.0
  schemas do not describe 2.0 files.
* Elements the master does not use (geometry, signal dictionaries, nested
  systems, unknown annotations, ...) give one warning per element kind.

Archives: :func:`extract_ssp` unpacks an ``.ssp`` into a plain folder,
refusing absolute member names, ``..`` escapes (Zip Slip), members landing
outside the folder and archives larger than :data:`MAX_UNCOMPRESSED_SIZE`
uncompressed (zip bombs).  :func:`resolve_source` maps a component's
``source`` URI into that folder with the same rules.

Step size annotation: the SSD's ``DefaultExperiment`` has no step size in SSP
1.0, so the reader takes it from (first match wins)

* ``<ssc:Annotation type="org.prosthesis-rig.experiment">
  <rig:Experiment stepSize="5e-4"/></ssc:Annotation>``,
* OSP's ``<osp:FixedStepAlgorithm baseStepSize="..."/>`` annotation
  (type ``com.opensimulationplatform``).

Stepping order annotation (read by :mod:`cosim.plan`) on the system:
``<ssc:Annotation type="org.prosthesis-rig.stepping">
<rig:Stepping order="hip_drive thigh_drive plant controller"/>
</ssc:Annotation>``.
"""

from __future__ import annotations

import math
import os
import posixpath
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
EXPERIMENT_ANNOTATION = "org.prosthesis-rig.experiment"
#: Annotation type of the stepping order inside feedback loops.
STEPPING_ANNOTATION = "org.prosthesis-rig.stepping"
#: Annotation type (SSD root) of the stepping a system's findings need (``cosim info``).
FINDINGS_ANNOTATION = "org.prosthesis-rig.findings"
_OSP_ANNOTATION = "com.opensimulationplatform"

#: Largest total uncompressed size of an archive that is extracted (bytes).
MAX_UNCOMPRESSED_SIZE = 2 * 1024**3

_SCHEMA_DIR = None
_SCHEMAS = {}
_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
_KINDS = ("input", "output", "parameter", "calculatedParameter", "inout")
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FMU_TYPE = "application/x-fmu-sharedlibrary"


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
class Connection:
    """A connection ``start_element.start_connector -> end_element.end_connector``.

    An empty ``start_element``/``end_element`` means a system connector.
    """

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    transformation: Transformation | None = None
    suppress_unit_conversion: bool = False
    line: int | None = None

    @property
    def label(self):
        """``a.y -> b.u`` for messages."""
        s = f"{self.start_element}.{self.start_connector}".lstrip(".")
        e = f"{self.end_element}.{self.end_connector}".lstrip(".")
        return f"{s} -> {e}"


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

    ``level`` is 0 for the root system and 1 for its components: a binding with
    a smaller level wins over one with a larger level; within a level, later
    bindings win.  ``order`` is the position inside its element.
    """

    owner: str
    level: int
    order: int
    parameters: list = field(default_factory=list)
    prefix: str = ""
    mapping: list | None = None
    source: str | None = None
    units: dict = field(default_factory=dict)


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


@dataclass
class SystemStructure:
    """A flat SSP system: components, connections, bindings, units."""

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

    def component(self, name):
        """The component called `name`, or None."""
        for c in self.components:
            if c.name == name:
                return c
        return None


# -- public functions --------------------------------------------------------

def read_ssd(filename):
    """Read and validate an SSD file.

    Parameters
    ----------
    filename : str or Path
        The ``.ssd`` file; ``.ssv``/``.ssm`` sources are resolved against its
        folder.

    Returns
    -------
    SystemStructure

    Raises
    ------
    SspError
        With every problem found.
    """
    ssd, problems = _parse_ssd(Path(filename))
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


def extract_ssp(archive, dest, *, max_size=MAX_UNCOMPRESSED_SIZE):
    """Extract an ``.ssp`` (or ``.fmu``) archive safely into `dest`.

    Parameters
    ----------
    archive : str or Path
        The zip archive.
    dest : str or Path
        An existing, empty folder.
    max_size : int, optional
        Cap on the total uncompressed size in bytes.

    Raises
    ------
    SspError
        On absolute or escaping member names, a member outside `dest`, an
        archive that is too large, encrypted or not a zip file.
    """
    archive, dest = Path(archive), Path(dest).resolve()
    try:
        zf = zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as e:
        raise SspError([f"{archive}: not a readable zip archive ({e})"])
    with zf:
        infos = zf.infolist()
        problems = _check_members(archive, infos, dest, max_size)
        if problems:
            raise SspError(problems)
        for info in infos:
            try:
                zf.extract(info, dest)
            except (zipfile.BadZipFile, zlib.error, EOFError) as e:
                raise SspError([f"{Path(archive).name}: member {info.filename!r} is "
                                f"corrupt ({e})"]) from None
    return dest


def resolve_source(base_dir, source, *, what="source"):
    """Resolve a relative URI `source` inside `base_dir`.

    Refuses absolute URIs and paths, ``..`` escapes and symlinks leading out
    of `base_dir`.

    Returns
    -------
    Path

    Raises
    ------
    SspError
    """
    base = Path(base_dir).resolve()
    parsed = urllib.parse.urlparse(source)
    if parsed.scheme or parsed.netloc or source.startswith(("/", "\\")):
        raise SspError([f"{what} {source!r} is absolute; only sources "
                        "relative to the SSD are allowed"])
    rel = urllib.parse.unquote(parsed.path)
    if os.path.isabs(rel) or "\\" in rel:
        raise SspError([f"{what} {source!r} is not a relative URI"])
    path = (base / rel).resolve()
    if path != base and base not in path.parents:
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


def _load_xml(path, schema_name, problems, validate=True):
    """Parse `path`, validate it; None if it cannot be parsed."""
    try:
        tree = etree.parse(str(path))
    except OSError:
        problems.append(f"{path}: file not found")
        return None
    except etree.XMLSyntaxError as e:
        problems.append(f"{path}: not well-formed XML ({e})")
        return None
    root = tree.getroot()
    if validate:
        _validate_element(root, schema_name, str(path), problems)
    return root


def _validate_element(element, schema_name, where, problems):
    version = element.get("version", "")
    v2 = version.startswith("2.")
    if v2:
        warnings.warn(f"{where}: SSP version {version!r} read as SSP 1.0; "
                      "features beyond SSP 1.0 are ignored", CosimWarning,
                      stacklevel=3)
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
        if what not in self.seen:
            self.seen.add(what)
            warnings.warn(f"{self.where}: {what} is ignored", CosimWarning,
                          stacklevel=4)


# -- SSD ---------------------------------------------------------------------

def _parse_ssd(path):
    problems = []
    root = _load_xml(path, "SystemStructureDescription.xsd", problems)
    if root is None:
        return None, problems
    if root.tag != _q("ssd", "SystemStructureDescription"):
        return None, [f"{path}: root element is {_local(root.tag)}, expected "
                      "SystemStructureDescription"]
    ignored = _Ignored(path.name)
    system = root.find(_q("ssd", "System"))
    if system is None:
        return None, problems + [f"{path}: no System element"]
    ssd = SystemStructure(
        name=root.get("name", ""), version=root.get("version", ""),
        filename=path, system_name=system.get("name", ""))
    ssd.units = _parse_units(root.find(_q("ssd", "Units")))
    _parse_system(system, ssd, path, problems, ignored)
    ssd.default_experiment = _parse_experiment(root, problems, path, ignored)
    _ignore_children(root, ("System", "Units", "DefaultExperiment",
                            "Annotations", "Enumerations"), ignored)
    _check_structure(ssd, problems)
    return ssd, problems


def _parse_system(system, ssd, path, problems, ignored):
    ssd.connectors = _parse_connectors(system)
    ssd.bindings = _parse_bindings(system, "", 0, path, problems, ignored)
    elements = system.find(_q("ssd", "Elements"))
    for el in (elements if elements is not None else ()):
        if not isinstance(el.tag, str):
            continue
        if el.tag == _q("ssd", "Component"):
            ssd.components.append(_parse_component(el, path, problems,
                                                   ignored))
        elif el.tag == _q("ssd", "System"):
            problems.append(f"{path} (line {el.sourceline}): nested system "
                            f"{el.get('name')!r} is not supported; flatten it")
        else:
            ignored(f"element {_local(el.tag)}")
    conns = system.find(_q("ssd", "Connections"))
    for c in (conns if conns is not None else ()):
        if isinstance(c.tag, str) and c.tag == _q("ssd", "Connection"):
            ssd.connections.append(_parse_connection(c, ignored))
    ssd.stepping_order = _parse_stepping(system, problems, path, ignored)
    _ignore_children(system, ("Connectors", "ParameterBindings", "Elements",
                              "Connections", "Annotations"), ignored)


def _ignore_children(element, used, ignored):
    for child in element:
        if isinstance(child.tag, str) and _local(child.tag) not in used:
            ignored(f"element {_local(child.tag)}")


def _parse_component(el, path, problems, ignored):
    name = el.get("name", "")
    comp = Component(
        name=name, source=el.get("source", ""),
        type=el.get("type", _FMU_TYPE),
        implementation=el.get("implementation", "any"),
        connectors=_parse_connectors(el), line=el.sourceline)
    if comp.type != _FMU_TYPE:
        problems.append(f"{path} (line {el.sourceline}): component {name!r} "
                        f"has type {comp.type!r}; only FMUs are supported")
    if comp.implementation == "ModelExchange":
        problems.append(f"{path} (line {el.sourceline}): component {name!r} "
                        "asks for ModelExchange; only CoSimulation is "
                        "supported")
    comp.bindings = _parse_bindings(el, name, 1, path, problems, ignored)
    _ignore_children(el, ("Connectors", "ParameterBindings"), ignored)
    return comp


def _parse_connectors(el):
    out = []
    conns = el.find(_q("ssd", "Connectors"))
    for c in (conns if conns is not None else ()):
        if not isinstance(c.tag, str):
            continue
        typ, unit = None, None
        for t in c:
            if isinstance(t.tag, str) and _local(t.tag) in _TYPES:
                typ, unit = _local(t.tag), t.get("unit")
        out.append(Connector(name=c.get("name", ""), kind=c.get("kind", ""),
                             type=typ, unit=unit, line=c.sourceline))
    return out


def _parse_connection(c, ignored):
    conn = Connection(
        start_element=c.get("startElement", ""),
        start_connector=c.get("startConnector", ""),
        end_element=c.get("endElement", ""),
        end_connector=c.get("endConnector", ""),
        suppress_unit_conversion=c.get("suppressUnitConversion") == "true",
        line=c.sourceline)
    for t in c:
        if isinstance(t.tag, str) and t.tag.startswith(f"{{{NS['ssc']}}}"):
            conn.transformation = _parse_transformation(t)
        elif isinstance(t.tag, str):
            ignored(f"element {_local(t.tag)}")
    return conn


def _parse_transformation(t):
    kind = _local(t.tag)
    if kind == "LinearTransformation":
        return Transformation("linear", float(t.get("factor", "1")),
                              float(t.get("offset", "0")))
    conv = {"BooleanMappingTransformation": ("boolean", _bool),
            "IntegerMappingTransformation": ("integer", int),
            "EnumerationMappingTransformation": ("enumeration", str)}
    name, fn = conv[kind]
    mapping = {fn(e.get("source")): fn(e.get("target"))
               for e in t.findall(_q("ssc", "MapEntry"))}
    return Transformation(name, mapping=mapping)


def _parse_units(units_el):
    units = {}
    for u in (units_el if units_el is not None else ()):
        if not isinstance(u.tag, str):
            continue
        b = u.find(_q("ssc", "BaseUnit"))
        b = b if b is not None else {}
        units[u.get("name")] = Unit(
            name=u.get("name"),
            exponents={k: int(b.get(k)) for k in _BASE_UNITS
                       if b.get(k) not in (None, "0")},
            factor=float(b.get("factor", "1")),
            offset=float(b.get("offset", "0")))
    return units


def _parse_experiment(root, problems, path, ignored):
    exp = DefaultExperiment()
    de = root.find(_q("ssd", "DefaultExperiment"))
    if de is not None:
        exp.start_time = _float_or_none(de.get("startTime"))
        exp.stop_time = _float_or_none(de.get("stopTime"))
        exp.step_size = _annotation_step(de, ignored)
    return exp


def _annotation_step(de, ignored):
    anns = de.find(_q("ssd", "Annotations"))
    step = None
    for a in (anns if anns is not None else ()):
        if not isinstance(a.tag, str):
            continue
        typ = a.get("type", "")
        if typ == EXPERIMENT_ANNOTATION:
            for e in a.iter():
                if step is None and e.get("stepSize") is not None:
                    step = float(e.get("stepSize"))
        elif typ == _OSP_ANNOTATION:
            for e in a.iter():
                if (_local(e.tag) == "FixedStepAlgorithm"
                        and e.get("baseStepSize") and step is None):
                    step = float(e.get("baseStepSize"))
        else:
            ignored(f"annotation {typ!r}")
    return step


def _parse_stepping(system, problems, path, ignored):
    anns = system.find(_q("ssd", "Annotations"))
    order = None
    for a in (anns if anns is not None else ()):
        if not isinstance(a.tag, str):
            continue
        if a.get("type") != STEPPING_ANNOTATION:
            ignored(f"annotation {a.get('type')!r}")
            continue
        for e in a.iter():
            if e is not a and e.get("order") is not None:
                order = e.get("order").split()
        if order is None:
            problems.append(f"{path} (line {a.sourceline}): annotation "
                            f"{STEPPING_ANNOTATION!r} has no 'order' "
                            "attribute")
    return order


def _float_or_none(s):
    return None if s is None else float(s)


# -- ParameterBindings, SSV, SSM --------------------------------------------

def _parse_bindings(el, owner, level, path, problems, ignored):
    out = []
    pbs = el.find(_q("ssd", "ParameterBindings"))
    for i, pb in enumerate(pbs if pbs is not None else ()):
        if not isinstance(pb.tag, str):
            continue
        where = f"{path} (line {pb.sourceline})"
        b = ParameterBinding(owner=owner, level=level, order=i,
                             prefix=pb.get("prefix", ""),
                             source=pb.get("source"))
        if pb.get("sourceBase", "SSD") == "component":
            problems.append(f"{where}: sourceBase=\"component\" is not "
                            "supported")
        b.parameters, b.units = _binding_values(pb, path, where, problems)
        b.mapping = _binding_mapping(pb, path, where, problems)
        out.append(b)
    return out


def _binding_values(pb, path, where, problems):
    if pb.get("source"):
        try:
            f = resolve_source(path.parent, pb.get("source"),
                               what="parameter source")
        except SspError as e:
            problems.extend(f"{where}: {p}" for p in e.problems)
            return [], {}
        root = _load_xml(f, "SystemStructureParameterValues.xsd", problems)
        if root is None:
            return [], {}
        return _parse_parameter_set(root, f.name, problems)
    pv = pb.find(_q("ssd", "ParameterValues"))
    ps = None if pv is None else pv.find(_q("ssv", "ParameterSet"))
    if ps is None:
        problems.append(f"{where}: ParameterBinding has neither a source nor "
                        "an inline ssv:ParameterSet")
        return [], {}
    _validate_element(ps, "SystemStructureParameterValues.xsd", where,
                      problems)
    return _parse_parameter_set(ps, where, problems)


def _binding_mapping(pb, path, where, problems):
    pm = pb.find(_q("ssd", "ParameterMapping"))
    if pm is None:
        return None
    if pm.get("source"):
        try:
            f = resolve_source(path.parent, pm.get("source"),
                               what="parameter mapping source")
        except SspError as e:
            problems.extend(f"{where}: {p}" for p in e.problems)
            return []
        root = _load_xml(f, "SystemStructureParameterMapping.xsd", problems)
        return [] if root is None else _parse_mapping(root, f.name, problems)
    inline = pm.find(_q("ssm", "ParameterMapping"))
    if inline is None:
        problems.append(f"{where}: ParameterMapping has neither a source nor "
                        "an inline ssm:ParameterMapping")
        return []
    _validate_element(inline, "SystemStructureParameterMapping.xsd", where,
                      problems)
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
    units = _parse_units(ps.find(_q("ssv", "Units")))
    return params, units


def _parameter(name, v, where, problems):
    typ = _local(v.tag)
    raw = v.get("name") if typ == "Enumeration" else v.get("value")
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
            if isinstance(child.tag, str) and child.tag.startswith(
                    f"{{{NS['ssc']}}}"):
                t = _parse_transformation(child)
        entries.append(MappingEntry(
            source=e.get("source", ""), target=e.get("target", ""),
            transformation=t,
            suppress_unit_conversion=e.get("suppressUnitConversion")
            == "true"))
    return entries


def _bool(s):
    if s in ("true", "1"):
        return True
    if s in ("false", "0"):
        return False
    raise ValueError(f"not a Boolean: {s!r}")


# -- structural checks -------------------------------------------------------

def _check_structure(ssd, problems):
    where = ssd.filename.name
    names = [c.name for c in ssd.components]
    for n in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"{where}: component name {n!r} is used twice")
    for comp in ssd.components:
        if not comp.source:
            problems.append(f"{where} (line {comp.line}): component "
                            f"{comp.name!r} has no source")
        for c in comp.connectors:
            if c.kind not in _KINDS:
                problems.append(f"{where} (line {c.line}): connector "
                                f"{comp.name}.{c.name} has unknown kind "
                                f"{c.kind!r}")
            if c.unit and c.unit not in ssd.units:
                problems.append(f"{where} (line {c.line}): connector "
                                f"{comp.name}.{c.name} uses unit {c.unit!r}, "
                                "which the SSD's Units do not define")
    _check_connections(ssd, problems)
    _check_order(ssd, problems)


def _check_connections(ssd, problems):
    where = ssd.filename.name
    seen = {}
    for conn in ssd.connections:
        for elem, con in ((conn.start_element, conn.start_connector),
                          (conn.end_element, conn.end_connector)):
            if not elem:
                problems.append(f"{where} (line {conn.line}): connection "
                                f"{conn.label} uses a system connector; "
                                "only connections between components are "
                                "supported")
                break
            comp = ssd.component(elem)
            if comp is None:
                problems.append(f"{where} (line {conn.line}): connection "
                                f"{conn.label} names unknown component "
                                f"{elem!r}")
            elif comp.connector(con) is None:
                problems.append(f"{where} (line {conn.line}): connection "
                                f"{conn.label}: component {elem!r} has no "
                                f"connector {con!r}")
        key = (conn.end_element, conn.end_connector)
        if key in seen:
            problems.append(f"{where} (line {conn.line}): input "
                            f"{key[0]}.{key[1]} has a second source "
                            f"({conn.label}; the first is line {seen[key]})")
        seen.setdefault(key, conn.line)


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
        target = (dest / norm).resolve()
        if target != dest and dest not in target.parents:
            problems.append(f"{archive}: member {name!r} would be extracted "
                            "outside the target folder (zip slip)")
    if total > max_size:
        problems.append(f"{archive}: uncompressed size {total} bytes exceeds "
                        f"the limit of {max_size} bytes")
    return problems
