"""The exchange plan: everything the master decides before the first FMI call.

Pure: it takes a :class:`~cosim.ssp.SystemStructure` and one
:class:`FmuInterface` per component (what the master needs from each
modelDescription.xml) and returns a :class:`Plan`, or raises
:class:`~cosim.errors.SspError` with every problem found.  It can therefore be
tested without FMUs.

What the plan resolves
----------------------
* Connections to ``(instance, valueReference)`` pairs, checking that both ends
  are FMU variables, that the connector kinds match the FMU causalities, that
  the types agree (Enumeration and Integer are exchanged as Integer) and that
  every input has at most one source.  Unconnected inputs keep their FMU start
  value (a :class:`~cosim.errors.CosimWarning`); nothing is ever wired by
  guessing.
* Unit conversion between the connector units (the SSD connector's ``unit``,
  else the FMU variable's): with SI value ``s = factor * v + offset`` for each
  unit, ``v_target = (f_s / f_t) * v_source + (o_s - o_t) / f_t``.  A
  ``LinearTransformation`` is applied after the unit conversion, or instead of
  it with ``suppressUnitConversion="true"`` (SSP 1.0, 5.3.5).  Both fold into
  one factor and one offset per Real connection.  Boolean, Integer and
  Enumeration mapping transformations become value maps.
* Parameter values, in order of increasing precedence: the FMU start values
  (left in the FMU), the components' ParameterBindings in document order
  (prefix prepended, .ssm mapping applied with its transformations), the
  system's ParameterBindings (a higher hierarchy level wins), then the
  overrides (``--set``).  Each value is checked against the FMU variable: the
  name must exist (the message lists the FMU's variables), the type must fit,
  Real values must be finite and inside ``[min, max]``, and the variable must
  be settable.  Variables with causality input are set in Initialization Mode,
  all others before ``fmi2EnterInitializationMode``.

The stepping order (the lead's decision)
----------------------------------------
*Gauss-Seidel* (default).  The component graph has an edge ``S -> X`` for each
connection from an output of ``S`` to an input of ``X``.  Its strongly
connected components (SCCs) are ordered topologically, sources first (ties
broken by declaration order in the SSD).  Inside an SCC (a feedback loop) the
components step in the SSD's declaration order, unless the system carries the
annotation ``org.prosthesis-rig.stepping`` whose ``order`` attribute lists
component names: listed components then come first, in the listed order.
Before each ``doStep`` of a component ``X`` all inputs of ``X`` are set from
the current outputs of their sources, so a source that has already stepped in
this macro step hands over its value at ``t + h``.

With our systems (declared ``gait, hip_drive, thigh_drive, plant,
controller``) the order is ``gait`` then the loop ``hip_drive, thigh_drive,
plant, controller``: the drives and the plant use over ``[t_k, t_k+1)`` the
voltage the controller computed at ``t_k``, and the controller samples the
reference and the measured state at the same instant.

*Direct feedthrough.*  An output whose ModelStructure lists input
dependencies is algebraic.  Before a value is read from such an output the
master refreshes its instance: it sets that instance's inputs from their
sources (refreshing those first if they are algebraic too, recursively) and
then gets the outputs.  :attr:`Plan.refresh` holds, per instance, the
instances to refresh before its inputs are set.  A cycle of such edges is an
algebraic loop; the plan reports it as an error.

*Jacobi* (option).  At ``t_k`` all algebraic outputs are refreshed (in
dependency order), then all inputs are set from the outputs at ``t_k``, then
every FMU steps.  This adds one step of delay around every loop.

*Jacobi without feedthrough* (``"jacobi-no-feedthrough"``).  Jacobi with every
output taken as read after the last ``doStep``, direct feedthrough ignored:
each connection from an algebraic output adds one more step of delay.  This is
libcosim's fixed-step algorithm (OSP, libcosimpy 0.0.6), which reads outputs
only after a step; on our archives the two agree to 1e-12.

*Initialization.*  An instance graph with an edge ``S -> X`` when an output of
``X`` depends in ``<InitialUnknowns>`` on an input connected from ``S`` is
ordered like the component graph; each group sets its inputs and gets its
outputs, and a group that is a loop is iterated to a fixed point
(:attr:`Plan.init_groups`).
"""

from __future__ import annotations

