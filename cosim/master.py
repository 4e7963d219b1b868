"""The public entry point of the master: :func:`simulate`, returning a :class:`Result`.

``simulate`` lets the plugins prepare the system (e.g. build a missing
archive), loads an ``.ssp`` archive, an ``.ssd`` file or an unpacked folder,
extracts archives into a plain temporary folder (always removed, on error and
Ctrl-C too; an FMU's folder there links to its extraction in the cache of
:mod:`prosthesis_rig_cosim.fmucache`), validates the system, plans the exchange (:mod:`prosthesis_rig_cosim.plan`),
runs the FMI 2.0 initialization sequence and the loop (:mod:`prosthesis_rig_cosim.stepping`),
streams the results to a CSV (or keeps them in memory,
:mod:`prosthesis_rig_cosim.results`), feeds the streaming analysers at every communication
step (:mod:`prosthesis_rig_cosim.analysers`) and terminates and frees every instance on
every path.

Experiment settings, first given wins: the arguments, the SSD
(``DefaultExperiment`` plus the step size annotation, see :mod:`prosthesis_rig_cosim.ssp`),
the FMUs' ``DefaultExperiment`` (the smallest step, the largest stop time).
"""

from __future__ import annotations

import logging
import math
import numbers
import os
import posixpath
import shutil
import tempfile
import time as _time
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import __version__ as _fmpy_version

from .plugins import hooks as plugin_hooks
from .analysers import AnalysisContext, SystemView, VariableInfo
from .errors import (MAX_MESSAGE, CosimError, CosimWarning, ExperimentError,
                     InterruptedRun, NonFiniteValue, SspError, cut_message)
from .instances import (Instance, check_binary, load_model_description,
                        number_problem, read_interface)
from .plan import (ALGORITHMS, LOOP_TOLERANCE, MAX_LOOP_ITERATIONS, make_plan,
                   select_columns)
from .results import (CsvWriter, MemoryStore, ResultFiles, ResultsError,
                      package_versions, read_csv, summary_json,
                      write_text_atomically)
from .ownership import OWNER_FILE, remove_orphaned_workdirs
from .fmucache import URI_SAFE, place_fmu, remembered
from .ssp import ExtractionBudget, extract_member, extract_ssp, read_ssd, resolve_source
from .stepping import Runner
from .guardian import announce
from .watchdog import GRACE, PENDING, Watchdog, pending

__all__ = ["simulate", "Result", "prepare", "load_system", "make_workdir",
           "remove_orphaned_workdirs", "OWNER_FILE",
           "check_result_paths", "member_names", "TEMP_PREFIX"]

#: Prefix of the master's temporary folders.
TEMP_PREFIX = "cosim-"
#: Wall-clock seconds after which the rows recorded so far go to disk.
FLUSH_SECONDS = 1.0
#: Steps between two calls of the between-steps work (flush, ``progress``); a
#: signal, a time limit or a non-finite exchanged value is answered at once.
PROGRESS_EVERY = 64

_log = logging.getLogger("cosim")


#: Where a work folder goes when the temporary folder's path is not URI-safe.
_FALLBACK_BASES = ("/tmp", "/var/tmp", "/dev/shm")


def make_workdir(owner=None):
    """A new, empty temporary folder for one run's extracted archives.

    Its path holds only letters, digits, ``/_.-~`` and the space: fmpy passes
    an FMU its resource folder as a ``file:`` URI that percent-encodes every
    other character, and pythonfmu 0.7.0 decodes only ``%20``, so an FMU in a
    folder named with ``+ % # @ = , & ' [`` or a non-ASCII letter would look
    for its resources in a folder that does not exist (and crash).  The
    folder is made in the usual temporary folder (``TMPDIR``) when that path
    is safe, else in the first safe and writable one of
    :data:`_FALLBACK_BASES`, else in the working directory.

    The folder holds :data:`OWNER_FILE`, the pid of the process that removes
    it (`owner`, default this one).  A process that is killed (``kill -9``)
    cannot remove its folder, so each new one first removes the folders
    there whose owner is gone (:func:`remove_orphaned_workdirs`).

    Raises
    ------
    CosimError
        If none of these places takes a new folder.
    """
    tried = []
    for base in _work_bases():
        try:
            folder = Path(tempfile.mkdtemp(prefix=TEMP_PREFIX, dir=base))
        except OSError as e:
            tried.append(f"{base} ({e.strerror or e})")
            continue
        try:
            (folder / OWNER_FILE).write_text(f"{owner or os.getpid()}\n")
        except OSError:
            pass   # a full disk: the folder stays nameless, the run goes on
        remove_orphaned_workdirs(base, TEMP_PREFIX, keep=folder)
        return folder
    raise CosimError(("cannot create a temporary folder in "
                      + ", ".join(tried)) if tried else
                     "no temporary folder with a path of plain characters")


def _work_bases():
    """Candidate parents of the work folder, URI-safe ones only, in order."""
    bases = [tempfile.gettempdir(), *_FALLBACK_BASES, os.getcwd()]
    for base in dict.fromkeys(os.path.abspath(b) for b in bases):
        if set(base) <= URI_SAFE and os.path.isdir(base):
            yield base


