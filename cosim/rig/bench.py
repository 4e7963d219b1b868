"""``cosim bench``: how fast is the master, and where does the time go.

Every figure is the median of ``--repeats`` runs, each kind measured in its
own fresh subprocess (``python -m cosim.rig.bench _worker KIND ...``; the
master's and the floor's runs one per process, taking turns), so a
failing FMU (pythonfmu reports Python exceptions as fmi2Fatal, after which a
process may not instantiate FMUs again) cannot take the bench down and every
memory figure starts from a clean interpreter.

Two configurations, each measured the same way (default
``ssp/rpbc_backlash.ssp``, 10 s at 5e-4 s):

``compiled``
    The archive as built (the kernels compiled by ``cosim build`` where a C
    compiler works) and the master's compiled inner loop (``prosthesis_rig_cosim._loop``).
``interpreted``
    The same system packaged from FMUs built as without a C compiler (the
    interpreted kernels, in ``<output-dir>/interpreted``) and the master's
    interpreted loop (``COSIM_LOOP=interpreted``): what a machine without a
    compiler gets.

Kinds measured in each:

``master``
    :func:`cosim.simulate` recording every output, with the plugins'
    analysers (the Sec. 5 metrics): what ``cosim run`` does.  ``wall_s`` is
    the whole call (extraction, instantiation, initialization, loop, CSV,
    summary); ``loop_s`` the stepping loop alone (from the first to the last
    call of the progress callback, scaled to all steps).
``floor``
    The same FMUs, extracted and initialized by the master's own code, then
    ``prosthesis_rig_cosim._loop.floor``: a minimal C loop making the master's FMI calls
    (the same sets, doSteps, gets and direct-feedthrough refreshes, through
    the FMUs' function pointers) and nothing else: no recording, no
    analysers, no progress.  A second, timed run times each call per FMU
    (``CLOCK_MONOTONIC``), which gives the split of the FMI time.
``fmpy``
    ``fmpy.ssp.simulate_ssp`` on the same archive, step and duration (it
    ignores the SSD's parameter bindings, so it runs another system; see
    ``fmpy_note`` in the output).

and once: ``monolithic``, :func:`prosthesis_rig_cosim.rig.monolithic.simulate_monolithic`
(the same closed loop from ``components`` alone, no FMI), and ``memory``,
the peak RSS (``ru_maxrss``) of a compiled master run of 10 s and of 60 s
simulated.

Figures of each configuration in ``bench.json`` (``compiled``,
``interpreted``): ``real_time_factor`` = simulated time / master wall,
``vs_fmpy`` = master wall / fmpy wall, ``vs_floor`` = master loop / floor
loop (the median of each master run over the floor run that follows it;
``vs_floor_of_medians``: the ratio of the two medians; ``runs_loop_s``: every
run's loop, in the order they ran), ``vs_monolithic`` =
master loop / monolithic loop, and
``time_split_s``: the master's wall time cut into setup and teardown, the
FMI calls (the floor, per FMU and call) and the master's own work in the loop
(recording, CSV hand-over, analysers, progress: master loop - floor).

``cpu_s`` gives the processor times of the master's process (not of its CSV
writer process) and of the floor, with the real-time factor and vs_floor
they imply: on a loaded machine wall times stretch with the load, processor
times much less.

``goals`` in ``bench.json`` lists the project's targets (``GOALS``): each with
what it means, the measured value and ``met`` (true, false, or null when not
measured).  Figures are wall-clock times: on a shared machine they depend on
its load, which ``load_average`` records (``os.getloadavg`` before and after).

Each run is the first of a fresh process, as ``cosim run`` is; the bench
first writes the bytecode caches of the master and the components
(``bytecode_cached``: whether it could), as any run after the first has them,
also where ``PYTHONDONTWRITEBYTECODE`` keeps Python from writing them.

``machine`` records what the figures were measured on: the processor's
name, the cores, the Python, and ``reference_s``, the median time of a fixed
pure-Python workload (:func:`machine_reference`) that involves none of the
project's code: a rough guide between two machines.  ``reference_s_after``
is the same workload once the bench is done: a shared machine can change its
speed during a bench (a neighbour on the host), and figures taken while it
did compare with neither value alone.  On a shared host that small loop does
not see every slow state: the development machine has run the floor at half
its speed while the reference workload took its fast time (docs/speed.md).
``floor_instructions_per_s`` of each configuration (:func:`floor_speed`,
where valgrind counted the instructions) is the machine's speed on this very
code during the bench; two benches of one build compare through it.

``--soak`` adds a 600 s run checking flat memory (RSS sampled during the run)
and no drift of the knee range and peak ground force over the strides.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from prosthesis_rig_cosim.rig.commands import HelpFormatter, interruptible
from prosthesis_rig_components.sampling import SAMPLE_PERIOD

__all__ = ["register", "run_bench", "summary_lines", "floor_run", "stride_stats", "rss_mb",
           "peak_rss_mb", "build_interpreted", "initialized_runner", "machine_reference", "machine_record",
           "floor_command", "floor_speed",
           "CONFIGURATIONS", "DEFAULT_SSP"]

#: The configurations measured: name -> environment of the master's process.
CONFIGURATIONS = {"compiled": {}, "interpreted": {"COSIM_LOOP": "interpreted"}}
#: The archive benchmarked by default.
DEFAULT_SSP = Path(__file__).resolve().parents[2] / "ssp" / "rpbc_backlash.ssp"
#: Where ``bench.json`` goes without ``--output-dir`` (relative to the working folder).
DEFAULT_OUTPUT_DIR = Path("results") / "bench"
_MARK = "BENCH-JSON:"
_RAMP_END = 2.0   # s; strides before this are skipped by stride_stats


# -- the machine ---------------------------------------------------------------

def machine_reference(repeats=5, n=1_000_000):
    """Median wall time (s) of a fixed interpreted workload: ``n`` multiply-adds
    of floats and ``n`` calls of a small function, like the adapters' per-step Python."""
    def scale(x):
        return x * 0.5

    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        total = 0.0
        for i in range(n):
            total += scale(i * 1.5)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def processor_name():
    """The processor's model name (``/proc/cpuinfo`` where there is one)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_record():
    """What a bench ran on: processor, cores, Python, and :func:`machine_reference`."""
    return {"processor": processor_name(), "cores": os.cpu_count(),
            "python": platform.python_version(), "reference_s": machine_reference()}


# -- memory ------------------------------------------------------------------

def peak_rss_mb():
    """Peak resident set size of this process so far (MB, ``ru_maxrss``)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb():
    """Current resident set size of this process (MB, ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1024.0 ** 2


# -- physics checks over strides -----------------------------------------------

def stride_stats(time_, phase, q3, fe, *, after=_RAMP_END):
    """Knee range (rad) and peak ground force (N) of every complete stride.

    Strides are cut where the gait ``phase`` wraps from ~1 to ~0; strides
    starting before ``after`` seconds are skipped (the ramp).

    Returns
    -------
    dict
        ``start`` (s), ``knee_range`` (rad), ``peak_fe`` (N): arrays, one entry
        per complete stride.
    """
    time_, phase = np.asarray(time_), np.asarray(phase)
    cuts = np.flatnonzero(np.diff(phase) < -0.5) + 1
    starts, ranges, peaks = [], [], []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if time_[a] < after:
            continue
        starts.append(time_[a])
        ranges.append(float(np.ptp(q3[a:b])))
        peaks.append(float(np.max(fe[a:b])))
    return {"start": np.array(starts), "knee_range": np.array(ranges),
            "peak_fe": np.array(peaks)}


# -- the floor loop ----------------------------------------------------------------

#: The calls timed by the floor, in the order of ``prosthesis_rig_cosim._loop.floor``'s lists.
FLOOR_CALLS = ("refresh", "set", "do_step", "get")


@contextlib.contextmanager
def initialized_runner(ssp_path, duration, *, compiled=None):
    """A :class:`prosthesis_rig_cosim.stepping.Runner` over fresh instances of the archive's FMUs,
    initialized for `duration` s from the SSD's start time, recording nothing.

    Yields ``(runner, start)``; the instances and the work folder go on exit.
    ``compiled`` as for the Runner.
    """
    import shutil

    from prosthesis_rig_cosim import stepping
    from prosthesis_rig_cosim.instances import Instance
    from prosthesis_rig_cosim.master import load_system, make_workdir
    from prosthesis_rig_cosim.plan import make_plan

    work = make_workdir()
    instances = {}
    try:
        system = load_system(ssp_path, work)
        plan = make_plan(system.ssd, system.interfaces)
        for name in plan.instances:
            instances[name] = Instance(name, system.fmu_dirs[name], system.models[name])
            instances[name].instantiate()
        runner = stepping.Runner(plan, instances, [], compiled=compiled)
        start = system.ssd.default_experiment.start_time or 0.0
        runner.initialize(start, start + duration)
        try:
            yield runner, start
        finally:
            runner.close()
    finally:
        for inst in instances.values():
            inst.close()
        shutil.rmtree(work, ignore_errors=True)


def floor_run(ssp_path, duration, step_size, *, timed=False):
    """Run the minimal C loop (``prosthesis_rig_cosim._loop.floor``) over the archive's FMUs once.

    Parameters
    ----------
    ssp_path : path
        The archive.
    duration, step_size : float
        Simulated time and communication step (s).
    timed : bool
        Time each FMI call per FMU (slower; for the split of the time).

    Returns
    -------
    dict
        ``loop_s``, ``steps``, ``final`` ({instance.variable: value} of the
        exchanged outputs) and, if timed, ``calls_s``: instance ->
        {refresh, set, do_step, get: seconds}.

    Raises
    ------
    RuntimeError
        If ``prosthesis_rig_cosim._loop`` is not built.
    """
    from prosthesis_rig_cosim import stepping

    with initialized_runner(ssp_path, duration) as (runner, start):
        n = int(round(duration / step_size))
        t0, c0 = time.perf_counter(), time.process_time()
        spent = stepping.floor_loop(runner, start, step_size, n, timed)
        loop, loop_cpu = time.perf_counter() - t0, time.process_time() - c0
        plan = runner.plan
        final = {f"{i}.{v}": float(runner.buf[k]) for k, (i, v) in enumerate(plan.slots)}
    out = {"loop_s": loop, "loop_cpu_s": loop_cpu, "steps": n, "final": final}
    if timed:
        out["calls_s"] = {name: dict(zip(FLOOR_CALLS, row))
                          for name, row in zip(plan.instances, spent)}
    return out


def build_interpreted(ssp, folder, report=None):
    """The archive `ssp` packaged from FMUs built as without a C compiler.

    The FMUs go to ``folder/fmus`` (built with ``CC=/bin/false`` and an empty
    kernel cache, so they carry the interpreted kernels only), the archive to
    ``folder/<name>.ssp``; `ssp` must be one of the rig's scenarios.
    """
    from prosthesis_rig_cosim.rig import build, systems

    folder = Path(folder)
    old_cache, old_cc = build._kernel_cache_dir, os.environ.get("CC")
    build._kernel_cache_dir = lambda: folder / "no-kernel-cache"
    os.environ["CC"] = "/bin/false"
    try:
        fmus = build.build_all(folder / "fmus", report=None)
    finally:
        build._kernel_cache_dir = old_cache
        if old_cc is None:
            os.environ.pop("CC", None)
        else:
            os.environ["CC"] = old_cc
    return systems.package(folder / Path(ssp).name, fmus, report=report)


# -- workers (each in a fresh subprocess) ------------------------------------------

def master_once(ssp, duration, step, out_dir, **options) -> dict:
    """One master run as the bench times it: ``wall_s`` (the whole ``simulate``
    call), ``loop_s`` (from the first to the last progress call, scaled to every
    step), their processor times ``cpu_s`` and ``loop_cpu_s``, and the ``csv``.
    `options` go to :func:`~prosthesis_rig_cosim.master.simulate`."""
    from prosthesis_rig_cosim import simulate

    marks = []   # (step, wall, cpu) at the first and the last progress call

    def progress(k, total):
        if not marks or k == total:
            marks.append((k, time.perf_counter(), time.process_time()))

    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(ssp, stop_time=duration, step_size=step, output_dir=out_dir,
                   progress=progress, **options)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if not res.success:
        raise RuntimeError(f"master run failed: {res.message}")
    (k0, wall0, cpu0), (k1, wall1, cpu1) = marks[0], marks[-1]
    scale = res.summary["steps"] / max(k1 - k0, 1)
    return {"wall_s": wall, "loop_s": (wall1 - wall0) * scale,
            "cpu_s": cpu, "loop_cpu_s": (cpu1 - cpu0) * scale,
            "csv": str(res.csv_path)}


def _final_values(csv_path):
    from prosthesis_rig_cosim.results import read_csv

    _, cols = read_csv(csv_path)
    return {k: float(v[-1]) for k, v in cols.items()}, cols


def _worker_master(a):
    runs = [master_once(a.ssp, a.duration, a.step, Path(a.out) / f"master{i}")
            for i in range(a.repeats)]
    final, _ = _final_values(runs[-1]["csv"])
    return {key: [r[key] for r in runs] for key in ("wall_s", "loop_s", "cpu_s", "loop_cpu_s")} | {
        "final": final, "peak_rss_mb": peak_rss_mb()}


def _worker_floor(a):
    runs = [floor_run(a.ssp, a.duration, a.step) for _ in range(a.repeats)]
    out = {"loop_s": [r["loop_s"] for r in runs], "loop_cpu_s": [r["loop_cpu_s"] for r in runs],
           "final": runs[-1]["final"]}
    if a.timed:
        timed = floor_run(a.ssp, a.duration, a.step, timed=True)
        out |= {"timed_loop_s": timed["loop_s"], "calls_s": timed["calls_s"]}
    return out


def _worker_interpreted(a):
    import warnings
    warnings.simplefilter("ignore")
    return {"ssp": str(build_interpreted(a.ssp, a.out))}


def _worker_fmpy(a):
    from fmpy.ssp.simulation import simulate_ssp

    walls, result, error = [], None, None
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        try:
            result = simulate_ssp(str(a.ssp), stop_time=a.duration, step_size=a.step)
        except Exception as e:  # report why fmpy fails, precisely
            error = f"{type(e).__name__}: {e}"
            break
        walls.append(time.perf_counter() - t0)
    out = {"wall_s": walls, "error": error}
    if result is not None:
        out["final"] = {n: float(result[n][-1]) for n in result.dtype.names if n != "time"}
        out["rows"] = int(len(result))
    return out


def _worker_monolithic(a):
    from prosthesis_rig_cosim.rig.monolithic import parameters_from_ssp, simulate_monolithic

    params = parameters_from_ssp(a.ssp)
    walls, res = [], None
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        res = simulate_monolithic(params, stop_time=a.duration, step_size=a.step)
        walls.append(time.perf_counter() - t0)
    return {"loop_s": walls, "final": {"plant.q3": res.final_state[2],
                                       "plant.q1": res.final_state[0]}}


def _worker_memory(a):
    master_once(a.ssp, a.duration, a.step, Path(a.out) / f"mem{a.duration:g}")
    return {"peak_rss_mb": peak_rss_mb()}


def _worker_soak(a):
    from prosthesis_rig_cosim import simulate

    samples = []
    every = max(1, int(round(10.0 / a.step)))   # RSS every 10 s simulated

    def progress(k, total):   # called every few steps: sample at the first call past each mark
        if k >= every * (len(samples) + 1):
            samples.append(((k * a.step), rss_mb()))

    out_dir = Path(a.out) / "soak"
    res = simulate(a.ssp, stop_time=a.duration, step_size=a.step, output_dir=out_dir,
                   record=["gait.phase", "plant.q3", "plant.Fe"], output_interval=2 * a.step,
                   progress=progress)
    t, cols = res.time, res.data
    st = stride_stats(t, cols["gait.phase"], cols["plant.q3"], cols["plant.Fe"])
    return {"success": res.success, "message": res.message, "wall_s": res.summary["wall_time"],
            "rss_samples": samples, "peak_rss_mb": peak_rss_mb(),
            "finite": bool(np.all(np.isfinite(cols["plant.q3"]))),
            "stride_start": st["start"].tolist(), "knee_range": st["knee_range"].tolist(),
            "peak_fe": st["peak_fe"].tolist()}


_WORKERS = {"master": _worker_master, "floor": _worker_floor, "fmpy": _worker_fmpy,
            "interpreted": _worker_interpreted,
            "monolithic": _worker_monolithic, "memory": _worker_memory, "soak": _worker_soak}


def _worker_main(argv):
    p = argparse.ArgumentParser(prog="prosthesis_rig_cosim.rig.bench _worker")
    p.add_argument("kind", choices=sorted(_WORKERS))
    p.add_argument("--ssp", type=Path, required=True)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--step", type=float, required=True)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--timed", action="store_true", help="floor: also time each FMI call")
    a = p.parse_args(argv)
    import warnings
    warnings.simplefilter("ignore")
    out = _WORKERS[a.kind](a)
    print(_MARK + json.dumps(out))
    return 0


def _worker_command(kind, ssp, duration, step, repeats, out, *extra):
    return [sys.executable, "-m", "prosthesis_rig_cosim.rig.bench", "_worker", kind, "--ssp", str(ssp),
            "--duration", repr(duration), "--step", repr(step), "--repeats", str(repeats),
            "--out", str(out), *extra]


def floor_command(ssp, duration, step, out):
    """The command of a process that runs the floor once (its figures printed as JSON)."""
    return _worker_command("floor", Path(ssp).resolve(), duration, step, 1, out)


def _spawn(kind, ssp, duration, step, repeats, out, *extra, timeout=None, env=None):
    cmd = _worker_command(kind, ssp, duration, step, repeats, out, *extra)
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, **(env or {}),
               PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    for line in proc.stdout.splitlines():
        if line.startswith(_MARK):
            return json.loads(line[len(_MARK):])
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": f"worker {kind} exited with {proc.returncode}: {tail}"}


# -- the bench ---------------------------------------------------------------------------

def _median(xs):
    return statistics.median(xs) if xs else None


def _ratio(a, b):
    return a / b if (a is not None and b) else None


def _paired_ratio(a, b):
    """The median of ``a[i] / b[i]``: runs taken in turns compared with their neighbour.

    A ratio of two medians takes its numerator and denominator from different
    moments of the bench; when the machine changes speed between them (as the
    shared host does within seconds, docs/speed.md) it moves with that change.
    A pair of adjacent runs shares the moment, and the median drops the pair
    a change fell between.
    """
    ratios = [x / y for x, y in zip(a or [], b or []) if x is not None and y]
    return _median(ratios)


def _max_diff(a, b):
    keys = sorted(set(a or {}) & set(b or {}))
    return max((abs(a[k] - b[k]) for k in keys), default=None), len(keys)


def run_bench(ssp=DEFAULT_SSP, *, duration=10.0, step=SAMPLE_PERIOD, repeats=3, output_dir=None,
              memory=True, fmpy=True, soak=False, soak_duration=600.0, instructions=True,
              report=print):
    """Measure everything and return the bench dict (also written as bench.json).

    Parameters
    ----------
    ssp : path
        The archive to run (default ``ssp/rpbc_backlash.ssp``).
    duration, step : float
        Simulated time and communication step (s).
    repeats : int
        Runs per kind; each figure is their median.
    output_dir : path, optional
        Where ``bench.json`` and the runs' results go; None: ``results/bench``.
    memory, fmpy, soak, instructions : bool
        Include the 10 s / 60 s memory runs, the FMPy comparison, the soak run,
        the floor's instructions per step by part (where valgrind is installed).
    soak_duration : float
        Simulated time of the soak run (s).
    report : callable or None
        Called with one line per finished measurement.
    """
    from prosthesis_rig_cosim.rig.build import compile_bytecode   # not in the workers' imports

    out = Path(output_dir or DEFAULT_OUTPUT_DIR)
    out.mkdir(parents=True, exist_ok=True)
    say = report or (lambda s: None)
    bench = {"ssp": str(ssp), "duration_s": duration, "step_size_s": step,
             "repeats": repeats, "steps": int(round(duration / step)),
             "bytecode_cached": compile_bytecode(),
             "load_average": {"before": list(os.getloadavg())},
             "machine": machine_record()}
    say(f"machine: {bench['machine']['processor']}, reference workload "
        f"{bench['machine']['reference_s']:.3f} s")
    mono = _spawn("monolithic", ssp, duration, step, repeats, out)
    say("monolithic done")
    archives = {"compiled": {"ssp": str(ssp)},
                "interpreted": _spawn("interpreted", ssp, duration, step, 1,
                                      out / "interpreted")}
    for name, env in CONFIGURATIONS.items():
        archive = archives[name]
        if archive.get("error"):
            bench[name] = {"errors": {"build": archive["error"]}}
            say(f"{name}: {archive['error']}")
            continue
        path = archive["ssp"]
        m, f = _master_and_floor(path, duration, step, repeats, out / name, env)
        fp = _spawn("fmpy", path, duration, step, repeats, out / name, env=env) if fmpy else {}
        bench[name] = dict(_figures(m, f, mono, fp, duration), ssp=path)
        say(f"{name}: master wall {_shown(bench[name]['master_wall_s'], '.3f')} s, "
            f"real-time factor {_shown(bench[name]['real_time_factor'], '.2f')}")
        if instructions:
            bench[name]["instructions"] = _instructions(path, duration, step, out / name)
            bench[name]["floor_instructions_per_s"] = floor_speed(bench[name], bench["steps"])
            say(f"{name}: instructions counted")
    bench["monolithic_loop_s"] = _median(mono.get("loop_s", []))
    if memory:
        m10 = _spawn("memory", ssp, 10.0, step, 1, out)
        m60 = _spawn("memory", ssp, 60.0, step, 1, out)
        bench["peak_rss_mb_10s"] = m10.get("peak_rss_mb")
        bench["peak_rss_mb_60s"] = m60.get("peak_rss_mb")
        bench["memory_growth_mb_10s_to_60s"] = _diff(m60.get("peak_rss_mb"),
                                                     m10.get("peak_rss_mb"))
        say(f"memory: {bench['peak_rss_mb_10s']} MB (10 s), {bench['peak_rss_mb_60s']} MB (60 s)")
    if soak:
        bench["soak"] = _soak_figures(_spawn("soak", ssp, soak_duration, step, 1, out))
    bench["load_average"]["after"] = list(os.getloadavg())
    bench["machine"]["reference_s_after"] = machine_reference()
    bench["goals"] = _goals(bench)
    (out / "bench.json").write_text(json.dumps(bench, indent=2, sort_keys=True) + "\n")
    return bench


def _diff(a, b):
    return None if a is None or b is None else a - b


def floor_speed(figures: dict, steps: int) -> float | None:
    """Instructions per second of the floor's loop: the instructions per step counted by
    callgrind times `steps`, over the floor's median wall time.

    The machine's speed on this very kind of code (six FMUs' binaries, the
    interpreter, the compiled kernels), in the state it was in during the
    bench.  The reference workload, a small loop, does not see every slow
    state of a shared host (docs/speed.md): two boots compare by this figure.
    None where the instructions were not counted.
    """
    per_step = (figures.get("instructions") or {}).get("per_step") or {}
    total, floor = per_step.get("total"), figures.get("floor_loop_s")
    if not total or not floor:
        return None
    return total * steps / floor


#: Simulated time of the floor's and the master's runs counted by callgrind (s): counts
#: repeat, so one short run of each.
INSTRUCTIONS_DURATION = 1.0


def _instructions(ssp, duration, step, out):
    """The floor's instructions per step by part (:mod:`prosthesis_rig_cosim.rig.instructions`) and the
    master loop's in all, over `duration` (at most :data:`INSTRUCTIONS_DURATION`), or why not."""
    from prosthesis_rig_cosim.rig import instructions

    if not instructions.available():
        return {"skipped": "valgrind is not installed (Debian's package valgrind)"}
    work = Path(out) / "instructions"
    work.mkdir(parents=True, exist_ok=True)
    duration = min(duration, INSTRUCTIONS_DURATION)
    steps = int(round(duration / step))
    try:
        counted = instructions.measure(floor_command(ssp, duration, step, work), steps, work)
        master = instructions.count(
            _worker_command("master", Path(ssp).resolve(), duration, step, 1, work / "master"),
            work, instructions.MASTER_FUNCTION)
    except (RuntimeError, OSError, subprocess.CalledProcessError) as error:
        return {"error": str(error).strip().splitlines()[0][:300]}
    counted["master_loop_per_step"] = instructions.total_per_step(master, steps)
    counted["vs_floor"] = counted["master_loop_per_step"] / counted["per_step"]["total"]
    return counted


