"""The public entry point of the master: :func:`simulate`, returning a :class:`Result`.

``simulate`` lets the plugins prepare the system (e.g. build a missing
archive), loads an ``.ssp`` archive, an ``.ssd`` file or an unpacked folder,
extracts archives into a plain temporary folder (always removed, on error and
Ctrl-C too), validates the system, plans the exchange (:mod:`cosim.plan`),
runs the FMI 2.0 initialization sequence and the loop (:mod:`cosim.stepping`),
streams the results to a CSV (or keeps them in memory,
:mod:`cosim.results`), feeds the streaming analysers at every communication
step (:mod:`cosim.analysers`) and terminates and frees every instance on
every path.

Experiment settings, first given wins: the arguments, the SSD
(``DefaultExperiment`` plus the step size annotation, see :mod:`cosim.ssp`),
the FMUs' ``DefaultExperiment`` (the smallest step, the largest stop time).
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import signal
import tempfile
import threading
import time as _time
import warnings
from dataclasses import dataclass
from pathlib import Path

from .plugins import hooks as plugin_hooks
from .analysers import AnalysisContext, SystemView, VariableInfo
from .errors import CosimError, CosimWarning, ExperimentError, InterruptedRun, SspError
from .instances import Instance, check_binary, load_model_description, read_interface
from .plan import (LOOP_TOLERANCE, MAX_LOOP_ITERATIONS, make_plan,
                   select_columns)
from .results import (CsvWriter, MemoryStore, package_versions, read_csv,
                      summary_json, write_summary)
from .ssp import extract_ssp, read_ssd, resolve_source
from .stepping import Runner

__all__ = ["simulate", "Result", "prepare", "load_system", "TEMP_PREFIX"]

#: Prefix of the master's temporary folders.
TEMP_PREFIX = "cosim-"

_log = logging.getLogger("cosim")


class Result:
    """The outcome of :func:`simulate`.

    Attributes
    ----------
    success : bool
        False when the run stopped early (``message`` says why).
    message : str
    summary : dict
        Exactly what the JSON summary holds (also without an output folder).
    metrics : dict
        The analysers' metrics (``summary["metrics"]``).
    csv_path, summary_path : Path or None
        The files written; None without an output folder.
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
    folder.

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
    for w in caught:
        warnings.warn_explicit(w.category(rename(str(w.message))),
                               w.category, w.filename, w.lineno)
    if error is not None:
        raise error
    return system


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
    if not path.exists():
        raise SspError([f"{path}: no such file or folder"])
    contained = False   # a loose SSD's relative sources may leave its folder
    if path.is_dir():
        ssd_file = path / "SystemStructure.ssd"
    elif path.suffix == ".ssd":
        ssd_file = path
    else:
        contained = True
        root.mkdir()
        extract_ssp(path, root)
        ssd_file = root / "SystemStructure.ssd"
        if not ssd_file.exists():
            raise SspError([f"{path}: archive has no SystemStructure.ssd at "
                            "its root"])
    ssd = read_ssd(ssd_file, contained=contained)
    problems, interfaces, dirs, models, seen = [], {}, {}, {}, {}
    for i, comp in enumerate(ssd.components):
        try:
            fmu = resolve_source(ssd_file.parent, comp.source,
                                 what=f"component {comp.name!r} source",
                                 contained=contained)
            if not fmu.is_file():
                raise SspError([f"component {comp.name!r}: FMU {comp.source!r}"
                                " not found"])
            if fmu not in seen:
                d = Path(workdir) / f"fmu{i}"
                d.mkdir()
                extract_ssp(fmu, d)
                seen[fmu] = (d, load_model_description(
                    fmu, f"component {comp.name!r}: "))
            dirs[comp.name], models[comp.name] = seen[fmu]
            check_binary(comp.name, dirs[comp.name], models[comp.name])
            interfaces[comp.name] = read_interface(models[comp.name])
        except SspError as e:
            problems.extend(e.problems)
    if problems:
        raise SspError(problems)
    return _System(ssd, interfaces, dirs, models)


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
             algorithm="gauss-seidel", set=None, record=None,
             output_interval=None, output_dir=None, analysers=None,
             progress=None, real_time=False, name=None,
             default_analysers=True, report=None, duration=None,
             loop_tolerance=LOOP_TOLERANCE,
             max_loop_iterations=MAX_LOOP_ITERATIONS) -> Result:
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
    set : dict, optional
        ``"instance.variable"`` -> value or text, applied after the SSD's
        parameter bindings.
    record : list of str, optional
        Glob patterns of ``instance.variable`` to record; None: all outputs.
    output_interval : float, optional
        s, an integer multiple of the step; None: every step.
    output_dir : str or Path, optional
        Where ``<name>.csv`` (streamed) and ``<name>.json`` go; None: nothing
        is written, the rows are kept in memory.
    analysers : list of Analyser, optional
        Streaming analysers (:mod:`cosim.analysers`) fed at every step, in
        addition to the plugins' ones for this system.
    progress : callable, optional
        ``progress(step, n_steps)`` after each step.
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

    Returns
    -------
    Result
        Also when the run fails after it started (``success`` False).

    Raises
    ------
    SspError, ExperimentError
        Invalid input (before any FMU is instantiated).
    """
    path = prepare(system, report)
    stem = name or path.stem
    out_dir = Path(output_dir) if output_dir is not None else None
    workdir = Path(tempfile.mkdtemp(prefix=TEMP_PREFIX))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            loaded = load_system(path, workdir)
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
                   (start, stop, h, n_steps, every), feeds)
        return run.execute(progress, real_time)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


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
        self._update = analyser.update

    def start(self):
        cols = self.columns
        ctx = AnalysisContext(tuple(c.name for c in cols),
                              tuple(c.unit for c in cols),
                              tuple(c.type for c in cols), self.view)
        self._guard(self.analyser.start, ctx)

    def update(self, t, values):
        if self.error is None:
            try:
                self._update(t, values)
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
                              "or the FMUs' DefaultExperiment")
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
    return start, stop, h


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
    k = round(interval / h)
    if k < 1 or not math.isfinite(interval) or (
            abs(interval / h - k) > 1e-9 * k):
        raise ExperimentError(f"output interval {interval!r} is not an "
                              f"integer multiple of the step size {h!r}")
    return k


class _Run:
    """One run: instances, results, analysers, summary; cleans up on every path."""

    def __init__(self, ssp_path, system, plan, columns, out_dir, stem,
                 experiment, feeds):
        self.ssp_path, self.system, self.plan = ssp_path, system, plan
        self.columns, self.out_dir, self.stem = columns, out_dir, stem
        self.start, self.stop, self.h, self.n_steps, self.every = experiment
        self.feeds = feeds
        self.instances = {}
        self.runner = None

    def execute(self, progress, real_time):
        if self.out_dir is None:
            csv_path, writer = None, MemoryStore(self.columns)
        else:
            csv_path = self.out_dir / f"{self.stem}.csv"
            writer = CsvWriter(csv_path, self.columns)
        wall0 = _time.perf_counter()
        success, message, complete = True, "run complete", True
        old = _install_sigterm()
        try:
            try:
                self._instantiate()
                self.runner = Runner(self.plan, self.instances, self.columns,
                                     [(f.columns, f.update) for f in self.feeds])
                self.runner.initialize(self.start, self.stop)
                for feed in self.feeds:
                    feed.start()
                pace = _pacer(self.start) if real_time else None
                self.runner.run(self.start, self.h, self.n_steps, writer,
                                self.every, _checking_signals(progress), pace)
            except CosimError as e:
                success, complete, message = False, False, str(e)
            except KeyboardInterrupt as e:
                sig = getattr(e, "signal_name", "SIGINT")
                t = self.runner.time if self.runner else self.start
                success, complete = False, False
                message = str(InterruptedRun(t if t is not None else self.start,
                                             sig))
            finally:
                if self.runner is not None:
                    self.runner.close()
                for inst in self.instances.values():
                    inst.close()
                writer.close()
            # still under the run's signal handlers: a second Ctrl-C cannot
            # lose the metrics or the summary
            metrics = {}
            if self.runner is not None and self.runner.time is not None:
                for feed in self.feeds:
                    metrics.update(feed.finish())
            wall = _time.perf_counter() - wall0
            return self._finish(writer, csv_path, success, complete, message,
                                wall, metrics)
        finally:
            _restore_sigterm(old)

    def _instantiate(self):
        for name in self.plan.instances:
            inst = Instance(name, self.system.fmu_dirs[name],
                            self.system.models[name])
            self.instances[name] = inst
            inst.instantiate()

    def _finish(self, writer, csv_path, success, complete, message, wall,
                metrics):
        steps = self.runner.steps if self.runner else 0
        reached = self.runner.time if self.runner else None
        sim = (reached - self.start) if reached is not None else 0.0
        summary = summary_json({
            "success": success, "complete": complete, "message": message,
            "ssp": str(self.ssp_path),
            "csv": csv_path.name if csv_path is not None else None,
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
            "steps": steps, "time_reached": reached, "rows": writer.rows,
            "wall_time": wall,
            "real_time_factor": (sim / wall) if wall > 0 else None,
            "versions": package_versions(), "metrics": metrics,
        })
        summary_path = None
        data = writer.data() if csv_path is None else None
        if self.out_dir is not None:
            summary_path = self.out_dir / f"{self.stem}.json"
            write_summary(summary_path, summary)
        return Result(summary, self.columns, csv_path, summary_path,
                      self.plan, data)


class _Interrupted(KeyboardInterrupt):
    """Raised between two steps after SIGINT or SIGTERM arrived."""

    def __init__(self, signal_name):
        super().__init__(signal_name)
        self.signal_name = signal_name


_PENDING_SIGNAL: list = []


def _install_sigterm():
    """Make SIGINT and SIGTERM only set a flag, checked between steps.

    A handler that raised at once would usually raise inside an FMU's Python
    code (pythonfmu runs it in this interpreter) and corrupt that FMU.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    _PENDING_SIGNAL.clear()

    def handler(signum, frame):
        _PENDING_SIGNAL.append(signal.Signals(signum).name)
    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def _restore_sigterm(old):
    if old is not None:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def _checking_signals(progress):
    """Wrap a progress callback so that a pending signal ends the run between steps."""
    def check(n, n_steps):
        if _PENDING_SIGNAL:
            raise _Interrupted(_PENDING_SIGNAL[0])
        if progress is not None:
            progress(n, n_steps)
    return check


def _pacer(start):
    wall0 = _time.perf_counter()

    def pace(t):
        ahead = (t - start) - (_time.perf_counter() - wall0)
        if ahead > 0:
            _time.sleep(ahead)
    return pace