class Result:
    """The outcome of :func:`simulate`.

    Attributes
    ----------
    success : bool
        False when the run stopped early (``message`` says why).
    interrupted : bool
        True when SIGINT or SIGTERM stopped it.
    message : str
    summary : dict
        Exactly what the JSON summary holds (also without an output folder).
    metrics : dict
        The analysers' metrics (``summary["metrics"]``).
    csv_path, summary_path : Path or None
        The files written (``<name>.csv``, or ``<name>.failed.csv`` for a
        failed run); None without an output folder.
    plan : Plan
        The exchange plan of the run.
    columns : list of Column
        The recorded variables (name, FMI type, unit), in column order.
    names : list of str
        The recorded ``instance.variable`` names, in column order.

    ``result.time`` and ``result["instance.variable"]`` are numpy arrays of
    the recorded rows (float for Reals, int64 for Integers and Enumerations,
    bool for Booleans, object arrays of str for Strings); with an output
    folder they are read from the CSV on first use.
    """

    def __init__(self, summary, columns, csv_path, summary_path, plan,
                 data=None):
        self.summary = summary
        self.columns = list(columns)
        self.csv_path, self.summary_path, self.plan = csv_path, summary_path, plan
        self._data = data

    @property
    def success(self) -> bool:
        """True if the run completed."""
        return bool(self.summary["success"])

    @property
    def interrupted(self) -> bool:
        """True if SIGINT or SIGTERM stopped the run."""
        return bool(self.summary.get("interrupted"))

    @property
    def message(self) -> str:
        """"run complete" or why the run stopped."""
        return self.summary["message"]

    @property
    def metrics(self) -> dict:
        """The analysers' metrics of the run."""
        return self.summary["metrics"]

    @property
    def names(self) -> list:
        """The recorded ``instance.variable`` names, in column order."""
        return [c.name for c in self.columns]

    @property
    def time(self):
        """Times of the recorded rows, s."""
        return self._loaded()[0]

    @property
    def data(self) -> dict:
        """``{instance.variable: array}`` of every recorded column."""
        return self._loaded()[1]

    def __getitem__(self, name):
        data = self._loaded()[1]
        if name not in data:
            raise KeyError(f"{name!r} was not recorded; recorded: "
                           f"{', '.join(data) or 'nothing'}")
        return data[name]

    def __contains__(self, name):
        return name in self.names

    def _loaded(self):
        if self._data is None:
            self._data = read_csv(self.csv_path,
                                  types={c.name: c.type for c in self.columns})
        return self._data

    def __repr__(self):
        return (f"Result(success={self.success}, message={self.message!r}, "
                f"rows={self.summary['rows']}, columns={len(self.columns)})")


@dataclass
class _System:
    ssd: object
    interfaces: dict
    fmu_dirs: dict
    models: dict


def load_system(path, workdir):
    """Read a system and its FMUs, extracting into `workdir`.

    Problems and warnings about a file extracted from an archive name the
    archive and the member (``sys.ssp!/resources/p.ssv``), not the temporary
    folder.  Everything one call extracts (the archive and its FMUs) shares
    one cap, :data:`~cosim.ssp.MAX_UNCOMPRESSED_SIZE`.

    Returns
    -------
    _System
    """
    path = Path(path)
    root = Path(workdir) / "ssp"
    rename = _Renamer(root, path)
    system = error = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            system = _load_system(path, workdir, root)
        except SspError as e:
            error = SspError([rename(m) for m in e.problems])
        except _UNFORESEEN as e:    # content the reader did not foresee
            error = SspError([rename(f"{path}: cannot be read "
                                     f"({type(e).__name__}: {e})")])
    for w in caught:
        warnings.warn_explicit(w.category(rename(str(w.message))),
                               w.category, w.filename, w.lineno)
    if error is not None:
        raise error
    return system


def member_names(workdir, path):
    """A function rewriting paths extracted into `workdir` as ``archive!/member``.

    For what is shown after the work folder is gone (e.g. a String parameter
    that names a file of the archive).
    """
    return _Renamer(Path(workdir) / "ssp", Path(path))


#: Suffixes of the result files a run writes into its output folder.
RESULT_SUFFIXES = (".csv", ".json", ".png")


def check_result_paths(out_dir, stem):
    """Refuse result files that are symbolic links (a run would write through them).

    Raises
    ------
    ExperimentError
        Naming the first ``<out_dir>/<stem><suffix>`` that is a link (a
        result path taken by a folder is the writer's failure to report:
        the results then go to the ``.failed`` names).
    """
    for suffix in RESULT_SUFFIXES:
        path = Path(out_dir) / f"{stem}{suffix}"
        if path.is_symlink():
            raise ExperimentError(f"{path} is a symbolic link; results are "
                                  "never written through one (remove it or "
                                  "choose another --output-dir)")


#: Errors that reading a malformed system may raise besides SspError.
_UNFORESEEN = (KeyError, IndexError, TypeError, AttributeError, ValueError,
               RecursionError, UnicodeError)


class _Renamer:
    """Rewrites paths under the extraction folder as ``archive!/member``."""

    def __init__(self, root, archive):
        self.prefix = str(root)
        self.archive = str(archive)

    def __call__(self, text):
        if self.prefix not in text:
            return text
        for sep in {"/", os.sep}:
            text = text.replace(self.prefix + sep, self.archive + "!/")
        return text.replace(self.prefix, self.archive)