def _master_and_floor(ssp, duration, step, repeats, out, env):
    """The master's and the floor's runs, one per fresh process, in turns.

    Taking turns (master, floor, master, floor, ...) lets a change of the
    machine's speed during the bench (a neighbour on the other core) weigh on
    both alike: ``vs_floor`` compares each master run with the floor run right
    after it (:func:`_paired_ratio`).  The last floor
    process also times each FMI call (``calls_s``).  Returns the two workers'
    outputs merged: lists of every run's figures, the last run's final values.
    """
    masters, floors = [], []
    for i in range(repeats):
        masters.append(_spawn("master", ssp, duration, step, 1, out / f"run{i}", env=env))
        extra = ("--timed",) if i == repeats - 1 else ()
        floors.append(_spawn("floor", ssp, duration, step, 1, out, *extra, env=env))
    return _merged(masters), _merged(floors)


def _merged(outputs):
    """One worker output from several: list figures joined, the rest from the last
    run (``peak_rss_mb``: the largest), the first error if any."""
    merged = {}
    for output in outputs:
        if output.get("error"):
            return {"error": output["error"]}
        for key, value in output.items():
            if isinstance(value, list):
                merged.setdefault(key, []).extend(value)
            elif key == "peak_rss_mb":
                merged[key] = max(value, merged.get(key, value))
            else:
                merged[key] = value
    return merged


