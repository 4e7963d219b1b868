"""Parameter tuning of any SSP system on Optuna, its trials on the sweep engine: ``cosim tune``.

A tuning spec (TOML in the style of the sweep spec; schema in ``docs/tune.md``
and :func:`load_spec`) names the system(s), the parameters with their ranges
(log-scale where asked) or choices, one or two run metrics to minimise, the
constraints on others (``"rms_q1_mm <= reference"``: no worse than the
reference run), a trial budget per system, a seed and the run settings.

How a study goes (:func:`tune`):

* the spec is checked against every system before any run (the sweep's
  checks, :func:`prosthesis_rig_cosim.sweeps.check_systems`: each range's ends and each
  choice go through the master's planning; errors name the spec's line);
* one Optuna study per system, kept in a database (an SQLite file
  ``study.db`` in the output folder, or any SQLAlchemy URL): the study is
  ``<study>/<system stem>``; NSGA-II for two objectives, TPE for one (or
  the spec's ``sampler``), seeded; the constraints are Optuna's
  (``Trial.set_constraint``: NSGA-II's constrained domination, TPE's
  feasibility), a failed run a FAIL trial;
* the reference run first, once per system, the trials beside it: the system
  with its own values of the tuned parameters (the reference point of the
  front; constraints may name it, so a trial that ends before it is told after
  it); kept in the study, so a resumed study does not run it again;
* the trials through Optuna's ask-and-tell interface on an
  :class:`~prosthesis_rig_cosim.sweeps.Engine` (a local dask cluster, an existing scheduler,
  or in sequence): one trial more in flight than the cluster has threads (one
  in sequence), a new one asked each time one is told.  A run that fails or diverges, or gives a
  non-finite objective, is a FAIL trial with its message;
* ``--resume`` continues a study: finished trials (complete or failed) keep
  their numbers and are never run again; trials left RUNNING by a process that
  died (kill -9, a crash) are marked failed with ``outcome = "interrupted"``
  and their parameters asked again as new trials (a trial killed before all
  its parameters were drawn ran nothing and is not repeated); interrupted
  trials do not count against the budget.  One process per study: a lock file in the output
  folder refuses a second one.

Outputs (:func:`write_outputs`): ``trials.csv`` (every trial and the
reference: parameters, metrics, status, wall time), ``front.csv`` (the
feasible non-dominated trials and the reference), ``front.png`` and, per
front point, ``sets/<system>_trial_<n>.ssv`` that ``cosim run
--parameter-set`` takes (the ``--set`` line is in ``front.csv``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import CosimError
from .sweeps import (FIXED_COLUMNS, Engine, RunSettings, RunSpec, SpecError, ValueCheck,
                     add_engine_options, check_systems, command_signals, failer, parse_integer,
                     parse_names, parse_settings, parse_systems, prepare_systems, read_toml,
                     warn_once, write_table)

__all__ = ["Range", "Constraint", "TuneSystem", "TuneSpec", "TuneResult", "load_spec", "tune",
           "validate", "trial_rows", "write_outputs", "pareto_front", "ReferenceRunFailed",
           "register", "TRIALS_NAME", "FRONT_NAME",
           "FIGURE_NAME", "STORAGE_NAME"]

TRIALS_NAME, FRONT_NAME, FIGURE_NAME, STORAGE_NAME = "trials.csv", "front.csv", "front.png", "study.db"
_SAMPLERS = ("tpe", "nsga2", "random")
_TOP_KEYS = {"system", "systems", "objectives", "constraints", "trials", "seed", "sampler",
             "population", "reference", "start_at_reference", "study", "record", "run",
             "parameters"}
_CONSTRAINT = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*(<=|>=)\s*(?:([-+0-9.eE]+)\s*\*\s*)?"
                         r"(reference|[-+0-9.eE]+)\s*$")
#: Trial outcomes (the user attribute ``outcome``) that count against the budget.
_FINISHED = ("ok", "failed")


class ReferenceRunFailed(CosimError):
    """The run of a system with its own parameter values failed: there is no reference point."""


# ---------------------------------------------------------------------------
# The spec
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """One tuned ``instance.variable``: a float range (``log``: sampled on a log scale) or choices."""

    name: str
    line: int
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple | None = None

    @property
    def checked_values(self) -> tuple:
        """What the spec check plans with: both ends of the range, or every choice."""
        return self.choices if self.choices is not None else (self.low, self.high)


@dataclass(frozen=True)
class Constraint:
    """``metric <= bound`` or ``metric >= bound``; the bound is a number or ``factor * reference``."""

    metric: str
    op: str
    bound: float
    relative: bool
    text: str

    def limit(self, reference: dict) -> float:
        """The bound's value (the reference run's metric times the factor, when relative)."""
        return self.bound * float(reference[self.metric]) if self.relative else self.bound

    def violation(self, metrics: dict, reference: dict) -> float:
        """Optuna's constraint value: <= 0 when satisfied (the margin by which it is not, else)."""
        value, limit = float(metrics[self.metric]), self.limit(reference)
        return value - limit if self.op == "<=" else limit - value