def _load_system(path, workdir, root):
    budget = ExtractionBudget()
    if not path.exists():
        raise SspError([f"{path}: no such file or folder"])
    contained = False   # a loose SSD's relative sources may leave its folder
    deferred = {}       # an archive's FMU members, written only if read: path -> name
    if path.is_dir():
        ssd_file = path / "SystemStructure.ssd"
    elif path.suffix == ".ssd":
        ssd_file = path
    else:
        contained = True
        root.mkdir()
        extract_ssp(path, root, budget=budget, defer=_deferring(root, deferred))
        ssd_file = root / "SystemStructure.ssd"
        if not ssd_file.exists():
            raise SspError([f"{path}: archive has no SystemStructure.ssd at "
                            "its root"])
    ssd = read_ssd(ssd_file, contained=contained)
    problems, interfaces, dirs, models, seen = [], {}, {}, {}, {}
    sources = {}            # source attribute -> FMU file
    for i, comp in enumerate(ssd.components):
        try:
            if comp.source not in sources:
                sources[comp.source] = resolve_source(
                    ssd_file.parent, comp.source,
                    what=f"component {comp.name!r} source",
                    contained=contained)
            fmu = sources[comp.source]
            if fmu not in deferred and not fmu.is_file():
                raise SspError([f"component {comp.name!r}: FMU {comp.source!r}"
                                + (" is a folder, not a file" if fmu.is_dir()
                                   else " not found")])
            if fmu not in seen:
                d = Path(workdir) / f"fmu{i}"
                written = _writer_of(path, root, fmu, deferred.get(fmu))
                place_fmu(fmu, d, budget=budget, origin=_member_of(path, root, fmu, contained),
                          extract=written)
                md = _model_description(fmu, f"component {comp.name!r}: ", d, written)
                check_binary(comp.name, d, md)
                seen[fmu] = (d, md, _interface(comp.name, fmu, md, written))
            dirs[comp.name], models[comp.name], interfaces[comp.name] = seen[fmu]
        except SspError as e:
            problems.extend(e.problems)
    if problems:
        raise SspError(problems)
    return _System(ssd, interfaces, dirs, models)


def _deferring(root, deferred):
    """The `defer` of :func:`extract_ssp` for an archive extracted into `root`: its FMUs
    (plain member names ending in ``.fmu``), noted in `deferred` (path -> name).

    The FMU cache usually holds them already, unpacked, under digests it
    remembers for the archive; a run then never reads the members' copies."""
    base = Path(root).resolve()

    def defer(name):
        plain = (name.lower().endswith(".fmu") and "\\" not in name
                 and posixpath.normpath(name) == name and not name.startswith("/"))
        if plain:
            deferred[base / name] = name
        return plain

    return defer


def _writer_of(archive, root, fmu, member):
    """What writes the deferred member `member` as the file `fmu` once (None: it is on disk)."""
    if member is None:
        return None

    def written():
        if not fmu.exists():
            extract_member(archive, root, member)

    return written


def _model_description(fmu, where, folder, written=None):
    """:func:`load_model_description` of the FMU extracted in `folder`, kept in the FMU
    cache with its files (see :func:`prosthesis_rig_cosim.fmucache.remembered`);
    ``written()`` first puts a deferred FMU file on disk, for a folder without
    the description."""
    def read():
        if written is not None:
            written()
        return load_model_description(fmu, where, unzip_dir=folder)

    return remembered(folder, "model_description", _MODEL_DESCRIPTION_VERSION, read)


def _reader_version():
    """What a kept model description depends on besides the FMU's files: fmpy's
    version and the source of the checks (:mod:`prosthesis_rig_cosim.instances`)."""
    import hashlib

    from . import instances

    source = Path(instances.__file__).read_bytes()
    return f"fmpy {_fmpy_version} instances {hashlib.sha256(source).hexdigest()[:16]}"


_MODEL_DESCRIPTION_VERSION = _reader_version()


def _member_of(archive, root, fmu, contained):
    """``(archive, member name)`` of an FMU extracted from the archive into `root`; else None."""
    if not contained:
        return None
    try:
        return archive, fmu.relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return None


def _interface(name, fmu, md, written=None):
    """:func:`read_interface`, with a malformed number named by line and attribute."""
    try:
        return read_interface(md)
    except (ValueError, TypeError) as e:
        if written is not None:
            written()
        detail = number_problem(fmu) or str(e)
        raise SspError([f"component {name!r}: {fmu}: {detail}"]) from None


def prepare(path, report=None):
    """Let the plugins prepare the system at `path` (e.g. build it); the path to load.

    ``report(text)`` receives their progress messages (default: the
    ``cosim`` log at INFO level).
    """
    report = report or _log.info
    path = Path(path)
    for hook in plugin_hooks("prepare"):
        path = Path(hook(path, report))
    return path


