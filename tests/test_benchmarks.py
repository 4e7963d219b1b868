"""The scripts in benchmarks/ still run on the current code and print sane figures.

Short runs with tiny arguments; nothing here times anything against a goal (speed
goals are benchmarks). A benchmark that a change of the code it measures breaks fails
here, not on the day someone needs its figures.
"""

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "benchmarks"
NUMBER = r"([0-9]+(?:\.[0-9]+)?)"

sys.path.insert(0, str(BENCHMARKS))


def _run(script, *args):
    run = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{script} failed:\n{run.stdout}\n{run.stderr}"
    return run.stdout


def test_every_benchmark_is_covered_here():
    covered = {"adapter_get_set.py", "components_bench.py", "csv_format.py",
               "floor_instructions.py",
               "planning_bench.py", "recording_blocks.py",
               "plant_dostep.py", "python_floor.py", "run_memory.py", "sweep_bench.py",
               "tune_bench.py"}
    assert {p.name for p in BENCHMARKS.glob("*.py")} == covered


def test_adapter_get_set_splits_a_call_into_its_parts():
    out = _run("adapter_get_set.py", "--calls", "300", "--repeat", "3")
    # pythonfmu's part is what is left of the call through the binary: a difference of
    # measured times, which the host's noise can push below zero.
    parts = re.findall(rf"crossing (\w+)\s*: {NUMBER} us through pythonfmu's binary = "
                       rf"{NUMBER} ctypes \+ {NUMBER} Python \+ (-?[0-9.]+) pythonfmu", out)
    assert [p[0] for p in parts] == ["get", "set", "doStep"], out
    for _, total, ctypes_only, python, remainder in parts:
        assert float(total) > 0 and float(ctypes_only) > 0 and float(python) > 0, out
        assert math.isclose(float(total), float(ctypes_only) + float(python)
                            + float(remainder), abs_tol=2e-3), out