def _figures(m, f, mono, fp, duration):
    """The figures of one configuration from its workers' outputs."""
    wall, loop = _median(m.get("wall_s", [])), _median(m.get("loop_s", []))
    floor = _median(f.get("loop_s", []))
    mono_loop, fp_wall = _median(mono.get("loop_s", [])), _median(fp.get("wall_s", []))
    errors = {k: v["error"] for k, v in (("master", m), ("floor", f), ("monolithic", mono),
                                         ("fmpy", fp)) if v.get("error")}
    d_floor, n_floor = _max_diff(m.get("final"), f.get("final"))
    d_fmpy, _ = _max_diff(m.get("final"), fp.get("final"))
    d_mono, _ = _max_diff(m.get("final"), mono.get("final"))
    return {
        "errors": errors,
        "master_wall_s": wall, "master_loop_s": loop,
        "real_time_factor": _ratio(duration, wall),
        "real_time_factor_loop": _ratio(duration, loop),
        "floor_loop_s": floor, "fmpy_wall_s": fp_wall,
        "vs_fmpy": _ratio(wall, fp_wall),
        "vs_floor": _paired_ratio(m.get("loop_s"), f.get("loop_s")),
        "vs_floor_of_medians": _ratio(loop, floor),
        "runs_loop_s": {"master": m.get("loop_s", []), "floor": f.get("loop_s", [])},
        "vs_monolithic": _ratio(loop, mono_loop),
        "peak_rss_mb": m.get("peak_rss_mb"),
        "cpu_s": _cpu_figures(m, f, duration),
        "time_split_s": _split(wall, loop, floor, f),
        "final_state_max_abs_diff_vs_master": {
            "floor": d_floor, "fmpy": d_fmpy, "monolithic": d_mono,
            "compared_values": n_floor},
        "fmpy_note": ("fmpy.ssp.simulate_ssp ignores the SSD's ParameterBindings (.ssv and "
                      "inline), starts connected inputs at 0.0 and steps Jacobi: it ran the "
                      "archive with FMU default parameters (not the scenario's), so its wall "
                      "time is for another system and its results differ"),
    }