def simulate(system, *, start_time=None, stop_time=None, step_size=None,
             algorithm=None, set=None, record=None,
             output_interval=None, output_dir=None, analysers=None,
             progress=None, real_time=False, name=None,
             default_analysers=True, report=None, duration=None,
             loop_tolerance=LOOP_TOLERANCE,
             max_loop_iterations=MAX_LOOP_ITERATIONS, timeout=None,
             call_timeout=None, allow_non_finite=False) -> Result:
    """Run a co-simulation of an SSP system.

    Parameters
    ----------
    system : str or Path
        ``.ssp`` archive, ``.ssd`` file or a folder with
        ``SystemStructure.ssd``.
    start_time, stop_time, step_size : float, optional
        s; None: from the SSD, else from the FMUs (start 0).
    duration : float, optional
        Instead of `stop_time`: the stop time is the start time (given or
        from the SSD) plus this.
    algorithm : {"gauss-seidel", "jacobi", "jacobi-no-feedthrough"}, optional
        None: the one the system's timing annotation names, else Gauss-Seidel
        (see :func:`prosthesis_rig_cosim.plan.make_plan`).
    set : dict, optional
        ``"instance.variable"`` -> value or text, applied after the SSD's
        parameter bindings.
    record : list of str, optional
        Glob patterns of ``instance.variable`` to record; None: all outputs.
    output_interval : float, optional
        s, an integer multiple of the step; None: every step.
    output_dir : str or Path, optional
        Where ``<name>.csv`` and ``<name>.json`` go (``<name>.failed.csv`` and
        ``<name>.failed.json`` when the run fails: the last good results
        stay; see :class:`~cosim.results.ResultFiles`); one run at a time per
        folder.  None: nothing is written, the rows are kept in memory.
    analysers : list of Analyser, optional
        Streaming analysers (:mod:`prosthesis_rig_cosim.analysers`) fed at every step, in
        addition to the plugins' ones for this system.
    progress : callable, optional
        ``progress(step, n_steps)`` every :data:`PROGRESS_EVERY` (64) steps
        and after the last step.
    real_time : bool, optional
        Pace the run to the wall clock.
    name : str, optional
        Stem of the result files (default: the system's file stem).
    default_analysers : bool, optional
        Also run the analysers the plugins contribute (default True), e.g.
        the rig's Sec. 5 metrics for a system with a gait reference and a
        plant.
    report : callable, optional
        ``report(text)`` for the plugins' preparation messages (default: the
        ``cosim`` log).
    loop_tolerance, max_loop_iterations : optional
        Fixed-point iteration of algebraic loops (see :mod:`cosim.loops`).
    timeout, call_timeout : float, optional
        Wall-clock limits (s) of the whole run and of any one FMU call.
    allow_non_finite : bool, optional
        Let NaN and infinite values from the FMUs through (default False: the
        first one, exchanged or recorded, stops the run with an error naming
        the instance, the variable and the time).

    Returns
    -------
    Result
        Also when the run fails after it started (``success`` False).

    Hangs and signals: called from the main thread, ``simulate`` handles
    SIGINT and SIGTERM itself (:mod:`prosthesis_rig_cosim.watchdog`): the first stops the
    run after the current step and returns a Result (``interrupted``); a
    second one, the `timeout` when the run does not stop within a second,
    or an FMU call longer than `call_timeout` cannot be answered by
    returning, since the FMU call never comes back: the rows so far and the
    summary are written, one line ``cosim: error: ...`` goes to stderr, and
    the process ends with ``os._exit`` (130 after a signal, 1 after a time
    limit).  Run ``simulate`` in a subprocess when the caller must survive
    that.  From another thread no signal is handled; the time limits are.

    Raises
    ------
    SspError, ExperimentError
        Invalid input (before any FMU is instantiated).
    """
    began = _time.monotonic()
    _check_numbers(start_time=start_time, stop_time=stop_time, step_size=step_size,
                   duration=duration, output_interval=output_interval, timeout=timeout,
                   call_timeout=call_timeout, loop_tolerance=loop_tolerance)
    _check_integer("max_loop_iterations", max_loop_iterations)
    set = _checked_set(set)
    record = _checked_patterns(record)
    _check_choice("algorithm", algorithm, (None, *ALGORITHMS))
    analysers = _checked_analysers(analysers)
    timeout = _limit(timeout, "timeout")
    call_timeout = _limit(call_timeout, "call timeout")
    path = prepare(system, report)
    stem = _stem(name, path)
    out_dir = Path(output_dir) if output_dir is not None else None
    workdir = make_workdir()
    emergency = _Emergency(workdir)
    guard = Watchdog(emergency, timeout, call_timeout,
                              where=emergency.time, started=began)
    try:
        guard.start()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            loaded = _load_unless_interrupted(path, workdir)
            plan = make_plan(loaded.ssd, loaded.interfaces,
                             algorithm=algorithm, overrides=set,
                             loop_tolerance=loop_tolerance,
                             max_loop_iterations=max_loop_iterations)
        for wmsg in caught:
            warnings.warn_explicit(wmsg.message, wmsg.category, wmsg.filename,
                                   wmsg.lineno)
        start, stop, h = _experiment(loaded, start_time, stop_time, step_size,
                                     duration)
        n_steps = _n_steps(start, stop, h)
        every = _every(output_interval, h)
        columns = select_columns(loaded.interfaces, record)
        view, everything = _view(path, loaded, plan,
                                 (start, stop, h, n_steps, start + n_steps * h))
        chosen = (_plugin_analysers(view) if default_analysers else []) + list(
            analysers or ())
        feeds = [_Feed(a, view, everything) for a in chosen]
        run = _Run(path, loaded, plan, columns, out_dir, stem,
                   (start, stop, h, n_steps, every), feeds,
                   allow_non_finite, timeout, call_timeout)
        emergency.run = run
        run.workdir, run.began = workdir, began
        return run.execute(progress, real_time)
    finally:
        guard.stop()
        shutil.rmtree(workdir, ignore_errors=True)