def test_csv_format_times_both_formatters_on_the_same_bytes():
    from prosthesis_rig_cosim.stepping import CHUNK_ROWS

    out = _run("csv_format.py", "--duration", "0.2", "--repeat", "1")
    blocks = -(-401 // CHUNK_ROWS)
    assert f"401 rows of 40 columns and the time, in {blocks} block" in out, out
    python = re.search(rf"python\s+{NUMBER} us per row", out)
    assert python and float(python[1]) > 0, out
    from prosthesis_rig_cosim import csvformat
    if csvformat.NATIVE is not None:
        c = re.search(rf"c\s+{NUMBER} us per row \(the same ([0-9,]+) bytes\)", out)
        assert c and float(c[1]) > 0, out


def test_components_bench_measures_every_component_call():
    out = _run("components_bench.py", "--duration", "0.2", "--repeats", "1",
               "--kernels", "interpreted")
    rows = dict(re.findall(rf"^  (\S[^0-9]*?)\s+{NUMBER}$", out, re.M))
    calls = {"gait.evaluate", "hip_drive.step", "thigh_drive.step", "plant.step",
             "plant.outputs", "controller.sample", "sensors.sample"}
    assert calls | {"no-FMI loop (monolithic)", "the same with every call logged"} == set(rows)
    assert all(float(v) > 0 for v in rows.values()), rows
    assert "(400 steps)" in out


def test_components_bench_logging_leaves_the_loop_unchanged():
    import components_bench

    from prosthesis_rig_cosim.rig.monolithic import simulate_monolithic

    parameters = components_bench.parameters_from_ssp(ROOT / "ssp" / "rpbc_backlash.ssp")
    components, calls, trajectory = components_bench.record(parameters, 0.1)
    plain = simulate_monolithic(parameters, stop_time=0.1)
    assert tuple(trajectory["x"][-1]) == plain.final_state
    assert (trajectory["fe"] == plain.fe).all()
    assert {f"{name}.{m}" for name, methods in calls.items() for m in methods} == {
        f"{name}.{m}" for name, methods in components_bench.MEASURED.items() for m in methods}
    # a replay starts from the component as it was before its first call: same results
    plant = components["plant"]
    (x, u, h), first = calls["plant"]["step"][0]
    assert plant.step(x, u, h) == first


@pytest.mark.skipif(not shutil.which("valgrind"), reason="needs valgrind")
def test_floor_instructions_split_adds_up():
    out = _run("floor_instructions.py", "--duration", "0.05")
    total = re.search(r"as built: 100 steps, ([0-9,]+) instructions per step \((\w+) runtime\)",
                      out)
    assert total, out
    rows = dict(re.findall(r"^ +(\S.*?)\s+([0-9,]+)\s+[0-9.]+ %$", out, re.M))
    count = {label.strip(): int(value.replace(",", "")) for label, value in rows.items()}
    main = ("the master's C loop", "the crossing, C to Python and back",
            "the FMUs' Python (adapters, components)", "the compiled kernels")
    assert abs(sum(count[k] for k in main) - int(total.group(1).replace(",", ""))) <= 4, out
    crossing = count[main[1]]
    parts = (count["of which emptying the log queue"]
             + count["of which the method looked up by name"])
    if total.group(2) == "lean":   # this project's runtime: no log queue work, no lookups
        assert parts == 0 and 0 < crossing, out
    else:                          # pythonfmu's: four strings and a list per call
        assert 0 < parts < crossing and crossing > 10_000, out
    assert count[main[2]] > 10_000, out


def _annotated(entry: str) -> str:
    """callgrind_annotate's text of a tiny floor whose slave methods begin at `entry`."""
    return f"""\
--------------------------------------------------------------------------------
1,000 (100.0%)  PROGRAM TOTALS
--------------------------------------------------------------------------------
1,000 (100.0%)  /src/_loop.c:loop_floor [/x/_loop.so]
  900 (90.00%)  ???:fmi2DoStep [/x/Plant.so]
   50 ( 5.00%)  ???:fmi2GetReal [/x/Plant.so]
  700 (70.00%)  {entry}
  650 (65.00%)  /py/Include/internal/pycore_call.h:method_vectorcall
  300 (30.00%)  /py/Python/ceval.c:_PyEval_EvalFrameDefault'2 [/lib/libpython3.11.so]
  200 (20.00%)  ./build/kernels.c:CPyPy_plant_step [/x/k.so]
  100 (10.00%)  ???:PySlaveInstance::clearLogBuffer() const [/x/Plant.so]
   40 ( 4.00%)  /py/Objects/object.c:PyObject_GetAttrString [/lib/libpython3.11.so]
"""


@pytest.mark.parametrize("entry, runtime", [
    ("/py/Objects/classobject.c:method_vectorcall [/lib/libpython3.11.so]", "pythonfmu"),
    ("./build/__native.c:CPyPy_HotPaths___do_step [/x/hot.so]", "pythonfmu"),
    ("???:rig_call_slave [/x/Plant.so]", "lean")])
def test_floor_instructions_parses_callgrind_annotate(entry, runtime):
    from prosthesis_rig_cosim.rig import instructions

    text = _annotated(entry)
    assert instructions.split(text, steps=10) == {
        "total": 100.0, "master": 5.0, "crossing": 25.0, "log_queue": 10.0,
        "method_lookup": 4.0, "python": 50.0, "kernels": 20.0}
    assert instructions.runtime_of(text) == runtime


def test_planning_bench_meets_its_goal_for_a_small_system():
    out = _run("planning_bench.py", "--sizes", "50")
    assert re.search(r"goal 5 s \(wall\) for 50 components: met", out), out


def test_recording_blocks_compares_two_sizes_on_the_same_bytes():
    out = _run("recording_blocks.py", "--a", "3", "--b", "50", "--rounds", "2",
               "--duration", "0.2")
    assert re.search(r"blocks of 3 \(A\) and 50 \(B\) rows: the same CSV, md5 [0-9a-f]{32}",
                     out), out
    run = rf"{NUMBER} s \(([0-9]+) hand-overs? {NUMBER} ms\)"
    sandwiches = re.findall(rf"loop A {run}, B {run}, A {run}: B / A {NUMBER}", out)
    assert len(sandwiches) == 2, out
    for a1, n_a1, _, b, n_b, _, a2, n_a2, _, ratio in sandwiches:
        # 401 rows: a hand-over per full block and the last one (and one more for
        # each second of wall time, were the host to stall the run that long)
        assert 134 <= int(n_a1) <= 136 and 134 <= int(n_a2) <= 136, out
        assert 9 <= int(n_b) <= 11, out
        assert min(float(a1), float(b), float(a2), float(ratio)) > 0, out
    median = re.search(rf"median B / A over 2 sandwiches: {NUMBER}", out)
    assert median and float(median[1]) > 0, out


def test_recording_blocks_compares_four_masters_with_the_floor():
    out = _run("recording_blocks.py", "--floor", "--rounds", "1", "--duration", "0.2")
    medians = re.findall(rf"median master / floor, ([a-z-]+): {NUMBER}", out)
    assert [name for name, _ in medians] == ["all", "no-metrics", "one-column",
                                             "one-column-no-metrics"], out
    assert all(float(ratio) > 0 for _, ratio in medians), out


def test_plant_dostep_reports_contact():
    out = _run("plant_dostep.py", "--steps", "200")
    median, share = re.search(rf"median {NUMBER} us, .* in contact {NUMBER}%", out).groups()
    assert float(median) > 0 and 50 <= float(share) <= 100, out


def test_python_floor_compares_both_builds_with_the_c_floor():
    out = _run("python_floor.py", "--steps", "100")
    rows = re.findall(rf"^(as built|interpreted)\s+(C floor|Python floor|Runner.step)\s+"
                      rf"{NUMBER} s for 100 steps \(\s*{NUMBER} us/step,\s*{NUMBER} x", out, re.M)
    assert len(rows) == 6, out
    assert {(build, loop) for build, loop, *_ in rows} == {
        (build, loop) for build in ("as built", "interpreted")
        for loop in ("C floor", "Python floor", "Runner.step")}
    for build, loop, seconds, per_step, ratio in rows:
        assert float(seconds) > 0 and float(per_step) > 0, (build, loop)
        if loop == "C floor":
            assert float(ratio) == 1.0, (build, ratio)


def test_run_memory_reports_the_growth():
    out = _run("run_memory.py", "--durations", "0.2", "0.4")
    peaks = re.findall(rf"s simulated: peak RSS {NUMBER} MB", out)
    assert len(peaks) == 2 and all(20 < float(p) < 2000 for p in peaks), out
    assert "growth 0.2 s -> 0.4 s" in out


def test_tune_bench_times_a_study_and_the_sequence():
    out = _run("tune_bench.py", "--trials", "2", "--runs", "1", "--stop-time", "0.2",
               "--workers", "1")
    assert re.search(rf"study: 2 trials of 0.2 s on 1 workers .*: {NUMBER} s, 2 ok", out), out
    assert re.search(rf"the study.s time beyond its runs .*: {NUMBER} s of {NUMBER} s", out), out
    assert re.search(rf"ratio study / sequence: {NUMBER} .*study / sweep: {NUMBER}", out), out


def test_sweep_bench_gives_the_sequence_metrics():
    out = _run("sweep_bench.py", "--runs", "2", "--stop-time", "0.2", "--workers", "1")
    assert "same metrics as the sequence: True" in out, out