@dataclass
class TuneSystem:
    """One system of a tuning spec and the parameters tuned on it."""

    label: str
    path: Path
    parameters: list

    @property
    def stem(self) -> str:
        """The system's file stem: its name in study names, tables and sets."""
        return Path(self.label).stem


@dataclass
class TuneSpec:
    """A parsed tuning spec (:func:`load_spec`)."""

    path: Path
    systems: list
    objectives: tuple
    trials: int
    constraints: tuple = ()
    seed: int = 0
    sampler: str = "tpe"
    population: int = 20
    reference: str | None = "reference"
    start_at_reference: bool = False
    """The reference point is the study's first trial (the search starts from the system's own values)."""
    study: str = ""
    settings: RunSettings = field(default_factory=RunSettings)
    lines: dict = field(default_factory=dict)

    def where(self, key: str) -> str:
        """``"spec.toml:LINE"`` of a key (the file alone when unknown)."""
        line = self.lines.get(key)
        return f"{self.path}:{line}" if line else str(self.path)

    @property
    def metrics(self) -> tuple:
        """The metrics a trial needs: the objectives, then the constrained ones."""
        return tuple(dict.fromkeys(self.objectives + tuple(c.metric for c in self.constraints)))


def load_spec(path) -> TuneSpec:
    """Read and check a tuning spec (TOML).

    Top level: ``system`` or ``systems`` (paths relative to the spec file),
    ``objectives`` (one or two metric names, minimised), ``constraints``
    (``"metric <= 1.64"``, ``"metric >= ..."``, ``"metric <= reference"`` or
    ``"metric <= 1.1 * reference"``), ``trials`` (per system), ``seed``
    (default 0), ``sampler`` (``"tpe"``, default for one objective,
    ``"nsga2"``, default for two, or ``"random"``), ``population`` (NSGA-II's,
    default 20), ``reference`` (the label of the run with the system's own
    values, default ``"reference"``; ``false``: none), ``start_at_reference``
    (true: the system's own values are the first trial, default false), ``study`` (the study's
    name, default the spec's stem), ``record``; table ``[run]`` as in a sweep;
    table ``[parameters]``: ``"instance.variable" = { range = [low, high] }``
    (``log = true`` for a log scale) or ``[choice, ...]``, for every system,
    and sub-tables ``[parameters.<system stem>]`` with that system's own.

    Raises
    ------
    SpecError
        ``"FILE:LINE: ..."`` for a malformed file or an invalid entry.
    """
    path = Path(path)
    data, lines = read_toml(path, "tuning spec")
    fail = failer(path, lines)
    for key in data:
        if key not in _TOP_KEYS:
            fail(key, f"unknown key {key!r} (known: {', '.join(sorted(_TOP_KEYS))})")
    objectives = parse_names(data, "objectives", fail)
    if not objectives or len(objectives) > 2 or len(set(objectives)) != len(objectives):
        fail("objectives", "objectives must list one or two different metrics to minimise")
    if "trials" not in data:
        fail("trials", "give trials = N, the trial budget per system")
    spec = TuneSpec(path=path, systems=[], objectives=objectives, lines=lines,
                    trials=parse_integer(data, "trials", None, fail),
                    seed=parse_integer(data, "seed", 0, fail, minimum=0),
                    population=parse_integer(data, "population", 20, fail, minimum=2),
                    study=_text_value(data, "study", path.stem, fail))
    spec.sampler = _sampler(data, len(objectives), fail)
    spec.reference = _reference(data, fail)
    spec.start_at_reference = _flag(data, "start_at_reference", fail)
    spec.constraints = _constraints(data, spec.reference, fail)
    spec.settings = parse_settings(data.get("run", {}), parse_names(data, "record", fail), fail)
    spec.systems = _systems(data, path, lines, fail)
    return spec


def _text_value(data, key, default, fail):
    value = data.get(key, default)
    if not isinstance(value, str) or not value:
        fail(key, f"{key} must be a non-empty string; got {value!r}")
    return value


def _flag(data, key, fail):
    value = data.get(key, False)
    if not isinstance(value, bool):
        fail(key, f"{key} must be true or false; got {value!r}")
    return value


def _sampler(data, objectives, fail):
    default = "nsga2" if objectives == 2 else "tpe"
    sampler = data.get("sampler", default)
    if sampler not in _SAMPLERS:
        fail("sampler", f"sampler must be one of {', '.join(_SAMPLERS)}; got {sampler!r}")
    if "population" in data and sampler != "nsga2":
        fail("population", "population applies to sampler = \"nsga2\" only")
    return sampler


def _reference(data, fail):
    value = data.get("reference", "reference")
    if value is False:
        return None
    if not isinstance(value, str) or not value:
        fail("reference", f"reference must be a label (a string) or false; got {value!r}")
    return value