def _argument_error(name, expected, value):
    return ExperimentError(f"simulate: {name} must be {expected}; got {value!r} "
                           f"({type(value).__name__})")


def _check_numbers(**values):
    """Each argument None or a real number (not a bool, not text)."""
    for name, value in values.items():
        if value is not None and (isinstance(value, bool)
                                  or not isinstance(value, numbers.Real)):
            raise _argument_error(name, "a number" + (" of seconds" if "time" in name
                                                      or name in ("step_size", "duration",
                                                                  "output_interval")
                                                      else ""), value)


def _check_integer(name, value):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _argument_error(name, "an integer", value)


def _check_choice(name, value, choices):
    if value not in choices:
        raise _argument_error(name, "one of " + ", ".join(map(repr, (c for c in choices
                                                                     if c is not None))),
                              value)


def _checked_set(values):
    """`set` as a dict of ``"instance.variable"`` -> value (None: empty)."""
    if values is None:
        return {}
    if not isinstance(values, Mapping):
        raise _argument_error("set", 'a mapping of "instance.variable" to a value '
                              '(set={"gain.k": 2})', values)
    for key in values:
        if not isinstance(key, str):
            raise _argument_error("set", 'a mapping with "instance.variable" names as '
                                  "keys", key)
    return dict(values)


def _checked_patterns(record):
    """`record` as a list of glob patterns: one str is one pattern (None: all outputs)."""
    if record is None:
        return None
    if isinstance(record, str):
        return [record]
    if isinstance(record, Mapping) or not isinstance(record, Iterable) or not all(
            isinstance(r, str) for r in record):
        raise _argument_error("record", "a pattern or a list of patterns of "
                              '"instance.variable" (record=["plant.*"])', record)
    return list(record)


def _checked_analysers(analysers):
    from .analysers import Analyser
    if analysers is None:
        return []
    if isinstance(analysers, Analyser):
        return [analysers]
    if not isinstance(analysers, Iterable) or not all(isinstance(a, Analyser)
                                                      for a in analysers):
        raise _argument_error("analysers", "a list of cosim.Analyser objects", analysers)
    return list(analysers)


def _load_unless_interrupted(path, workdir):
    """:func:`load_system`; a signal that arrived meanwhile wins over what it found.

    A time limit that struck meanwhile is answered once the run's files
    exist (:meth:`_Run.execute`), so that it ends as it would later: exit 1,
    with a summary.
    """
    def signalled():
        return pending() if pending() in ("SIGINT", "SIGTERM") else None
    try:
        loaded = load_system(path, workdir)
    except SspError:
        if signalled() is not None:
            raise _Interrupted(signalled()) from None
        raise
    if signalled() is not None:
        raise _Interrupted(signalled())
    return loaded


def _limit(value, what):
    """A wall-clock limit in s (positive, finite) or None."""
    if value is None:
        return None
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ExperimentError(f"{what} must be a positive number of seconds;"
                              f" got {value!r}")
    return value


def _stem(name, path):
    """The stem of the result files: `name` (a plain file name) or the system's stem."""
    if name is None:
        return path.stem
    name = str(name)
    if (not name or name in (".", "..") or "/" in name or os.sep in name
            or name.startswith(".") or "\0" in name):
        raise ExperimentError(f"run name {name!r} must be a plain file name "
                              "(no folders, not starting with '.')")
    return name


def _view(path, loaded, plan, experiment):
    """The :class:`SystemView` of a run and ``{name: Column}`` of every variable."""
    everything = {c.name: c for c in select_columns(loaded.interfaces, ["*"])}
    variables = {n: VariableInfo(c.type, loaded.interfaces[c.instance]
                                 .variables[c.variable].causality, c.unit)
                 for n, c in everything.items()}
    parameters = {f"{a.instance}.{a.variable}": a.value
                  for a in plan.assignments}
    return SystemView(path, variables, parameters, *experiment), everything


def _plugin_analysers(view):
    found = []
    for hook in plugin_hooks("analysers"):
        try:
            found.extend(hook(view))
        except Exception as e:  # a broken extension must not stop the run
            warnings.warn(f"analysers of a plugin failed for {view.path}: "
                          f"{type(e).__name__}: {e}", CosimWarning, stacklevel=3)
    return found