import fnmatch
import math
import warnings
from dataclasses import dataclass, field

from .errors import CosimWarning, SspError
from .ssp import DefaultExperiment, Unit

__all__ = [
    "Variable",
    "FmuInterface",
    "Link",
    "Assignment",
    "Exchange",
    "Column",
    "Plan",
    "make_plan",
    "parse_override",
    "unit_conversion",
    "select_columns",
    "ALGORITHMS",
]

#: Stepping algorithms of :func:`make_plan` (see the module docstring).
ALGORITHMS = ("gauss-seidel", "jacobi", "jacobi-no-feedthrough")

_CAUSALITY_OF_KIND = {"input": "input", "output": "output",
                      "parameter": "parameter",
                      "calculatedParameter": "calculatedParameter"}
_FMI_TYPE = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean",
             "String": "String", "Enumeration": "Integer"}


@dataclass
class Variable:
    """An FMU scalar variable, as the master needs it.

    ``items`` maps Enumeration item names to values.
    """

    name: str
    valueReference: int
    type: str
    causality: str = "local"
    variability: str = "continuous"
    initial: str | None = None
    start: object = None
    unit: str | None = None
    min: float | None = None
    max: float | None = None
    items: dict | None = None


@dataclass
class FmuInterface:
    """What the master needs from one FMU's modelDescription.xml.

    ``dependencies`` maps each output to the inputs it depends on directly
    within a step (None: on every input, the FMI default); likewise
    ``initial_dependencies`` for ``<InitialUnknowns>``.
    """

    model_name: str
    variables: dict
    units: dict = field(default_factory=dict)
    dependencies: dict = field(default_factory=dict)
    initial_dependencies: dict = field(default_factory=dict)
    default_experiment: DefaultExperiment = field(
        default_factory=DefaultExperiment)
    can_get_set_state: bool = False
    can_handle_variable_step: bool = True

    def inputs(self):
        """Names of the input variables."""
        return [n for n, v in self.variables.items() if v.causality == "input"]

    def depends(self, output, initial=False):
        """Inputs `output` depends on (step or initialization mode)."""
        deps = (self.initial_dependencies if initial else
                self.dependencies).get(output, None)
        return tuple(self.inputs()) if deps is None else tuple(deps)


@dataclass
class Link:
    """A resolved connection.

    ``type`` is the FMI type used for the exchange (Enumeration becomes
    Integer); Real links carry ``factor`` and ``offset``, other links an
    optional value ``mapping``.
    """

    source: str
    source_variable: str
    source_vr: int
    target: str
    target_variable: str
    target_vr: int
    type: str
    factor: float = 1.0
    offset: float = 0.0
    mapping: dict | None = None
    label: str = ""


@dataclass
class Assignment:
    """A value to set before (``"instantiated"``) or in initialization mode."""

    instance: str
    variable: str
    valueReference: int
    type: str
    value: object
    phase: str
    origin: str


@dataclass
class Exchange:
    """Per instance: the precomputed arrays of the Real exchange.

    ``out_vrs`` are the value references of the instance's connected Real
    outputs; they occupy ``slots[out_start:out_start + len(out_vrs)]`` of the
    flat buffer.  ``in_vrs[i]`` receives ``in_factor[i] * buffer[in_slots[i]]
    + in_offset[i]``.  ``other_in`` lists the non-Real links into the
    instance and ``other_out`` its non-Real connected outputs.
    """

    instance: str
    out_vrs: tuple = ()
    out_start: int = 0
    in_vrs: tuple = ()
    in_slots: tuple = ()
    in_factor: tuple = ()
    in_offset: tuple = ()
    other_in: tuple = ()
    other_out: tuple = ()


@dataclass
class Column:
    """A recorded variable: ``instance.variable [unit]``."""

    instance: str
    variable: str
    type: str
    valueReference: int
    unit: str | None = None

    @property
    def name(self):
        """``instance.variable``."""
        return f"{self.instance}.{self.variable}"