def _constraints(data, reference, fail):
    items = parse_names(data, "constraints", fail) or ()
    out = []
    for text in items:
        found = _CONSTRAINT.match(text)
        if not found:
            fail("constraints", f"constraint {text!r} is not of the form \"metric <= number\", "
                 f"\"metric >= number\" or \"metric <= [factor *] reference\"")
        metric, op, factor, bound = found.groups()
        relative = bound == "reference"
        if relative and reference is None:
            fail("constraints", f"constraint {text!r} names the reference, but reference = false")
        try:
            number = float(factor or 1.0) if relative else float(bound)
            if factor and not relative:
                raise ValueError
        except ValueError:
            fail("constraints", f"constraint {text!r}: {factor or bound!r} is not a number")
        if not math.isfinite(number):
            fail("constraints", f"constraint {text!r}: the bound must be finite")
        out.append(Constraint(metric, op, number, relative, text.strip()))
    return tuple(out)


def _systems(data, path, lines, fail):
    systems = [TuneSystem(label, resolved, []) for label, resolved in parse_systems(data, path, fail)]
    stems = {s.stem: s for s in systems}
    if len(stems) != len(systems):
        fail("systems" if "systems" in data else "system", "two systems have the same file stem")
    table = data.get("parameters", {})
    if not isinstance(table, dict):
        fail("parameters", "parameters must be a table of \"instance.variable\" = ranges")
    shared = []
    for name, value in table.items():
        if isinstance(value, dict) and name in stems:
            stems[name].parameters.extend(_ranges(value, f"parameters.{name}", lines, fail))
        elif isinstance(value, dict) and "." not in name:
            fail(f"parameters.{name}", f"[parameters.{name}] names no system of the spec (their "
                 f"stems: {', '.join(stems)}); a parameter is \"instance.variable\"")
        else:
            shared.extend(_ranges({name: value}, "parameters", lines, fail))
    for system in systems:
        system.parameters[:0] = shared
        if not system.parameters:
            fail("parameters", f"nothing to tune in system {system.label!r}: give [parameters]")
    return systems


def _ranges(table, prefix, lines, fail):
    out = []
    for name, value in table.items():
        key = f"{prefix}.{name}"
        instance, dot, variable = name.partition(".")
        if not (instance and dot and variable):
            fail(key, f"parameter {name!r} is not of the form \"instance.variable\"")
        out.append(_range(name, value, key, lines.get(key, 0), fail))
    return out


def _range(name, value, key, line, fail):
    if isinstance(value, list):
        if not value or not all(isinstance(v, (int, float, bool, str)) for v in value):
            fail(key, f"{name}: a list of choices must be non-empty, of numbers, booleans or "
                 f"strings")
        return Range(name, line, choices=tuple(value))
    if not isinstance(value, dict) or "range" not in value or set(value) - {"range", "log"}:
        fail(key, f"{name}: give {{ range = [low, high] }} (with log = true for a log scale) "
             f"or a list of choices")
    bounds, log = value["range"], value.get("log", False)
    if not isinstance(log, bool):
        fail(key, f"{name}: log must be true or false; got {log!r}")
    if (not isinstance(bounds, list) or len(bounds) != 2 or not all(
            isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
            for b in bounds) or not bounds[0] < bounds[1]):
        fail(key, f"{name}: range takes [low, high], finite numbers with low < high; got "
             f"{bounds!r}")
    if log and bounds[0] <= 0:
        fail(key, f"{name}: a log-scale range needs low > 0; got {bounds[0]!r}")
    return Range(name, line, float(bounds[0]), float(bounds[1]), log)


def validate(spec: TuneSpec, systems=None) -> list[dict]:
    """Check every range's ends and every choice against its system; the systems' own values.

    Returns, per system, ``{instance.variable: value}`` of its tuned
    parameters without overrides (the reference point's parameters).

    Raises
    ------
    SpecError
    """
    paths = systems or [s.path for s in spec.systems]
    checks = [(s.label, path, [ValueCheck(r.name, r.line, r.checked_values) for r in s.parameters])
              for s, path in zip(spec.systems, paths)]
    names = sorted({r.name for s in spec.systems for r in s.parameters})
    own = check_systems(spec, checks, names)
    if spec.start_at_reference:
        for system, values in zip(spec.systems, own):
            _check_start(spec, system, values)
    return own


def _check_start(spec: TuneSpec, system: TuneSystem, values: dict) -> None:
    """A first trial at the system's own values needs each of them inside its range or choices."""
    for r in system.parameters:
        value = values[r.name]
        inside = value in r.choices if r.choices is not None else (
            isinstance(value, (int, float)) and r.low <= value <= r.high)
        if not inside:
            allowed = list(r.choices) if r.choices is not None else f"[{r.low!r}, {r.high!r}]"
            raise SpecError(f"{spec.where('start_at_reference')}: system {system.label!r} has "
                            f"{r.name} = {value!r}, outside its range {allowed} "
                            f"(line {r.line}): the first trial cannot start there")


# ---------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------

@dataclass
class TuneResult:
    """The outcome of :func:`tune`: every trial of every system, the front and the files."""

    trials: list
    front: list
    table: Path
    front_table: Path
    figure: Path | None
    sets: list
    storage: str
    ran: int
    wall_time: float

    @property
    def failed(self) -> list:
        """Trials whose run failed (not the interrupted ones)."""
        return [t for t in self.trials if t["status"] == "failed"]


