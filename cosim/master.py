"""The public entry point of the master: :func:`simulate`.

``simulate`` loads an ``.ssp`` archive, an ``.ssd`` file or an unpacked
folder, extracts archives into a plain temporary folder (always removed, on
error and Ctrl-C too), validates the system, plans the exchange
(:mod:`cosim.plan`), runs the FMI 2.0 initialization sequence and the loop
(:mod:`cosim.stepping`), streams the results (:mod:`cosim.results`) and
terminates and frees every instance on every path.

Experiment settings, first given wins: the arguments, the SSD
(``DefaultExperiment`` plus the step size annotation, see :mod:`cosim.ssp`),
the FMUs' ``DefaultExperiment`` (the smallest step, the largest stop time).

Analysis hook: after a run, every function in :data:`METRIC_PROVIDERS` is
called as ``f(columns, time, context) -> dict`` with the recorded data (read
back from the CSV) and a :class:`MetricContext`; the dicts are merged into the
summary's ``metrics``.
"""

from __future__ import annotations

import contextlib
import fnmatch
import math
import multiprocessing
import os
import shutil
import signal
import string
import tempfile
import threading
import time as _time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from . import plugins
from .errors import CosimError, ExperimentError, InterruptedRun, SspError
from .instances import (Instance, check_binary, load_model_description,
                        number_problem, read_interface)
from .plan import (LOOP_TOLERANCE, MAX_LOOP_ITERATIONS, make_plan,
                   select_columns)
from .results import CsvWriter, package_versions, read_csv, write_summary
from .ssp import ExtractionBudget, extract_ssp, read_ssd, resolve_source
from .stepping import Runner

__all__ = ["simulate", "RunResult", "MetricContext", "METRIC_PROVIDERS",
           "load_system", "make_workdir", "check_result_paths", "TEMP_PREFIX"]

#: Metric functions ``f(columns, time, context) -> dict`` run after each run.
METRIC_PROVIDERS = []
#: Prefix of the master's temporary folders.
TEMP_PREFIX = "cosim-"
#: Characters a work folder's path may hold (see :func:`make_workdir`).
_URI_SAFE = frozenset(string.ascii_letters + string.digits + "/_.-~ ")
#: Where a work folder goes when the temporary folder's path is not URI-safe.
_FALLBACK_BASES = ("/tmp", "/var/tmp", "/dev/shm")


def make_workdir():
    """A new, empty temporary folder for one run's extracted archives.

    Its path holds only letters, digits, ``/_.-~`` and the space: fmpy passes
    an FMU its resource folder as a ``file:`` URI that percent-encodes every
    other character, and pythonfmu 0.7.0 decodes only ``%20``, so an FMU in a
    folder named with ``+ % # @ = , & ' [`` or a non-ASCII letter would look
    for its resources in a folder that does not exist (and crash).  The
    folder is made in the usual temporary folder (``TMPDIR``) when that path
    is safe, else in the first safe and writable one of
    :data:`_FALLBACK_BASES`, else in the working directory.

    Raises
    ------
    CosimError
        If none of these places takes a new folder.
    """
    tried = []
    for base in _work_bases():
        try:
            return Path(tempfile.mkdtemp(prefix=TEMP_PREFIX, dir=base))
        except OSError as e:
            tried.append(f"{base} ({e.strerror or e})")
    raise CosimError(("cannot create a temporary folder in "
                      + ", ".join(tried)) if tried else
                     "no temporary folder with a path of plain characters")


def _work_bases():
    """Candidate parents of the work folder, URI-safe ones only, in order."""
    bases = [tempfile.gettempdir(), *_FALLBACK_BASES, os.getcwd()]
    for base in dict.fromkeys(os.path.abspath(b) for b in bases):
        if set(base) <= _URI_SAFE and os.path.isdir(base):
            yield base


@dataclass
class MetricContext:
    """What a metric provider may need besides the data."""

    ssp: str
    parameters: dict
    step_size: float
    start_time: float
    stop_time: float