class _Feed:
    """One analyser in a run: its columns, and its failures kept, not raised."""

    def __init__(self, analyser, view, everything):
        self.analyser = analyser
        self.view = view
        wanted = analyser.variables
        names = view.resolve([wanted] if isinstance(wanted, str) else list(wanted))
        self.columns = [everything[n] for n in names]
        self.error = None
        self._update_block = analyser.update_block

    def start(self):
        cols = self.columns
        ctx = AnalysisContext(tuple(c.name for c in cols),
                              tuple(c.unit for c in cols),
                              tuple(c.type for c in cols), self.view)
        self._guard(self.analyser.start, ctx)

    def update_block(self, times, values):
        if self.error is None:
            try:
                self._update_block(times, values)
            except Exception as e:  # a broken analyser must not lose the run
                self.error = f"{type(e).__name__}: {e}"

    def finish(self):
        if self.error is None:
            out = self._guard(self.analyser.finish)
            if self.error is None:
                return dict(out or {})
        return {f"error:{self.analyser.name}": self.error}

    def _guard(self, method, *args):
        try:
            return method(*args)
        except Exception as e:  # a broken analyser must not lose the run
            self.error = f"{type(e).__name__}: {e}"
            return None


def _experiment(system, start, stop, h, duration=None):
    de = system.ssd.default_experiment
    fmu_de = [i.default_experiment for i in system.interfaces.values()]
    if start is None:
        start = de.start_time if de.start_time is not None else 0.0
    if duration is not None and stop is None:
        stop = float(start) + float(duration)
    if stop is None:
        stop = de.stop_time
    if stop is None:
        stops = [d.stop_time for d in fmu_de if d.stop_time is not None]
        stop = max(stops) if stops else None
    if h is None:
        h = de.step_size
    if h is None:
        steps = [d.step_size for d in fmu_de if d.step_size is not None]
        h = min(steps) if steps else None
    if h is None:
        raise ExperimentError("no step size: give one, or put it in the SSD "
                              "(this master's, OSP's, Vico's or OMSimulator's "
                              "annotation) or the FMUs' DefaultExperiment")
    if stop is None:
        raise ExperimentError("no stop time: give one, or put it in the SSD "
                              "or the FMUs' DefaultExperiment")
    start, stop, h = float(start), float(stop), float(h)
    if not (math.isfinite(h) and h > 0):
        raise ExperimentError(f"step size must be positive and finite; got "
                              f"{h!r}")
    if not (math.isfinite(start) and math.isfinite(stop) and stop > start):
        raise ExperimentError(f"stop time {stop!r} must be finite and greater"
                              f" than the start time {start!r}")
    _check_resolution(start, stop, h)
    return start, stop, h


def _check_resolution(start, stop, h):
    """Reject times too large for the step: ``start + n * h`` must give
    distinct time stamps, which needs the spacing of doubles there below h/2."""
    spacing = math.ulp(max(abs(start), abs(stop)))
    if spacing > h / 2:
        raise ExperimentError(
            f"step size {h!r} s is too fine for times near "
            f"{max(abs(start), abs(stop))!r} s (doubles there are {spacing!r} s "
            "apart, so time stamps would repeat); start nearer 0 or take a "
            "larger step")


def _n_steps(start, stop, h):
    ratio = (stop - start) / h
    n = round(ratio)
    if abs(ratio - n) > 1e-9 * max(1.0, ratio):
        n = math.floor(ratio)
        warnings.warn(f"stop time {stop!r} is not start + n * step; the run "
                      f"ends at {start + n * h!r}", stacklevel=3)
    if n < 1:
        raise ExperimentError(f"step size {h!r} is larger than the run "
                              f"({stop - start!r} s)")
    return n


def _every(interval, h):
    if interval is None:
        return 1
    interval = float(interval)
    if not (math.isfinite(interval) and interval > 0):
        raise ExperimentError(f"output interval must be positive and finite; "
                              f"got {interval!r}")
    k = round(interval / h)
    if k < 1 or abs(interval / h - k) > 1e-9 * k:
        raise ExperimentError(f"output interval {interval!r} is not an "
                              f"integer multiple of the step size {h!r}")
    return k