def tune(spec, *, output_dir=None, storage: str | None = None, scheduler: str | None = None,
         workers: int | None = None, sequential: bool = False, resume: bool = False,
         progress=None, systems=None) -> TuneResult:
    """Run a tuning spec's study and write its outputs (see the module docstring).

    Parameters
    ----------
    spec : path or TuneSpec
    output_dir : path, optional
        Default ``results/<spec stem>``.
    storage : str, optional
        SQLAlchemy URL of the study's database (default: ``sqlite:///`` the
        output folder's ``study.db``).
    scheduler, workers, sequential
        Where the runs go (:class:`~prosthesis_rig_cosim.sweeps.Engine`).
    resume : bool, optional
        Continue the study in the storage (else an existing study is an error).
    progress : callable, optional
        ``progress(done, total, row)`` after each finished trial (``row`` as
        in ``trials.csv``).
    systems : list of Path, optional
        Paths to run instead of the spec's (same order), e.g. built copies.

    Raises
    ------
    SpecError
        Before any run (and when a reference run lacks an objective's metric).
    ValueError
        The study exists and `resume` is False, or another process holds it.
    ReferenceRunFailed
        A reference run failed.
    """
    import optuna

    began = _time.perf_counter()
    spec = spec if isinstance(spec, TuneSpec) else load_spec(spec)
    if systems:
        spec = replace(spec, systems=[replace(s, path=Path(p)) for s, p in zip(spec.systems, systems)])
    own = validate(spec)
    _load_plotting()
    out = Path(output_dir) if output_dir else Path("results") / spec.path.stem
    out.mkdir(parents=True, exist_ok=True)
    url = storage or f"sqlite:///{(out / STORAGE_NAME).resolve()}"
    archives = {str(s.path): s.path.read_bytes() for s in spec.systems
                if s.path.is_file() and s.path.suffix == ".ssp"}
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with _folder_lock(out), Engine(scheduler=scheduler, workers=workers,
                                   sequential=sequential) as engine:
        studies = _studies(spec, url, resume, own)
        search = _Search(spec, studies, own, progress)
        try:
            with engine.stream(archives) as stream:
                # on a cluster one run more than its threads: the next is queued while
                # Optuna's tell and ask of a finished one run here (about 0.27 s a trial on
                # SQLite, measured on 2 cores), so no worker waits for them
                search.run(stream, engine.slots + (engine.client is not None))
        finally:
            search.abandon()
            result = write_outputs(spec, studies, out)
    return replace(result, storage=url, ran=search.ran, wall_time=_time.perf_counter() - began)


@contextlib.contextmanager
def _folder_lock(folder: Path):
    """The output folder's lock of ``cosim run`` and ``cosim sweep``, for the study's time."""
    from .results import FolderLock
    lock = FolderLock(folder, hint="choose another --output-dir, or wait for it")
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


def _studies(spec: TuneSpec, url: str, resume: bool, own: list) -> dict:
    """``{system stem: optuna Study}``, created (with the system's own values, `own`, as the
    first trial when the spec starts at the reference), or loaded and recovered when resuming."""
    import optuna
    from optuna.storages import RDBStorage
    storage = RDBStorage(url)
    existing = {s.study_name for s in optuna.get_all_study_summaries(storage)}
    studies = {}
    for index, system in enumerate(spec.systems):
        name = f"{spec.study}/{system.stem}"
        if name in existing and not resume:
            raise ValueError(f"the study {name!r} exists in {url}: --resume continues it, or "
                             f"give another --output-dir or --storage")
        directions = ["minimize"] * len(spec.objectives)
        study = optuna.create_study(storage=storage, study_name=name, directions=directions,
                                    load_if_exists=True)
        _check_same_spec(study, spec, system, name)
        if spec.start_at_reference and not study.trials:
            study.enqueue_trial({r.name: own[index][r.name] for r in system.parameters},
                                skip_if_exists=True)
        _recover(study)
        study.sampler = _make_sampler(spec, spec.seed + index + len(study.trials))
        studies[system.stem] = study
    return studies


def _check_same_spec(study, spec, system, name) -> None:
    """A resumed study must tune the same parameters for the same objectives."""
    signature = {"objectives": list(spec.objectives),
                 "parameters": [r.name for r in system.parameters]}
    known = study.user_attrs.get("signature")
    if known is None:
        study.set_user_attr("signature", signature)
    elif known != signature:
        raise ValueError(f"the study {name!r} tunes {known['parameters']} for "
                         f"{known['objectives']}; the spec {spec.path} has {signature['parameters']}"
                         f" for {signature['objectives']}: give another --output-dir or --storage")


def _recover(study) -> None:
    """Trials left RUNNING by a process that died: failed as interrupted, their point asked again."""
    from optuna.trial import TrialState
    storage = study._storage
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        storage.set_trial_user_attr(trial._trial_id, "outcome", "interrupted")
        storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        _ask_again(study, trial)