@dataclass
class RunResult:
    """The outcome of :func:`simulate`.

    ``success`` is False when the run stopped early (``message`` says why);
    ``time`` and ``data`` (``{instance.variable: array}``) are filled when
    ``keep_data`` was asked for.
    """

    success: bool
    message: str
    csv_path: Path | None
    summary_path: Path | None
    steps: int
    stop_time_reached: float | None
    wall_time: float
    summary: dict = field(default_factory=dict)
    time: object = None
    data: dict | None = None
    plan: object = None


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
    one cap, :data:`~cosim.ssp.MAX_UNCOMPRESSED_SIZE`.  SIGTERM while it runs
    raises ``KeyboardInterrupt`` (no FMU code runs here), so that the
    caller's cleanup removes what was extracted (in a multiprocessing worker
    it removes `workdir` and ends the process, see :func:`_sigterm_cleans_up`).

    Returns
    -------
    _System
    """
    path = Path(path)
    root = Path(workdir) / "ssp"
    rename = _Renamer(root, path)
    system = error = None
    with warnings.catch_warnings(record=True) as caught, \
            _sigterm_cleans_up(workdir):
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
        Naming the first ``<out_dir>/<stem><suffix>`` that is a link, or a
        result path that exists and is not a regular file.
    """
    for suffix in RESULT_SUFFIXES:
        path = Path(out_dir) / f"{stem}{suffix}"
        if path.is_symlink():
            raise ExperimentError(f"{path} is a symbolic link; results are "
                                  "never written through one (remove it or "
                                  "choose another --output-dir)")
        if path.exists() and not path.is_file():
            raise ExperimentError(f"{path} exists and is not a file")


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
    if path.is_dir():
        ssd_file = path / "SystemStructure.ssd"
    elif path.suffix == ".ssd":
        ssd_file = path
    else:
        contained = True
        root.mkdir()
        extract_ssp(path, root, budget=budget)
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
            if not fmu.is_file():
                raise SspError([f"component {comp.name!r}: FMU {comp.source!r}"
                                + (" is a folder, not a file" if fmu.is_dir()
                                   else " not found")])
            if fmu not in seen:
                d = Path(workdir) / f"fmu{i}"
                d.mkdir()
                extract_ssp(fmu, d, budget=budget)
                md = load_model_description(fmu, f"component {comp.name!r}: ")
                check_binary(comp.name, d, md)
                seen[fmu] = (d, md, _interface(comp.name, fmu, md))
            dirs[comp.name], models[comp.name], interfaces[comp.name] = seen[fmu]
        except SspError as e:
            problems.extend(e.problems)
    if problems:
        raise SspError(problems)
    return _System(ssd, interfaces, dirs, models)


def _interface(name, fmu, md):
    """:func:`read_interface`, with a malformed number named by line and attribute."""
    try:
        return read_interface(md)
    except (ValueError, TypeError) as e:
        detail = number_problem(fmu) or str(e)
        raise SspError([f"component {name!r}: {fmu}: {detail}"]) from None


def simulate(ssp_path, *, start_time=None, stop_time=None, step_size=None,
             algorithm="gauss-seidel", overrides=None, record=None,
             output_interval=None, output_dir=None, progress=None,
             real_time=False, keep_data=False, metrics=True, name=None,
             duration=None, loop_tolerance=LOOP_TOLERANCE,
             max_loop_iterations=MAX_LOOP_ITERATIONS):
    """Run a co-simulation of an SSP system.

    Parameters
    ----------
    ssp_path : str or Path
        ``.ssp`` archive, ``.ssd`` file or a folder with
        ``SystemStructure.ssd``.
    start_time, stop_time, step_size : float, optional
        None: from the SSD, else from the FMUs (start 0).
    duration : float, optional
        Instead of `stop_time`: the stop time is the start time (given or
        from the SSD) plus this.
    algorithm : {"gauss-seidel", "jacobi", "jacobi-no-feedthrough"}, optional
    overrides : dict, optional
        ``"instance.variable"`` -> value or text (applied last).
    record : list of str, optional
        Glob patterns of ``instance.variable`` to record; None: all outputs.
    output_interval : float, optional
        Integer multiple of the step; None: every step.
    output_dir : str or Path, optional
        Where ``<name>.csv`` and ``<name>.json`` go; None: ``./results/<stem>``.
    progress : callable, optional
        ``progress(step, n_steps)`` after each step.
    real_time : bool, optional
        Pace the run to the wall clock.
    keep_data : bool, optional
        Keep the recorded data in memory (``RunResult.time``/``data``).
    metrics : bool, optional
        Run :data:`METRIC_PROVIDERS` (default True).
    name : str, optional
        Stem of the result files (default: the system's file stem).
    loop_tolerance, max_loop_iterations : optional
        Fixed-point iteration of algebraic loops (see :mod:`cosim.loops`).

    Returns
    -------
    RunResult
        Also when the run fails after it started (``success`` False).

    Raises
    ------
    SspError, ExperimentError
        Invalid input (before any FMU is instantiated).
    InterruptedRun
        Never: an interruption is reported in the result.
    """
    ssp_path = Path(ssp_path)
    plugins.plugins()
    stem = name or ssp_path.stem
    out_dir = Path(output_dir) if output_dir else Path("results") / stem
    workdir = make_workdir()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            system = load_system(ssp_path, workdir)
            plan = make_plan(system.ssd, system.interfaces,
                             algorithm=algorithm, overrides=overrides,
                             loop_tolerance=loop_tolerance,
                             max_loop_iterations=max_loop_iterations)
        for wmsg in caught:
            warnings.warn_explicit(wmsg.message, wmsg.category, wmsg.filename,
                                   wmsg.lineno)
        start, stop, h = _experiment(system, start_time, stop_time, step_size,
                                     duration)
        n_steps = _n_steps(start, stop, h)
        every = _every(output_interval, h)
        columns = select_columns(system.interfaces, record)
        run = _Run(ssp_path, system, plan, columns, out_dir, stem,
                   (start, stop, h, n_steps, every), keep_data)
        return run.execute(progress, real_time, metrics)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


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
    if not (math.isfinite(interval) and interval > 0):
        raise ExperimentError(f"output interval must be positive and finite; "
                              f"got {interval!r}")
    k = round(interval / h)
    if k < 1 or abs(interval / h - k) > 1e-9 * k:
        raise ExperimentError(f"output interval {interval!r} is not an "
                              f"integer multiple of the step size {h!r}")
    return k