def _cpu_figures(m, f, duration):
    """Processor time of the master's process (its writer process excluded) and of
    the floor: on a loaded machine wall times stretch, these much less."""
    cpu, loop = _median(m.get("cpu_s", [])), _median(m.get("loop_cpu_s", []))
    floor = _median(f.get("loop_cpu_s", []))
    return {"master": cpu, "master_loop": loop, "floor_loop": floor,
            "real_time_factor": _ratio(duration, cpu),
            "vs_floor": _paired_ratio(m.get("loop_cpu_s"), f.get("loop_cpu_s"))}


def _split(wall, loop, floor, f):
    """The master's wall time cut into its parts (s).

    ``fmi_calls`` is the floor's loop; ``fmi_calls_per_fmu`` the seconds of
    each FMU's calls in the floor's timed run (``fmi_calls_timed_run``: that
    run's loop, a little slower for the timing); ``master_in_loop`` is what
    the master adds inside the loop (recording, CSV hand-over, analysers,
    progress).
    """
    per_fmu = f.get("calls_s") or {}
    return {
        "setup_and_teardown": _diff(wall, loop),
        "fmi_calls": floor,
        "fmi_calls_timed_run": f.get("timed_loop_s"),
        "fmi_calls_per_fmu": per_fmu,
        "do_step_total": sum(r["do_step"] for r in per_fmu.values()) if per_fmu else None,
        "master_in_loop": _diff(loop, floor),
    }