@dataclass
class Plan:
    """The result of :func:`make_plan`.

    Attributes
    ----------
    instances : list of str
        Components in SSD declaration order.
    order : list of str
        Gauss-Seidel stepping order.
    loops : list of list of str
        Feedback loops (SCCs with more than one component or a self loop), in
        stepping order.
    refresh : dict
        Instance name -> instances whose algebraic outputs must be refreshed,
        in order, before its inputs are set.
    feedthrough_order : list of str
        Instances with connected algebraic outputs, in dependency order (used
        by Jacobi and after initialization).
    init_groups : list of list of str
        Initialization groups in order; a group of several is a loop.
    links, assignments, exchanges, slots, unconnected
        The resolved connections, parameter values, per-instance exchange
        arrays, the flat buffer layout ``[(instance, variable)]`` and the
        unconnected inputs.
    """

    instances: list
    order: list
    loops: list
    refresh: dict
    feedthrough_order: list
    init_groups: list
    links: list
    assignments: list
    exchanges: dict
    slots: list
    unconnected: list
    algorithm: str = "gauss-seidel"


# -- public functions --------------------------------------------------------

def make_plan(ssd, interfaces, *, algorithm="gauss-seidel", overrides=None):
    """Resolve a system into an exchange plan.

    Parameters
    ----------
    ssd : SystemStructure
        The system, as read by :func:`cosim.ssp.read_ssd`.
    interfaces : dict
        Component name -> :class:`FmuInterface`.
    algorithm : {"gauss-seidel", "jacobi", "jacobi-no-feedthrough"}, optional
        Only validated and stored here.
    overrides : dict, optional
        ``"instance.variable"`` -> value (a string is parsed by the variable's
        type).  None means no overrides.

    Returns
    -------
    Plan

    Raises
    ------
    SspError
        With every problem found.
    """
    problems = []
    if algorithm not in ALGORITHMS:
        problems.append(f"unknown algorithm {algorithm!r}; expected one of "
                        f"{', '.join(ALGORITHMS)}")
    missing = [c.name for c in ssd.components if c.name not in interfaces]
    if missing:
        raise SspError([f"no FMU interface for component {n!r}"
                        for n in missing])
    _check_connectors(ssd, interfaces, problems)
    links = _resolve_links(ssd, interfaces, problems)
    assignments = _resolve_parameters(ssd, interfaces, overrides or {},
                                      problems)
    names = [c.name for c in ssd.components]
    order, loops = _stepping_order(names, links, ssd.stepping_order)
    refresh, ft_order = _feedthrough(names, links, interfaces, problems)
    init_groups = _init_groups(names, links, interfaces, order)
    if problems:
        raise SspError(problems)
    unconnected = _unconnected(ssd, interfaces, links)
    slots, exchanges = _exchanges(names, links)
    return Plan(instances=names, order=order, loops=loops, refresh=refresh,
                feedthrough_order=ft_order, init_groups=init_groups,
                links=links, assignments=assignments, exchanges=exchanges,
                slots=slots, unconnected=unconnected, algorithm=algorithm)


def parse_override(text):
    """Split ``"instance.variable=value"`` into ``("instance.variable", value)``.

    Raises
    ------
    SspError
        If there is no ``=`` or no instance part.
    """
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or "." not in name or not name.split(".", 1)[0]:
        raise SspError([f"override {text!r} is not of the form "
                        "instance.variable=value"])
    return name, value.strip()


def unit_conversion(source_unit, target_unit):
    """Factor and offset converting a value from one unit to another.

    Parameters
    ----------
    source_unit, target_unit : Unit
        Units with SI exponents, factor and offset.

    Returns
    -------
    (float, float)
        ``(a, b)`` with ``v_target = a * v_source + b``.

    Raises
    ------
    ValueError
        If the units are not of the same dimension.
    """
    if _exps(source_unit) != _exps(target_unit):
        raise ValueError(f"unit {source_unit.name!r} cannot be converted to "
                         f"{target_unit.name!r}")
    a = source_unit.factor / target_unit.factor
    b = (source_unit.offset - target_unit.offset) / target_unit.factor
    return a, b


