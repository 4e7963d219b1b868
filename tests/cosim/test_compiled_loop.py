"""The compiled inner loop (cosim/_loop.c) gives the interpreted loop's bytes.

Each system runs twice, once with the compiled loop and once with
``COSIM_LOOP=interpreted``; the CSV files must be identical byte for byte and
the summaries (steps, time reached, message, metrics) equal.  A spy checks
that the first run really stepped in C, so no comparison is of the
interpreted loop with itself.
"""

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

import prosthesis_rig_cosim.stepping as stepping
from prosthesis_rig_cosim import simulate
from prosthesis_rig_cosim.plan import Column
from prosthesis_rig_cosim.results import CsvWriter
from test_master import _discarder, _failer, _timing_system

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not stepping.COMPILED_LOOP,
                                reason="prosthesis_rig_cosim._loop not built (no C compiler)")

_VARYING = ("wall_time", "real_time_factor", "versions", "ssp", "parameter_origins")


def _both(path, tmp_path, monkeypatch, **kw):
    """(compiled result, interpreted result) of the same run."""
    used = []
    original = stepping.Runner.uses_compiled_loop

    def spy(runner):
        used.append(original(runner))
        return used[-1]

    monkeypatch.setattr(stepping.Runner, "uses_compiled_loop", spy)
    monkeypatch.delenv("COSIM_LOOP", raising=False)
    fast = simulate(path, output_dir=tmp_path / "compiled", **kw)
    monkeypatch.setenv("COSIM_LOOP", "interpreted")
    slow = simulate(path, output_dir=tmp_path / "interpreted", **kw)
    assert used == [True, False], "the first run stepped in C, the second in Python"
    return fast, slow


def _assert_same(fast, slow):
    assert fast.csv_path.read_bytes() == slow.csv_path.read_bytes()
    a, b = (json.loads(r.summary_path.read_text()) for r in (fast, slow))
    for key in _VARYING:
        a.pop(key), b.pop(key)
    assert a == b


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi", "jacobi-no-feedthrough"])
def test_both_algorithms_identical(tmp_path, fmus, monkeypatch, algorithm):
    fast, slow = _both(_timing_system(tmp_path, fmus), tmp_path, monkeypatch,
                       algorithm=algorithm)
    assert fast.success and fast.summary["steps"] == 8
    _assert_same(fast, slow)


def test_rollback_with_halved_steps_identical(tmp_path, fmus, monkeypatch):
    fast, slow = _both(_discarder(tmp_path, fmus, 0.1), tmp_path, monkeypatch)
    assert fast.success and fast["d.discards"].tolist() == [0, 3, 6, 9, 12]
    _assert_same(fast, slow)


@pytest.mark.parametrize("case", ["beyond_halvings", "exception"])
def test_failures_identical(tmp_path, fmus, monkeypatch, case):
    path = (_discarder(tmp_path, fmus, 0.25 / 2 ** (stepping.MAX_HALVINGS + 1), name="fine")
            if case == "beyond_halvings" else _failer(tmp_path, fmus, 1))
    fast, slow = _both(path, tmp_path, monkeypatch)
    assert not fast.success and "fmi2DoStep failed with status 2" in fast.message
    _assert_same(fast, slow)


def test_rig_archive_bytes_and_metrics_identical(tmp_path, monkeypatch):
    from prosthesis_rig_cosim.rig.artefacts import ensure_built
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    fast, slow = _both(ssp, tmp_path, monkeypatch, stop_time=2.0, output_interval=None)
    assert fast.success and fast.summary["steps"] == 4000
    assert fast.metrics and fast.metrics == slow.metrics
    _assert_same(fast, slow)


def test_output_interval_and_recorded_subset_identical(tmp_path, fmus, monkeypatch):
    fast, slow = _both(_timing_system(tmp_path, fmus), tmp_path, monkeypatch,
                       output_interval=0.5, record=["plant.*", "ctl.u"])
    assert fast.summary["rows"] == 5
    _assert_same(fast, slow)


# -- the CSV writer process ------------------------------------------------------

_COLUMNS = [Column("a", "x", "Real", 0, "m"), Column("a", "k", "Integer", 1),
            Column("a", "b", "Boolean", 2), Column("a", "s", "String", 3)]


def _blocks():
    rng = np.random.default_rng(7)
    reals = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-20, 20, 500),
                            [0.0, -0.0, 1e16, 1e-5, 0.1 + 0.2, np.inf, -np.inf, np.nan]])
    n = len(reals)
    ints = rng.integers(-2 ** 31, 2 ** 31, n).astype(np.int32)
    bools = (rng.random(n) > 0.5).astype(np.int32)
    text = [f'say "{k}", ok' for k in range(n)]
    times = np.arange(n) * 5e-4
    # a strided column, as the recorder hands them, and a block of Python lists
    block = np.stack([reals, reals])[:, :].T
    return [(times, [block[:, 0], ints, bools, text]),
            ([0.25, 0.5], [[1.5, 2.5], [3, 4], [True, False], ["x", ""]])]


