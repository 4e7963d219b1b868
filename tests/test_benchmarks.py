"""The scripts in benchmarks/ still run on the current code and print sane figures.

Short runs with tiny arguments; nothing here times anything against a goal (speed
goals are benchmarks). A benchmark that a change of the code it measures breaks fails
here, not on the day someone needs its figures.
"""

import math
import re
import subprocess
import sys
from pathlib import Path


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
    covered = {"adapter_get_set.py", "components_bench.py", "planning_bench.py",
               "plant_dostep.py", "python_floor.py", "run_memory.py", "sweep_bench.py"}
    assert {p.name for p in BENCHMARKS.glob("*.py")} == covered


def test_adapter_get_set_splits_a_call_into_its_parts():
    out = _run("adapter_get_set.py", "--calls", "300", "--repeat", "1")
    parts = re.findall(rf"crossing (\w+)\s*: {NUMBER} us through pythonfmu's binary = "
                       rf"{NUMBER} ctypes \+ {NUMBER} Python \+ {NUMBER} pythonfmu", out)
    assert [p[0] for p in parts] == ["get", "set", "doStep"], out
    for _, total, *split in parts:
        assert all(float(v) > 0 for v in split), out
        assert math.isclose(float(total), sum(map(float, split)), abs_tol=2e-3), out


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

    from cosim.rig.monolithic import simulate_monolithic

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


def test_planning_bench_meets_its_goal_for_a_small_system():
    out = _run("planning_bench.py", "--sizes", "50")
    assert re.search(r"goal 5 s \(wall\) for 50 components: met", out), out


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


def test_sweep_bench_gives_the_sequence_metrics():
    out = _run("sweep_bench.py", "--runs", "2", "--stop-time", "0.2", "--workers", "1")
    assert "same metrics as the sequence: True" in out, out