def select_columns(interfaces, patterns=None, names=None):
    """The recorded variables, in declaration order.

    Parameters
    ----------
    interfaces : dict
        Component name -> :class:`FmuInterface` (in declaration order).
    patterns : list of str, optional
        Glob patterns on ``instance.variable`` (``"plant.q*"``); None records
        every output of every instance.
    names : list of str, optional
        Restrict to these instances (default: all).

    Returns
    -------
    list of Column

    Raises
    ------
    SspError
        If a pattern matches no variable.
    """
    columns, used = [], set()
    for inst, itf in interfaces.items():
        if names is not None and inst not in names:
            continue
        for v in itf.variables.values():
            full = f"{inst}.{v.name}"
            if patterns is None:
                keep = v.causality == "output"
            else:
                hits = [p for p in patterns if fnmatch.fnmatchcase(full, p)]
                used.update(hits)
                keep = bool(hits)
            if keep and v.type != "Binary":
                columns.append(Column(inst, v.name, _FMI_TYPE[v.type],
                                      v.valueReference, v.unit))
    unused = [p for p in (patterns or ()) if p not in used]
    if unused:
        raise SspError([f"record pattern {p!r} matches no variable"
                        for p in unused])
    return columns


# -- connectors and connections ----------------------------------------------

def _check_connectors(ssd, interfaces, problems):
    for comp in ssd.components:
        itf = interfaces[comp.name]
        for con in comp.connectors:
            var = itf.variables.get(con.name)
            if var is None:
                problems.append(_unknown_variable(comp.name, con.name, itf,
                                                  "connector"))
                continue
            want = _CAUSALITY_OF_KIND.get(con.kind)
            if want and var.causality != want:
                problems.append(f"connector {comp.name}.{con.name} has kind "
                                f"{con.kind!r} but the FMU variable has "
                                f"causality {var.causality!r}")
            if con.type and _FMI_TYPE.get(con.type) != _FMI_TYPE[var.type]:
                problems.append(f"connector {comp.name}.{con.name} has type "
                                f"{con.type} but the FMU variable is "
                                f"{var.type}")


def _unknown_variable(inst, name, itf, what):
    known = ", ".join(itf.variables)
    return (f"{what} {inst}.{name}: FMU {itf.model_name!r} has no variable "
            f"{name!r} (its variables: {known})")


def _resolve_links(ssd, interfaces, problems):
    links = []
    for conn in ssd.connections:
        sv = interfaces[conn.start_element].variables.get(conn.start_connector)
        tv = interfaces[conn.end_element].variables.get(conn.end_connector)
        if sv is None or tv is None:
            continue  # reported by _check_connectors
        link = _link(ssd, interfaces, conn, sv, tv, problems)
        if link is not None:
            links.append(link)
    return links


def _link(ssd, interfaces, conn, sv, tv, problems):
    label = conn.label
    if sv.causality not in ("output", "calculatedParameter"):
        problems.append(f"connection {label}: source has causality "
                        f"{sv.causality!r}; expected output or "
                        "calculatedParameter")
        return None
    if tv.causality != "input":
        problems.append(f"connection {label}: target has causality "
                        f"{tv.causality!r}; expected input")
        return None
    typ = _FMI_TYPE[sv.type]
    if typ != _FMI_TYPE[tv.type]:
        problems.append(f"connection {label}: cannot connect {sv.type} to "
                        f"{tv.type}")
        return None
    link = Link(conn.start_element, sv.name, sv.valueReference,
                conn.end_element, tv.name, tv.valueReference, typ,
                label=label)
    try:
        _transform(ssd, interfaces, conn, sv, tv, link)
    except ValueError as e:
        problems.append(f"connection {label}: {e}")
        return None
    return link


def _transform(ssd, interfaces, conn, sv, tv, link):
    t = conn.transformation
    if link.type == "Real":
        a, b = 1.0, 0.0
        if not conn.suppress_unit_conversion:
            a, b = _connection_units(ssd, interfaces, conn, sv, tv)
        if t is not None:
            if t.kind != "linear":
                raise ValueError(f"a {t.kind} mapping cannot transform Real "
                                 "values")
            a, b = t.factor * a, t.factor * b + t.offset
        link.factor, link.offset = a, b
        return
    if t is None:
        return
    want = {"Boolean": "boolean", "Integer": ("integer", "enumeration")}
    if t.kind not in want.get(link.type, ()):
        raise ValueError(f"a {t.kind} transformation cannot be applied to "
                         f"{sv.type} values")
    if t.kind == "enumeration":
        link.mapping = _enum_mapping(t.mapping, sv, tv)
    else:
        link.mapping = dict(t.mapping)