def _runner_of(path, monkeypatch, **kw):
    seen = []
    original = stepping.Runner.uses_compiled_loop

    def spy(runner):
        seen.append(runner)
        return original(runner)

    monkeypatch.setattr(stepping.Runner, "uses_compiled_loop", spy)
    assert simulate(path, stop_time=0.01, **kw).success
    return seen[0]


def test_reads_per_step_only_what_recording_and_analysers_need(monkeypatch):
    """Every output recorded: the three Booleans are the only reads beyond the
    exchange's one fmi2GetReal per instance; Reals recorded or fed are read in that
    call.  Only exchanged Reals recorded: no extra read at all."""
    from prosthesis_rig_cosim.rig.artefacts import ensure_built
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    every = _runner_of(ssp, monkeypatch)
    extra = [(group[6].name, group[7], group[3]) for group in every.recorder.groups]
    assert sorted(extra) == [("hip_drive", "fmi2GetBoolean", 1), ("plant", "fmi2GetBoolean", 1),
                             ("thigh_drive", "fmi2GetBoolean", 1)]
    metrics, scaling = (feed.recorder for feed in every.feeds)
    assert metrics.n == 11 and metrics.n_buf == metrics.n and not metrics.groups
    assert scaling.n == 0, "the gait scaling analyser reads parameters only"
    few = _runner_of(ssp, monkeypatch, record=["plant.q1", "controller.u1"],
                     default_analysers=False)
    assert few.recorder.groups == [] and few.recorder.n_buf == 2 and few.feeds == []


@contextlib.contextmanager
def _timing_runner(tmp_path, fmus, compiled):
    """A Runner of the timing system, initialized at 0 for a run to 2 s; closed after."""
    from prosthesis_rig_cosim.instances import Instance
    from prosthesis_rig_cosim.master import load_system
    from prosthesis_rig_cosim.plan import make_plan, select_columns

    (tmp_path / "work").mkdir()
    system = load_system(_timing_system(tmp_path, fmus), tmp_path / "work")
    plan = make_plan(system.ssd, system.interfaces)
    instances = {n: Instance(n, system.fmu_dirs[n], system.models[n]) for n in plan.instances}
    runner = None
    try:
        for inst in instances.values():
            inst.instantiate()
        runner = stepping.Runner(plan, instances, select_columns(system.interfaces, None),
                                 compiled=compiled)
        runner.initialize(0.0, 2.0)
        yield runner
    finally:
        if runner is not None:
            runner.close()
        for inst in instances.values():
            inst.close()


class _FailingSink:
    """A writer whose second block fails, as a full disk would."""

    def __init__(self):
        self.blocks = []

    def write_block(self, times, columns):
        self.blocks.append(np.array(times))
        if len(self.blocks) == 2:
            raise OSError("disk full")


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "interpreted"])
def test_a_failing_writer_stops_the_run_and_no_block_is_handed_over_twice(fmus, tmp_path,
                                                                           monkeypatch, compiled):
    monkeypatch.setattr(stepping._Recorder.__init__, "__defaults__", (3,))  # blocks of 3 rows
    with _timing_runner(tmp_path, fmus, compiled) as runner:
        sink = _FailingSink()
        with pytest.raises(OSError, match="disk full"):
            runner.run(0.0, 0.25, 8, sink)
        assert runner.uses_compiled_loop() is compiled
    assert [b.tolist() for b in sink.blocks] == [[0.0, 0.25, 0.5], [0.75, 1.0, 1.25]]
    assert runner.steps == 5


class _Sink:
    def __init__(self):
        self.times = []

    def write_block(self, times, columns):
        self.times.extend(np.array(times).tolist())


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "interpreted"])
def test_rows_flushed_between_steps_are_neither_lost_nor_repeated(fmus, tmp_path, compiled):
    """The master's progress callback may put the rows on disk between two steps."""
    with _timing_runner(tmp_path, fmus, compiled) as runner:
        sink = _Sink()

        def progress(k, n):
            if k % 3 == 0:
                runner.recorder.flush()

        runner.run(0.0, 0.25, 8, sink, progress=progress)
        assert runner.uses_compiled_loop() is compiled
    assert sink.times == [0.25 * k for k in range(9)]


def test_the_recorders_finite_check_reads_only_the_rows_handed_over_and_survives_a_sum_overflow():
    from prosthesis_rig_cosim.plan import Column

    columns = [Column("a", "x", "Real", 0), Column("a", "y", "Real", 1)]
    buf = np.zeros(2)
    rec = stepping._Recorder({}, columns, {("a", "x"): 0, ("a", "y"): 1}, buf, rows=4)
    rec.rblock[:] = [[1.0, 2.0], [1e308, 1e308], [3.0, 4.0], [np.nan, 5.0]]
    assert rec.reals_finite(3)          # the sum overflows; every value is finite
    assert not rec.reals_finite(4)      # row 3 holds a NaN
    rec.rblock[1, 0] = -np.inf
    assert not rec.reals_finite(2)
    assert stepping._Recorder({}, [], {}, buf, rows=4).reals_finite(4)   # no Real recorded