def _ask_again(study, trial) -> None:
    """Queue an interrupted trial's point as a new trial, when it had one.

    A process killed between Optuna's ``ask`` and the last ``suggest`` leaves a
    trial without all its parameters; no run was started for it, so there is no
    point to repeat and the sampler draws the next one afresh.
    """
    names = study.user_attrs.get("signature", {}).get("parameters", [])
    if trial.params and all(name in trial.params for name in names):
        study.enqueue_trial(trial.params, user_attrs={"asked_again_from": trial.number})


def _make_sampler(spec: TuneSpec, seed: int):
    """The spec's sampler, seeded (the constraints reach it as the trials' own, see :meth:`_Search.tell`).

    A resumed study's sampler is seeded with the seed plus the trials already
    there, so it does not draw the first points of the study again.
    """
    import optuna
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(population_size=spec.population, seed=seed)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True)


class _Search:
    """Ask, run and tell: the trials of every system's study on one run stream."""

    def __init__(self, spec: TuneSpec, studies: dict, own: list, progress):
        self.spec, self.studies, self.progress = spec, studies, progress
        self.systems = {s.stem: s for s in spec.systems}
        self.own = dict(zip(self.systems, own))
        self.in_flight = {}
        self.ran, self.seen_warnings = 0, set()
        self.checked = set()

    def _run(self, system: TuneSystem, name: str, parameters: dict) -> RunSpec:
        return RunSpec(0, name, str(system.path), system.label, tuple(parameters.items()), 0,
                       self.spec.settings)

    def run(self, stream, depth: int) -> None:
        """The reference runs and the trials, `depth` runs in flight, until every study has
        its budget of finished trials.

        A system's reference run (when its study has none yet) goes first; its trials run
        beside it, and a trial that ends before it waits for it to be told (constraints
        may name the reference).
        """
        waiting = self._submit_references(stream)
        held = []
        done = {stem: _count_finished(study) for stem, study in self.studies.items()}
        total = sum(self.spec.trials for _ in self.studies)
        finished = sum(min(n, self.spec.trials) for n in done.values())
        while True:
            while len(self.in_flight) + len(waiting) < depth:
                stem = self._next_system(done)
                if stem is None:
                    break
                self._ask(stream, stem)
            if not self.in_flight and not waiting:
                return
            row = stream.next_row()
            if row["run"] in waiting.values():
                stem = self._store_reference(row)
                del waiting[stem]
                ready = [r for r in held if self.in_flight[r["run"]][0] == stem]
                held = [r for r in held if r not in ready]
            elif self.in_flight[row["run"]][0] in waiting:
                held.append(row)
                continue
            else:
                ready = [row]
            for r in ready:
                done[self.tell(r)] += 1
                finished += 1
                self.ran += 1
                if self.progress:
                    self.progress(finished, total, r)

    def _submit_references(self, stream) -> dict:
        """Submit the reference run of each system whose study has none; ``{stem: run name}``."""
        if self.spec.reference is None:
            return {}
        names = {}
        for stem, system in self.systems.items():
            if "reference" not in self.studies[stem].user_attrs:
                names[stem] = f"{stem}-reference"
                stream.submit(self._run(system, names[stem], {}))
        return names

    def _store_reference(self, row: dict) -> str:
        """Keep a reference run's result in its study; its system's stem."""
        stem = row["run"].rsplit("-", 1)[0]
        self._warn(row)
        if row["status"] != "ok":
            raise ReferenceRunFailed(f"the reference run of system {self.systems[stem].label!r} "
                                     f"(its own parameter values) failed: {row['error']}")
        self._check_metrics(stem, row)
        self.studies[stem].set_user_attr("reference", {
            "metrics": _metrics(row), "parameters": self.own[stem],
            "wall_time_s": row["wall_time_s"], "worker": row["worker"]})
        return stem

    def _check_metrics(self, stem: str, row: dict) -> None:
        """Every objective and constrained metric is one the system's runs produce."""
        if stem in self.checked:
            return
        for metric in self.spec.metrics:
            if metric not in row:
                key = "objectives" if metric in self.spec.objectives else "constraints"
                produced = ", ".join(sorted(_metrics(row)))
                raise SpecError(f"{self.spec.where(key)}: system {self.systems[stem].label!r} "
                                f"has no run metric {metric!r} (its runs give: {produced})")
        self.checked.add(stem)

    def _next_system(self, done: dict):
        """The system with the fewest trials finished or in flight, among those below budget."""
        flying = {stem: 0 for stem in self.studies}
        for stem, _ in self.in_flight.values():
            flying[stem] += 1
        open_ = [stem for stem in self.studies if done[stem] + flying[stem] < self.spec.trials]
        return min(open_, key=lambda s: done[s] + flying[s]) if open_ else None

    def _ask(self, stream, stem: str) -> None:
        study, system = self.studies[stem], self.systems[stem]
        trial = study.ask()
        values = {r.name: _suggest(trial, r) for r in system.parameters}
        run = self._run(system, f"{stem}-trial_{trial.number:04d}", values)
        self.in_flight[run.name] = (stem, trial)
        stream.submit(run)

    def tell(self, row: dict) -> str:
        """Tell the trial of `row` its outcome; its system's stem.  Fills the row's trial fields."""
        from optuna.trial import TrialState
        stem, trial = self.in_flight.pop(row["run"])
        study = self.studies[stem]
        self._warn(row)
        metrics = _metrics(row)
        if row["status"] == "ok":
            self._check_metrics(stem, row)
        error = row.get("error", "") if row["status"] != "ok" else _bad_objective(
            metrics, self.spec.objectives)
        for key, value in (("metrics", metrics), ("wall_time_s", _finite_or_none(row["wall_time_s"])),
                           ("worker", row["worker"]), ("error", error),
                           ("outcome", "failed" if error else "ok")):
            trial.set_user_attr(key, value)
        if error:
            study.tell(trial, state=TrialState.FAIL)
        else:
            # Optuna's constraints (Trial.set_constraint): NSGA-II's constrained domination,
            # TPE's feasibility; a value <= 0 is satisfied
            reference = study.user_attrs.get("reference", {}).get("metrics", {})
            for constraint in self.spec.constraints:
                trial.set_constraint(constraint.text, constraint.violation(metrics, reference))
            study.tell(trial, [float(metrics[o]) for o in self.spec.objectives])
        row.update(system=stem, trial=trial.number, status="failed" if error else "ok", error=error)
        return stem

    def abandon(self) -> None:
        """Trials still in flight (Ctrl-C, an error): failed as interrupted, asked again on resume."""
        from optuna.trial import TrialState
        for stem, trial in self.in_flight.values():
            study = self.studies[stem]
            trial.set_user_attr("outcome", "interrupted")
            study.tell(trial, state=TrialState.FAIL)
            _ask_again(study, trial)
        self.in_flight.clear()

    def _warn(self, row: dict) -> None:
        warn_once(row.pop("_warnings", []), self.seen_warnings)