def _enum_mapping(mapping, sv, tv):
    out = {}
    for s, d in mapping.items():
        if s not in (sv.items or {}) or d not in (tv.items or {}):
            raise ValueError(f"enumeration map entry {s!r} -> {d!r} names an "
                             "unknown item")
        out[sv.items[s]] = tv.items[d]
    return out


def _connection_units(ssd, interfaces, conn, sv, tv):
    su = _connector_unit(ssd, conn.start_element, conn.start_connector, sv)
    tu = _connector_unit(ssd, conn.end_element, conn.end_connector, tv)
    if not su or not tu or su == tu:
        return 1.0, 0.0
    us = _unit(su, ssd, interfaces[conn.start_element])
    ut = _unit(tu, ssd, interfaces[conn.end_element])
    if us is None or ut is None:
        raise ValueError(f"unit {su if us is None else tu!r} is not defined "
                         "in the SSD or the FMU")
    return unit_conversion(us, ut)


def _connector_unit(ssd, inst, name, var):
    con = ssd.component(inst).connector(name)
    return (con.unit if con is not None and con.unit else var.unit)


def _unit(name, ssd, itf, extra=None):
    for table in (extra or {}, ssd.units, itf.units):
        if name in table:
            return table[name]
    return None


def _exps(u):
    return {k: v for k, v in u.exponents.items() if v}


def _unconnected(ssd, interfaces, links):
    fed = {(lk.target, lk.target_variable) for lk in links}
    out = []
    for comp in ssd.components:
        itf = interfaces[comp.name]
        for name in itf.inputs():
            if (comp.name, name) not in fed:
                out.append((comp.name, name))
                start = itf.variables[name].start
                warnings.warn(f"input {comp.name}.{name} is not connected; "
                              f"it keeps its start value {start!r}",
                              CosimWarning, stacklevel=4)
    return out


# -- parameters ----------------------------------------------------------------

def _resolve_parameters(ssd, interfaces, overrides, problems):
    values = {}
    comps = {c.name: c for c in ssd.components}
    for comp in ssd.components:
        for b in comp.bindings:
            _apply_binding(b, comp.name, ssd, interfaces, values, problems)
    for b in ssd.bindings:
        _apply_binding(b, None, ssd, interfaces, values, problems)
    for full, raw in overrides.items():
        inst, _, name = full.partition(".")
        if inst not in comps:
            problems.append(f"override {full!r}: unknown component {inst!r} "
                            f"(components: {', '.join(comps)})")
            continue
        _assign(values, inst, name, None, raw, None, "override",
                ssd, interfaces[inst], problems)
    return list(values.values())


def _apply_binding(b, owner, ssd, interfaces, values, problems):
    by_name = {b.prefix + p.name: p for p in b.parameters}
    if b.mapping is not None:
        pairs = []
        for e in b.mapping:
            if e.source in by_name:
                pairs.append((e.target, by_name[e.source], e.transformation))
    else:
        pairs = [(n, p, None) for n, p in by_name.items()]
    for target, p, t in pairs:
        inst, name = owner, target
        if owner is None:
            inst, _, name = target.partition(".")
            if ssd.component(inst) is None or not name:
                problems.append(f"{p.origin}: parameter {target!r} names no "
                                "component of the system")
                continue
        value = _map_value(p.value, t)
        _assign(values, inst, name, p.type, value, p.unit,
                f"{p.origin} parameter {p.name!r}", ssd, interfaces[inst],
                problems, b.units)


def _map_value(value, t):
    if t is None:
        return value
    if t.kind == "linear":
        return t.factor * value + t.offset
    return t.mapping.get(value, value)


def _assign(values, inst, name, ptype, value, unit, origin, ssd, itf,
            problems, units=None):
    var = itf.variables.get(name)
    where = f"{origin} -> {inst}.{name}"
    if var is None:
        problems.append(_unknown_variable(inst, name, itf, origin))
        return
    if var.variability == "constant" or (
            var.causality not in ("parameter", "input")
            and var.initial not in ("exact", "approx")):
        problems.append(f"{where}: variable is {var.causality} "
                        f"({var.variability}, initial {var.initial}) and "
                        "cannot be set")
        return
    try:
        v = _coerce(var, ptype, value)
        if unit and var.unit and unit != var.unit:
            v = _convert_value(v, unit, var.unit, ssd, itf, units)
        _check_range(var, v)
    except ValueError as e:
        problems.append(f"{where}: {e}")
        return
    phase = "initialization" if var.causality == "input" else "instantiated"
    values[(inst, name)] = Assignment(inst, name, var.valueReference,
                                      _FMI_TYPE[var.type], v, phase, origin)