class _Run:
    """One run: instances, results, summary; cleans up on every path."""

    def __init__(self, ssp_path, system, plan, columns, out_dir, stem,
                 experiment, keep):
        self.ssp_path, self.system, self.plan = ssp_path, system, plan
        self.columns, self.out_dir, self.stem = columns, out_dir, stem
        self.start, self.stop, self.h, self.n_steps, self.every = experiment
        self.keep = keep
        self.instances = {}
        self.runner = None

    def execute(self, progress, real_time, metrics):
        csv_path = self.out_dir / f"{self.stem}.csv"
        writer = CsvWriter(csv_path, self.columns, keep=self.keep)
        wall0 = _time.perf_counter()
        success, message, complete = True, "run complete", True
        old = _install_sigterm()
        try:
            self._instantiate()
            self.runner = Runner(self.plan, self.instances, self.columns)
            self.runner.initialize(self.start, self.stop)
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
            _restore_sigterm(old)
            if self.runner is not None:
                self.runner.close()
            for inst in self.instances.values():
                inst.close()
            writer.close()
        wall = _time.perf_counter() - wall0
        return self._finish(writer, csv_path, success, complete, message,
                            wall, metrics)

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
        summary = {
            "success": success, "complete": complete, "message": message,
            "ssp": str(self.ssp_path), "csv": csv_path.name,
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
            "versions": package_versions(), "metrics": {},
        }
        time, data = (writer.data() or (None, None))
        if metrics and METRIC_PROVIDERS and writer.rows:
            summary["metrics"] = self._metrics(csv_path, time, data)
        summary_path = self.out_dir / f"{self.stem}.json"
        write_summary(summary_path, summary)
        return RunResult(success, message, csv_path, summary_path, steps,
                         reached, wall, summary, time, data, self.plan)

    def _metrics(self, csv_path, time, data):
        if data is None:
            time, data = read_csv(csv_path)
        ctx = MetricContext(str(self.ssp_path),
                            {f"{a.instance}.{a.variable}": a.value
                             for a in self.plan.assignments},
                            self.h, self.start, self.stop)
        out = {}
        for f in METRIC_PROVIDERS:
            try:
                out.update(f(data, time, ctx))
            except Exception as e:  # a broken metric must not lose the run
                out[f"error:{getattr(f, '__name__', f)}"] = str(e)
        return out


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


@contextlib.contextmanager
def _sigterm_cleans_up(workdir):
    """While loading, SIGTERM with its default action first removes `workdir`.

    In a process of its own (the command line) it then raises
    :class:`_Interrupted`, so the caller's cleanup and message follow; in a
    worker of :mod:`multiprocessing` it ends the process by the same signal,
    as the default action would (a pool's terminate expects that).  A SIGTERM
    handler of the application, or SIGTERM ignored, is left alone.  Main
    thread only.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return

    def handler(signum, frame):
        if multiprocessing.parent_process() is None:
            raise _Interrupted(signal.Signals(signum).name)
        shutil.rmtree(workdir, ignore_errors=True)
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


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


def _matches(name, patterns):
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)