def _suggest(trial, r: Range):
    if r.choices is not None:
        return trial.suggest_categorical(r.name, list(r.choices))
    return trial.suggest_float(r.name, r.low, r.high, log=r.log)


def _metrics(row: dict) -> dict:
    """The run metrics of a sweep row: not a fixed column, not private, not a parameter
    (``instance.variable``, with a dot)."""
    return {k: v for k, v in row.items()
            if k not in FIXED_COLUMNS and not k.startswith("_") and "." not in k
            and isinstance(v, (int, float, str, bool))}


def _bad_objective(metrics: dict, objectives) -> str:
    """Why a run that succeeded still cannot be told (an objective missing or not finite), or ""."""
    for name in objectives:
        value = metrics.get(name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            return f"the objective {name} is {value!r}, not a finite number"
    return ""


def _finite_or_none(value):
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None


def _count_finished(study) -> int:
    """Trials that count against the budget: complete, or failed by their run (not interrupted)."""
    from optuna.trial import TrialState
    return sum(1 for t in study.get_trials(deepcopy=False,
                                           states=(TrialState.COMPLETE, TrialState.FAIL))
               if t.user_attrs.get("outcome") in _FINISHED)


# ---------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------

def trial_rows(spec: TuneSpec, studies: dict) -> list[dict]:
    """One row per trial of every study (and per reference run): the table's rows."""
    from optuna.trial import TrialState
    rows = []
    for system in spec.systems:
        study = studies[system.stem]
        reference = study.user_attrs.get("reference")
        if reference:
            rows.append({"system": system.stem, "trial": "reference", "status": "ok",
                         "label": spec.reference, **reference["parameters"],
                         **reference["metrics"], "wall_time_s": reference["wall_time_s"],
                         "worker": reference["worker"], "error": ""})
        for t in study.get_trials(deepcopy=False):
            if t.state == TrialState.WAITING:
                continue
            status = t.user_attrs.get("outcome", "running" if t.state == TrialState.RUNNING
                                      else t.state.name.lower())
            rows.append({"system": system.stem, "trial": t.number, "status": status, **t.params,
                         **t.user_attrs.get("metrics", {}),
                         "wall_time_s": t.user_attrs.get("wall_time_s"),
                         "worker": t.user_attrs.get("worker", ""),
                         "error": t.user_attrs.get("error", ""),
                         "feasible": _feasible(t) if status == "ok" else ""})
    return rows


def _feasible(trial) -> bool:
    return all(c <= 0.0 for c in trial.constraints.values())


def pareto_front(rows: list, objectives) -> list:
    """The feasible ok rows no other such row dominates (all objectives <=, one <), by objective 1."""
    ok = [r for r in rows if r["trial"] != "reference" and r["status"] == "ok" and r["feasible"]]
    points = [tuple(float(r[o]) for o in objectives) for r in ok]

    def dominated(p):
        return any(all(a <= b for a, b in zip(q, p)) and q != p for q in points)

    front = [r for r, p in zip(ok, points) if not dominated(p)]
    unique = {tuple(float(r[o]) for o in objectives): r for r in reversed(front)}
    return sorted(unique.values(), key=lambda r: [float(r[o]) for o in objectives])


def write_outputs(spec: TuneSpec, studies: dict, out: Path) -> TuneResult:
    """Write ``trials.csv``, ``front.csv``, ``front.png`` and ``sets/``; the result (no run counts)."""
    rows = trial_rows(spec, studies)
    params = list(dict.fromkeys(r.name for s in spec.systems for r in s.parameters))
    metrics = sorted({k for r in rows for k in r} - set(params) - set(_TRIAL_COLUMNS)
                     - set(spec.metrics) - {"label", "feasible"})
    leading = ["system", "trial", "status", "feasible", *params, *spec.metrics]
    table = out / TRIALS_NAME
    write_table(table, _numbered(rows), leading + metrics + ["wall_time_s", "worker", "error"])
    front, sets = [], []
    for system in spec.systems:
        mine = [r for r in rows if r["system"] == system.stem]
        points = pareto_front(mine, spec.objectives)
        for row in points:
            ssv = _write_set(out, system, row)
            sets.append(ssv)
            front.append(dict(row, point=f"trial {row['trial']}", ssv=str(ssv),
                              command=_command_line(system, row)))
        reference = next((r for r in mine if r["trial"] == "reference"), None)
        if reference:
            front.append(dict(reference, point=spec.reference,
                              command=f"cosim run {system.path}", ssv=""))
    front_table = out / FRONT_NAME
    front_columns = ["system", "point", *spec.metrics, *params, "ssv", "command"]
    write_table(front_table, _numbered(front), front_columns)
    figure = _plot(spec, rows, front, out / FIGURE_NAME)
    return TuneResult(rows, front, table, front_table, figure, sets, "", 0, 0.0)


_TRIAL_COLUMNS = ("system", "trial", "status", "wall_time_s", "worker", "error")


def _numbered(rows) -> list:
    """The rows in their order for :func:`~prosthesis_rig_cosim.sweeps.write_table` (by ``run``), None as ""."""
    return [{**{k: "" if v is None else v for k, v in r.items()}, "run": i}
            for i, r in enumerate(rows)]


def _command_line(system: TuneSystem, row: dict) -> str:
    sets = " ".join(f"--set {r.name}={row[r.name]!r}" for r in system.parameters)
    return f"cosim run {system.path} {sets}"


def _write_set(out: Path, system: TuneSystem, row: dict) -> Path:
    """The front point's parameters as an SSV parameter set (names ``instance.variable``)."""
    from .ssp import ssv_bytes
    name = f"{system.stem}_trial_{row['trial']:04d}"
    path = out / "sets" / f"{name}.ssv"
    path.parent.mkdir(parents=True, exist_ok=True)
    values = {r.name: (row[r.name], f"cosim tune, trial {row['trial']} of {system.stem}")
              for r in system.parameters}
    path.write_bytes(ssv_bytes(name, values))
    return path


def _load_plotting() -> None:
    """Import what :func:`_plot` needs, pyplot aside, before the study starts.

    The modules take over half a second to import on the 2-core development
    machine; a study ended by a signal writes its tables and figure
    (:func:`write_outputs`) within the command's grace
    (``sweeps.SIGNAL_GRACE``) only if they are loaded already.  The backend
    is not chosen here.
    """
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


def _plot(spec: TuneSpec, rows, front, path: Path):
    """The front of each system on one figure, the reference marked; None without ok trials."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    two = len(spec.objectives) == 2
    for colour, system in zip(colours, spec.systems):
        mine = [r for r in ok if r["system"] == system.stem]
        trials = [r for r in mine if r["trial"] != "reference"]
        points = [r for r in front if r["system"] == system.stem and r["point"] != spec.reference]
        reference = [r for r in mine if r["trial"] == "reference"]
        if two:
            x, y = spec.objectives
            _scatter(ax, [r for r in trials if r["feasible"]], x, y, "o", colour, 0.25, None)
            _scatter(ax, [r for r in trials if not r["feasible"]], x, y, "x", colour, 0.25, None)
            ax.plot([float(r[x]) for r in points], [float(r[y]) for r in points], "o-",
                    color=colour, label=f"{system.stem}: front ({len(points)} of "
                                        f"{len(trials)} trials)")
            _scatter(ax, reference, x, y, "*", colour, 1.0, f"{system.stem}: {spec.reference}",
                     size=16, edge="black")
        else:
            (y,) = spec.objectives
            ax.plot([r["trial"] for r in trials], [float(r[y]) for r in trials], ".",
                    color=colour, alpha=0.4)
            best, so_far = [], math.inf
            for r in trials:
                so_far = min(so_far, float(r[y])) if r["feasible"] else so_far
                best.append(so_far)
            ax.plot([r["trial"] for r in trials], best, "-", color=colour,
                    label=f"{system.stem}: best feasible so far")
            for r in reference:
                ax.axhline(float(r[y]), color=colour, ls="--",
                           label=f"{system.stem}: {spec.reference}")
    ax.set_xlabel(spec.objectives[0] if two else "trial")
    ax.set_ylabel(spec.objectives[1] if two else spec.objectives[0])
    for axis, metric in zip(("x", "y"), spec.objectives if two else (None, spec.objectives[0])):
        if metric and _spans_decades([float(r[metric]) for r in ok], 2):
            ax.set_xscale("log") if axis == "x" else ax.set_yscale("log")
    constraints = "; ".join(c.text for c in spec.constraints)
    ax.set_title(f"{spec.study}" + (f" (subject to {constraints})" if constraints else ""),
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _spans_decades(values, decades: float) -> bool:
    """All values positive and the largest over `decades` decades above the smallest (a log axis)."""
    finite = [v for v in values if math.isfinite(v)]
    return bool(finite) and min(finite) > 0 and max(finite) / min(finite) > 10.0 ** decades


def _scatter(ax, rows, x, y, marker, colour, alpha, label, size=6, edge=None):
    if rows:
        ax.plot([float(r[x]) for r in rows], [float(r[y]) for r in rows], marker, color=colour,
                alpha=alpha, ms=size, label=label, mec=edge or colour, ls="none")


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

_EPILOG = """examples:
  cosim tune examples/tune_rpbc_chatter.toml
  cosim tune examples/tune_both.toml --workers 2 --output-dir results/both
  cosim tune spec.toml --scheduler tcp://10.0.0.5:8786 --storage postgresql://host/db --resume
  optuna-dashboard sqlite:///results/tune_rpbc_chatter/study.db
"""


def register(subparsers) -> None:
    """Add ``cosim tune`` to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "tune", help="tune parameters for one or two run metrics on Optuna, trials on dask",
        description="Search the parameters of a tuning spec (TOML: systems, ranges, one or two "
                    "objectives among the run metrics, constraints, a trial budget, a seed) "
                    "with Optuna (NSGA-II for two objectives, TPE for one), the trials on a "
                    "local dask cluster, an existing one, or in sequence. The study is kept in "
                    "a database (OUTPUT_DIR/study.db, or --storage); --resume continues it. "
                    "Writes OUTPUT_DIR/trials.csv, front.csv, front.png and sets/*.ssv.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", type=Path, help="the tuning spec (.toml)")
    add_engine_options(parser, "trial")
    parser.add_argument("--storage", metavar="URL",
                        help="SQLAlchemy URL of the study database (default: "
                             "sqlite:///OUTPUT_DIR/study.db)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the study in the storage (finished trials are kept)")
    parser.add_argument("--quiet", action="store_true", help="no line per trial")
    parser.set_defaults(handler=_command)