def _coerce(var, ptype, value):
    if isinstance(value, str) and ptype is None:
        return _parse_text(var, value)
    t = var.type
    if t == "Real" and ptype in ("Real", "Integer", None) and isinstance(
            value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if t == "Integer" and ptype in ("Integer", None) and isinstance(
            value, int) and not isinstance(value, bool):
        return value
    if t == "Boolean" and ptype in ("Boolean", None) and isinstance(value,
                                                                   bool):
        return value
    if t == "String" and ptype in ("String", None) and isinstance(value, str):
        return value
    if t == "Enumeration":
        if isinstance(value, str) and value in (var.items or {}):
            return var.items[value]
        if isinstance(value, int) and not isinstance(value, bool) and (
                value in (var.items or {}).values()):
            return value
    raise ValueError(f"a {ptype or type(value).__name__} value {value!r} "
                     f"does not fit the {t} variable")


def _parse_text(var, text):
    t = var.type
    try:
        if t == "Real":
            return float(text)
        if t == "Integer":
            return int(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a valid {t} value") from None
    if t == "Boolean":
        low = text.lower()
        if low in ("true", "1", "false", "0"):
            return low in ("true", "1")
        raise ValueError(f"{text!r} is not a valid Boolean value "
                         "(true, false, 1, 0)")
    if t == "Enumeration":
        if text in (var.items or {}):
            return var.items[text]
        try:
            return _coerce(var, "Integer", int(text))
        except ValueError:
            raise ValueError(f"{text!r} is not an item of the enumeration "
                             f"({', '.join(var.items or {})})") from None
    return text


def _convert_value(v, unit, var_unit, ssd, itf, units):
    us, ut = _unit(unit, ssd, itf, units), _unit(var_unit, ssd, itf, units)
    if us is None or ut is None:
        raise ValueError(f"unit {unit!r} or {var_unit!r} is not defined")
    a, b = unit_conversion(us, ut)
    return a * v + b


def _check_range(var, v):
    if var.type != "Real" and var.type != "Integer":
        return
    if var.type == "Real" and not math.isfinite(v):
        raise ValueError(f"value {v!r} is not finite")
    if var.min is not None and v < var.min:
        raise ValueError(f"value {v!r} is below the minimum {var.min!r}")
    if var.max is not None and v > var.max:
        raise ValueError(f"value {v!r} is above the maximum {var.max!r}")


# -- ordering -----------------------------------------------------------------

def _stepping_order(names, links, annotation):
    edges = {n: set() for n in names}
    for lk in links:
        edges[lk.source].add(lk.target)
    sccs = _ordered_sccs(names, edges)
    rank = {n: i for i, n in enumerate(annotation or ())}
    decl = {n: i for i, n in enumerate(names)}
    order, loops = [], []
    for scc in sccs:
        scc = sorted(scc, key=lambda n: (rank.get(n, len(rank)), decl[n]))
        order.extend(scc)
        if len(scc) > 1 or scc[0] in edges[scc[0]]:
            loops.append(scc)
    return order, loops


def _ordered_sccs(names, edges):
    """SCCs of the graph, topologically ordered, ties by declaration order."""
    comp_of = {}
    for i, scc in enumerate(_tarjan(names, edges)):
        for n in scc:
            comp_of[n] = i
    decl = {n: i for i, n in enumerate(names)}
    members = {}
    for n in names:
        members.setdefault(comp_of[n], []).append(n)
    succ = {c: set() for c in members}
    indeg = {c: 0 for c in members}
    for s, targets in edges.items():
        for t in targets:
            a, b = comp_of[s], comp_of[t]
            if a != b and b not in succ[a]:
                succ[a].add(b)
                indeg[b] += 1
    ready = sorted((c for c in members if indeg[c] == 0),
                   key=lambda c: min(decl[n] for n in members[c]))
    out = []
    while ready:
        c = ready.pop(0)
        out.append(members[c])
        for d in succ[c]:
            indeg[d] -= 1
            if indeg[d] == 0:
                ready.append(d)
        ready.sort(key=lambda c: min(decl[n] for n in members[c]))
    return out


def _tarjan(nodes, edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ()), key=str):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            out.append(scc)

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def _feedthrough(names, links, interfaces, problems):
    """Refresh lists for algebraic outputs; detect algebraic loops."""
    into = {}
    for lk in links:
        into.setdefault(lk.target, []).append(lk)
    df = {}  # instance -> connected outputs with direct feedthrough
    for lk in links:
        itf = interfaces[lk.source]
        if itf.depends(lk.source_variable):
            df.setdefault(lk.source, set()).add(lk.source_variable)
    # instance-level DF graph: S -> T when a DF output of T depends on an
    # input of T fed by a DF output of S
    dep = {n: [] for n in names}
    nodes = [(lk.source, lk.source_variable) for lk in links]
    var_edges = {}
    for lk in links:
        itf = interfaces[lk.target]
        for out in df.get(lk.target, ()):
            if lk.target_variable in itf.depends(out) and (
                    lk.source_variable in df.get(lk.source, ())):
                var_edges.setdefault((lk.source, lk.source_variable),
                                     set()).add((lk.target, out))
                if lk.source not in dep[lk.target]:
                    dep[lk.target].append(lk.source)
    for scc in _tarjan(sorted(set(nodes) | {n for v in var_edges.values()
                                             for n in v}), var_edges):
        if len(scc) > 1 or scc[0] in var_edges.get(scc[0], ()):
            chain = " -> ".join(f"{i}.{v}" for i, v in reversed(scc))
            problems.append(f"algebraic loop through direct feedthrough: "
                            f"{chain}; break it with a delay or declare "
                            "the outputs without dependencies")
    if problems:
        return {}, []
    refresh = {}
    for n in names:
        seq = []
        for lk in into.get(n, ()):
            if lk.source_variable in df.get(lk.source, ()):
                _chain(lk.source, dep, seq)
        refresh[n] = seq
    ft_order = []
    for n in names:
        if n in df:
            _chain(n, dep, ft_order)
    return refresh, ft_order


def _chain(inst, dep, seq):
    for d in dep[inst]:
        if d != inst:
            _chain(d, dep, seq)
    if inst not in seq:
        seq.append(inst)


def _init_groups(names, links, interfaces, order):
    edges = {n: set() for n in names}
    for lk in links:
        itf = interfaces[lk.target]
        for out, v in itf.variables.items():
            if v.causality == "output" and (
                    lk.target_variable in itf.depends(out, initial=True)):
                edges[lk.source].add(lk.target)
    groups = []
    pos = {n: i for i, n in enumerate(order)}
    for scc in _ordered_sccs(names, edges):
        groups.append(sorted(scc, key=pos.get))
    return groups


# -- exchange arrays ----------------------------------------------------------

def _exchanges(names, links):
    slots, slot_of = [], {}
    outs = {n: [] for n in names}
    for lk in links:
        if lk.type == "Real" and (lk.source, lk.source_variable) not in [
                (n, v) for n, v, _ in outs[lk.source]]:
            outs[lk.source].append((lk.source, lk.source_variable,
                                    lk.source_vr))
    exchanges = {}
    for n in names:
        start = len(slots)
        for inst, var, vr in outs[n]:
            slot_of[(inst, var)] = len(slots)
            slots.append((inst, var))
        exchanges[n] = Exchange(n, out_vrs=tuple(v for _, _, v in outs[n]),
                                out_start=start)
    for n in names:
        real = [lk for lk in links if lk.target == n and lk.type == "Real"]
        other = tuple(lk for lk in links if lk.target == n
                      and lk.type != "Real")
        other_out = []
        for lk in links:
            key = (lk.source_variable, lk.source_vr, lk.type)
            if lk.source == n and lk.type != "Real" and key not in other_out:
                other_out.append(key)
        ex = exchanges[n]
        ex.in_vrs = tuple(lk.target_vr for lk in real)
        ex.in_slots = tuple(slot_of[(lk.source, lk.source_variable)]
                            for lk in real)
        ex.in_factor = tuple(lk.factor for lk in real)
        ex.in_offset = tuple(lk.offset for lk in real)
        ex.other_in = other
        ex.other_out = tuple(other_out)
    return slots, exchanges