class _Run:
    """One run: instances, results, analysers, summary; cleans up on every path.

    Result files go through :class:`~cosim.results.ResultFiles` (a lock, temp
    names, renamed into place when the run ends).  The run's
    :class:`~cosim.watchdog.Watchdog` may call :meth:`save_now` from its
    thread while this one is stuck in an FMU.
    """

    def __init__(self, ssp_path, system, plan, columns, out_dir, stem,
                 experiment, feeds, allow_non_finite=False, timeout=None,
                 call_timeout=None):
        self.ssp_path, self.system, self.plan = ssp_path, system, plan
        # The watchdog names a hanging call from the run thread's Python stack,
        # which the compiled loop does not have: with a call limit, the Python loop.
        self.compiled = False if call_timeout else None
        self.columns, self.out_dir, self.stem = columns, out_dir, stem
        self.start, self.stop, self.h, self.n_steps, self.every = experiment
        self.feeds = feeds
        self.allow_non_finite, self.timeout = allow_non_finite, timeout
        self.non_finite = None   # the first bad exchanged value
        self.instances = {}
        self.runner = None
        self.files = self.writer = None
        self.versions = package_versions()   # not at an emergency: imports
        self.workdir = None
        self.began = _time.monotonic()   # when simulate was called (the time limit's start)
        self.wall0 = _time.perf_counter()

    def execute(self, progress, real_time):
        if self.out_dir is None:
            writer = MemoryStore(self.columns)
        else:
            self.files = ResultFiles(self.out_dir, self.stem)
            self.files.acquire()
            try:
                writer = CsvWriter(self.files.csv_tmp, self.columns)
            except OSError as e:
                self.files.release()
                raise ResultsError(f"cannot write the results to "
                                   f"{self.out_dir}: {e.strerror or e}") \
                    from None
        self.writer = writer
        if self.files is not None:
            announce(self.files, writer, self.static_summary(), self.workdir)
        self.wall0 = _time.perf_counter()
        success, message, interrupted = True, "run complete", False
        try:
            self._raise_if_pending()
            self._instantiate()
            self.runner = Runner(self.plan, self.instances, self.columns,
                                 [(f.columns, f.update_block) for f in self.feeds],
                                 compiled=self.compiled)
            self.runner.initialize(self.start, self.stop)
            self._check_exchange(self.start)
            for feed in self.feeds:
                feed.start()
            pace = _pacer(self.start) if real_time else None
            self.runner.run(self.start, self.h, self.n_steps,
                            _CheckedSink(self), self.every,
                            self._between_steps(progress), pace,
                            progress_every=PROGRESS_EVERY, alarm=PENDING,
                            watch_finite=not self.allow_non_finite)
            writer.flush()   # the writer process has put every row on disk
        except CosimError as e:
            success, message = False, str(e)
        except KeyboardInterrupt as e:
            success, message = False, self._stopped_message(e)
            interrupted = getattr(e, "signal_name", "SIGINT") != "timeout"
        finally:
            if self.runner is not None:
                self.runner.close()
            for inst in self.instances.values():
                inst.close()
            if self.files is None:
                writer.close()
        # still under the watchdog: a second Ctrl-C ends the run at once,
        # with these rows and a summary
        metrics = {}
        if self.runner is not None and self.runner.time is not None:
            for feed in self.feeds:
                metrics.update(feed.finish())
        return self._finish(success, message, interrupted, metrics)

    def _instantiate(self):
        for name in self.plan.instances:
            inst = Instance(name, self.system.fmu_dirs[name],
                            self.system.models[name])
            self.instances[name] = inst
            inst.instantiate()

    def _time_reached(self):
        return self.runner.time if self.runner is not None else None

    def _raise_if_pending(self):
        """Stop before the first call on a signal, or a time limit already past
        (the watchdog, looking every 0.05 s, may not have seen it yet)."""
        why = pending()
        if why is None and self.timeout is not None and (
                _time.monotonic() - self.began > self.timeout):
            why = "timeout"
        if why is not None:
            raise _Interrupted(why)

    def _stopped_message(self, e):
        why = getattr(e, "signal_name", "SIGINT")
        t = self._time_reached()
        t = self.start if t is None else t
        if why == "timeout":
            return (f"run exceeded the time limit of {self.timeout:g} s "
                    f"(--timeout) at t = {t!r} s")
        return str(InterruptedRun(t, why))

    def _between_steps(self, progress):
        """The progress callback of the loop, every :data:`PROGRESS_EVERY` steps
        and at once after a signal, a time limit or a non-finite exchanged value
        (see :meth:`Runner.run`): stop on a signal or a time limit, check the
        exchanged values, put the rows on disk each second, call `progress`."""
        pending_list = PENDING
        runner, check = self.runner, not self.allow_non_finite
        buf, add, isfinite = runner.buf, np.add.reduce, math.isfinite
        flushed = [_time.perf_counter()]
        clock = _time.perf_counter

        def between(n, n_steps):
            if pending_list:
                raise _Interrupted(pending_list[0])
            if check and not isfinite(add(buf)):
                self._check_exchange(runner.time)
            now = clock()
            if now - flushed[0] >= FLUSH_SECONDS:
                flushed[0] = now
                runner.recorder.flush()
            if progress is not None:
                progress(n, n_steps)
        return between

    def _check_exchange(self, t):
        """Raise :class:`NonFiniteValue` for the first exchanged value that is
        NaN or infinite (values read from the FMUs at `t`)."""
        if self.allow_non_finite:
            return
        bad = np.flatnonzero(~np.isfinite(self.runner.buf))
        if bad.size:
            instance, variable = self.plan.slots[int(bad[0])]
            self.non_finite = NonFiniteValue(instance, variable, t,
                                             self.runner.buf[bad[0]])
            raise self.non_finite

    def save_now(self, message, kind):
        """The watchdog's emergency save: the rows the run holds (whole rows),
        then the summary; from the watchdog's thread.  The result's paths."""
        writer = self.writer
        if writer is None:
            return None
        got = writer.lock.acquire(timeout=GRACE / 2) if hasattr(
            writer, "lock") else False
        try:
            if got and self.runner is not None:
                try:
                    self.runner.recorder.flush()
                except Exception:  # a NaN row or a full disk: rows so far stay
                    pass
            if hasattr(writer, "seal"):
                writer.seal()
        finally:
            if got:
                writer.lock.release()
        return self._finish(False, message, kind == "signal", {})

    def static_summary(self):
        """The fields of the summary that the run's course does not change."""
        return {
            "name": self.stem, "ssp": str(self.ssp_path),
            "algorithm": self.plan.algorithm,
            "experiment": {"start_time": self.start, "stop_time": self.stop,
                           "step_size": self.h,
                           "output_every_steps": self.every},
            "order": self.plan.order, "loops": self.plan.loops,
            "parameters": {f"{a.instance}.{a.variable}": a.value
                           for a in self.plan.assignments},
            "parameter_origins": {f"{a.instance}.{a.variable}": a.origin
                                  for a in self.plan.assignments},
            "unconnected_inputs": [f"{i}.{v}" for i, v in
                                   self.plan.unconnected],
            "versions": self.versions,
        }

    def _short(self, message):
        """The message cut to :data:`~cosim.errors.MAX_MESSAGE` characters; a
        longer one (a 2 MB FMU exception) is written whole to
        ``<stem>.message.txt`` beside the results."""
        if len(message) <= MAX_MESSAGE:
            return message
        whole = None
        if self.out_dir is not None:
            whole = Path(self.out_dir) / f"{self.stem}.message.txt"
            try:
                write_text_atomically(whole, message + "\n")
            except OSError:
                whole = None
        return cut_message(message, whole_in=whole)

    def _finish(self, success, message, interrupted, metrics):
        message = self._short(message)
        wall = _time.perf_counter() - self.wall0
        steps = self.runner.steps if self.runner else 0
        reached = self._time_reached()
        sim = (reached - self.start) if reached is not None else 0.0
        if self.files is not None:
            self.writer.close()   # the rows are in the file: its count is final
        rows = self.writer.rows

        def summary_of(csv_name, problem=None):
            ok = success and problem is None
            text = message if problem is None else (
                problem if success else f"{message}; {problem}")
            return summary_json({
                **self.static_summary(),
                "success": ok, "complete": success, "message": text,
                "interrupted": interrupted, "csv": csv_name,
                "steps": steps, "time_reached": reached, "rows": rows,
                "wall_time": wall,
                "real_time_factor": (sim / wall) if wall > 0 else None,
                "metrics": metrics,
            })
        if self.files is None:
            return Result(summary_of(None), self.columns, None, None,
                          self.plan, self.writer.data())
        done = self.files.commit(success, summary_of)
        if done is None:   # the watchdog (or this thread) committed first
            return None
        csv_path, json_path, problem = done
        summary = summary_of(csv_path.name if csv_path else None, problem)
        return Result(summary, self.columns, csv_path, json_path, self.plan)