def _command(args) -> int:
    spec = load_spec(args.spec)
    line = None if args.quiet else _TrialLine(spec)
    try:
        with command_signals():   # as cosim sweep: also while the systems are built
            systems = prepare_systems(s.path for s in spec.systems)
            result = tune(spec, output_dir=args.output_dir, storage=args.storage,
                          scheduler=args.scheduler, workers=args.workers,
                          sequential=args.sequential, resume=args.resume, progress=line,
                          systems=systems)
    except KeyboardInterrupt as e:   # SweepInterrupted from the engine, or Ctrl-C in Python
        again = " ".join([f"cosim tune {args.spec}"]
                         + [f"--{k.replace('_', '-')} {v}" for k, v in
                            (("output_dir", args.output_dir), ("storage", args.storage)) if v])
        print(f"cosim: error: interrupted by {getattr(e, 'signal_name', 'SIGINT')}; the study "
              f"is kept ({again} --resume continues it)", file=sys.stderr)
        return 130
    if not args.quiet:
        _print_front(spec, result)
    return 0


class _TrialLine:
    """One line per finished trial on stderr: ``[12/200] rpbc_backlash trial 11 ok ...``."""

    def __init__(self, spec: TuneSpec):
        self.spec, self.began = spec, _time.perf_counter()

    def __call__(self, done, total, row):
        if row["status"] == "ok":
            what = " ".join(f"{m}={row[m]:.4g}" for m in self.spec.metrics
                            if isinstance(row.get(m), (int, float)))
        else:
            what = f"failed: {row['error']}"
        print(f"[{done}/{total}] {row['system']} trial {row['trial']}: {what} "
              f"({row['wall_time_s']:.1f} s; {_time.perf_counter() - self.began:.0f} s in all)",
              file=sys.stderr, flush=True)


def _print_front(spec: TuneSpec, result: TuneResult) -> None:
    print(f"wrote {result.table} ({len(result.trials)} rows: {result.ran} trials ran now, "
          f"{len(result.failed)} failed in all; {result.wall_time:.1f} s), {result.front_table}, "
          f"{result.figure or 'no figure'} and {len(result.sets)} parameter sets; study in "
          f"{result.storage}")
    for row in result.front:
        values = ", ".join(f"{m} {row[m]:.4g}" for m in spec.metrics
                           if isinstance(row.get(m), (int, float)))
        print(f"  {row['system']} {row['point']}: {values}")