def _soak_figures(s):
    if s.get("error"):
        return s
    kr, pf = np.array(s["knee_range"]), np.array(s["peak_fe"])
    rss = [r for _, r in s["rss_samples"]]
    k = max(1, len(kr) // 5)
    return {"success": s["success"], "message": s["message"], "wall_s": s["wall_s"],
            "strides": len(kr), "finite": s["finite"],
            "rss_first_mb": rss[0] if rss else None, "rss_last_mb": rss[-1] if rss else None,
            "rss_growth_mb": (rss[-1] - rss[0]) if rss else None,
            "knee_range_deg_first_fifth": float(np.degrees(kr[:k].mean())) if len(kr) else None,
            "knee_range_deg_last_fifth": float(np.degrees(kr[-k:].mean())) if len(kr) else None,
            "peak_fe_first_fifth": float(pf[:k].mean()) if len(pf) else None,
            "peak_fe_last_fifth": float(pf[-k:].mean()) if len(pf) else None}


#: The project's speed and memory targets: (figure in bench.json, comparison, limit, meaning);
#: a dotted figure is one of a configuration.
GOALS = (
    ("compiled.real_time_factor", ">=", 18.0,
     "simulated time / master wall time, compiled FMUs and loop, every output recorded, "
     "metrics on (at low load, on a machine whose reference workload is 0.10 s or less)"),
    ("interpreted.real_time_factor", ">=", 3.2,
     "the same with the interpreted kernels and loop (a machine without a C compiler)"),
    ("compiled.vs_fmpy", "<=", 0.25,
     "master wall / FMPy simulate_ssp wall on the same archive"),
    ("compiled.vs_floor", "<=", 1.15,
     "master loop / the minimal C loop making the same FMI calls without recording"),
    ("compiled.instructions.vs_floor", "<=", 1.15,
     "the master loop's instructions per step / the floor's (callgrind): vs_floor without "
     "the machine's load"),
    ("compiled.instructions.per_step.total", "<=", 200_000.0,
     "instructions per step of the floor (callgrind): master, crossing, FMUs' Python, "
     "kernels; independent of the machine's load and speed"),
    ("memory_growth_mb_10s_to_60s", "<", 5.0,
     "peak RSS of a 60 s run minus a 10 s run, MB: memory stays flat"),
)


def _figure(b, dotted):
    for key in dotted.split("."):
        b = b.get(key) if isinstance(b, dict) else None
    return b


def _goals(b):
    """Each target of ``GOALS`` with its measured value and whether it is met.

    ``met`` is None when the figure was not measured (e.g. ``--no-fmpy``).
    """
    compare = {">=": lambda v, lim: v >= lim, "<=": lambda v, lim: v <= lim,
               "<": lambda v, lim: v < lim}
    rows = []
    for figure, op, limit, meaning in GOALS:
        value = _figure(b, figure)
        rows.append({"goal": f"{figure} {op} {limit:g}", "meaning": meaning, "value": value,
                     "met": None if value is None else bool(compare[op](value, limit))})
    return rows


def _shown(value, fmt):
    """`value` formatted by `fmt`, or a dash as wide when it was not measured."""
    if value is None:
        width = fmt.split(".")[0]
        return "-".rjust(int(width)) if width else "-"
    return format(value, fmt)


def instructions_table(kind, counted) -> list[str]:
    """The instruction split of one configuration as table lines."""
    from prosthesis_rig_cosim.rig.instructions import table_lines

    return table_lines(kind, counted)


def summary_lines(bench) -> list[str]:
    """What ``cosim bench`` prints at the end: the machine, both configurations, the goals."""
    machine = bench["machine"]
    lines = [f"machine: {machine['processor']}, {machine['cores']} cores, Python "
             f"{machine['python']}, reference workload {machine['reference_s']:.3f} s "
             f"before, {machine.get('reference_s_after', math.nan):.3f} s after; "
             f"load {bench['load_average']['before'][0]:.2f} before, "
             f"{bench['load_average'].get('after', [math.nan])[0]:.2f} after",
             f"{'configuration':13s} {'wall s':>7s} {'RTF':>6s} {'floor s':>8s} "
             f"{'vs_floor':>8s} {'vs_fmpy':>8s}  errors"]
    for name in CONFIGURATIONS:
        c = bench.get(name, {})
        errors = "; ".join(f"{k}: {v}" for k, v in c.get("errors", {}).items()) or "none"
        lines.append(f"{name:13s} {_shown(c.get('master_wall_s'), '7.3f')} "
                     f"{_shown(c.get('real_time_factor'), '6.2f')} "
                     f"{_shown(c.get('floor_loop_s'), '8.3f')} "
                     f"{_shown(c.get('vs_floor'), '8.3f')} {_shown(c.get('vs_fmpy'), '8.3f')}"
                     f"  {errors}")
    for name in CONFIGURATIONS:
        counted = bench.get(name, {}).get("instructions") or {}
        if "per_step" in counted:
            lines.extend(instructions_table(f"{name} floor", counted))
            lines.append(f"  {name} master loop: {counted['master_loop_per_step']:,.0f} "
                         f"instructions per step, {counted['vs_floor']:.3f} x the floor's")
            speed = bench[name].get("floor_instructions_per_s")
            if speed:
                lines.append(f"  {name} floor ran at {speed / 1e9:.2f} G instructions/s "
                             f"(this machine's speed on this code, as the bench found it)")
        elif counted:
            lines.append(f"{name} floor instructions: {counted.get('skipped') or counted.get('error')}")
    for goal in bench["goals"]:
        verdict = {True: "met", False: "not met", None: "not measured"}[goal["met"]]
        lines.append(f"goal {goal['goal']}: {_shown(goal['value'], '.3g')}, {verdict}")
    return lines


# -- CLI -------------------------------------------------------------------------------

def register(subparsers):
    """Add ``cosim bench`` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "bench", help="measure the master's speed and memory",
        description="Benchmark the master on an SSP archive, compiled and interpreted, against "
                    "FMPy, a minimal C loop making the exchange's FMI calls without recording "
                    "(the floor) and the same closed loop without FMI; write bench.json.",
        epilog="examples:\n  cosim bench\n  cosim bench --duration 2 --repeats 1 "
               "--no-memory --output-dir /tmp/bench\n  cosim bench --soak",
        formatter_class=HelpFormatter)
    p.add_argument("ssp", nargs="?", type=Path, default=DEFAULT_SSP,
                   help="archive (default: ssp/rpbc_backlash.ssp)")
    p.add_argument("--output-dir", type=Path, default=None,
                   help="where bench.json goes (default: results/bench)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time, s")
    p.add_argument("--step-size", type=float, default=SAMPLE_PERIOD, help="communication step, s")
    p.add_argument("--repeats", type=int, default=3, help="runs per figure (their median)")
    p.add_argument("--no-memory", action="store_true", help="skip the 10 s / 60 s memory runs")
    p.add_argument("--no-fmpy", action="store_true", help="skip the FMPy comparison")
    p.add_argument("--soak", action="store_true", help="add a 600 s soak run")
    p.add_argument("--no-instructions", action="store_true",
                   help="skip counting the floor's instructions with callgrind")
    p.set_defaults(handler=_handler)


@interruptible("bench.json not written")
def _handler(args):
    from prosthesis_rig_cosim.errors import ExperimentError

    for name in ("duration", "step_size"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ExperimentError(f"--{name.replace('_', '-')} must be positive and finite; "
                                  f"got {v!r}")
    if args.repeats < 1:
        raise ExperimentError(f"--repeats must be >= 1; got {args.repeats}")
    from prosthesis_rig_cosim.rig.artefacts import ensure_built
    args.ssp = Path(ensure_built(args.ssp, report=lambda m: print(m, file=sys.stderr)))
    if not Path(args.ssp).is_file():
        raise ExperimentError(f"{args.ssp}: no such archive (run `cosim build` first)")
    bench = run_bench(args.ssp, duration=args.duration, step=args.step_size,
                      repeats=args.repeats, output_dir=args.output_dir,
                      memory=not args.no_memory, fmpy=not args.no_fmpy, soak=args.soak,
                      instructions=not args.no_instructions)
    print("\n".join(summary_lines(bench)))
    print(f"wrote {Path(args.output_dir or DEFAULT_OUTPUT_DIR) / 'bench.json'}")
    return 1 if any(bench[n].get("errors", {}).get("master") for n in CONFIGURATIONS) else 0


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) > 1 and sys.argv[1] == "_worker":
        sys.exit(_worker_main(sys.argv[2:]))
    from prosthesis_rig_cosim.cli import main
    sys.exit(main(["bench", *sys.argv[1:]]))