class _CheckedSink:
    """The loop's writer: rows go on only with finite Real values (unless
    the run allows non-finite ones); the rows before a bad one are kept."""

    def __init__(self, run):
        self.run = run
        self.reals = [i for i, c in enumerate(run.columns) if c.type == "Real"]

    def write_block(self, times, columns):
        writer, earlier = self.run.writer, self.run.non_finite
        if self.run.allow_non_finite:
            return writer.write_block(times, columns)
        n = len(times)
        if earlier is None and self.run.runner.recorder.reals_finite(n):
            return writer.write_block(times, columns)
        if earlier is not None:   # an exchanged value went bad at that time
            n = int(np.searchsorted(np.asarray(times, dtype=float),
                                    earlier.time))
        block = np.asarray([columns[i][:n] for i in self.reals], dtype=float)
        finite = np.isfinite(block).all(axis=0) if self.reals else [True] * n
        if n == len(times) and np.all(finite):
            return writer.write_block(times, columns)
        bad_rows = np.flatnonzero(~np.asarray(finite, dtype=bool))
        row = int(bad_rows[0]) if bad_rows.size else n
        writer.write_block(times[:row], [c[:row] for c in columns])
        if earlier is not None:
            raise earlier
        col = int(np.flatnonzero(~np.isfinite(block[:, row]))[0])
        bad = self.run.columns[self.reals[col]]
        raise NonFiniteValue(bad.instance, bad.variable, float(times[row]),
                             block[col, row])


class _Interrupted(KeyboardInterrupt):
    """Raised between two steps after SIGINT, SIGTERM or the time limit."""

    def __init__(self, signal_name):
        super().__init__(signal_name)
        self.signal_name = signal_name


class _Emergency:
    """What the watchdog does when it ends a run at once (see
    :mod:`prosthesis_rig_cosim.watchdog`): save the run's results, remove the temporary
    folder, print one line, ``os._exit`` (130 after a signal, else 1)."""

    def __init__(self, workdir):
        self.workdir = workdir
        self.run = None

    def time(self):
        """The simulation time the run has reached, or None."""
        return self.run._time_reached() if self.run is not None else None

    def __call__(self, message, kind):
        code = 130 if kind == "signal" else 1
        where = ""
        try:
            result = self.run.save_now(message, kind) if self.run else None
            if result is not None:
                message = result.message
                if result.csv_path is not None:
                    where = f" (results so far in {result.csv_path})"
        except BaseException as e:  # nothing may stop the exit
            where = f" (results not saved: {type(e).__name__}: {e})"
        finally:
            shutil.rmtree(self.workdir, ignore_errors=True)
            text = f"cosim: error: {message}{where}".replace("\n", " ")
            try:
                os.write(2, (text + "\n").encode("utf-8", "replace"))
            finally:
                os._exit(code)


def _pacer(start):
    wall0 = _time.perf_counter()

    def pace(t):
        ahead = (t - start) - (_time.perf_counter() - wall0)
        if ahead > 0:
            _time.sleep(ahead)
    return pace
