"""All FMUs, two instances each, in one process give the results they give alone.

pythonfmu runs every FMU of a process in one interpreter with one
``sys.modules`` (docs/interop.md, "One interpreter, one module cache"):
scripts or bundled modules with the same name would collide, and shared
module state would couple instances.  Each FMU is run alone in a fresh Python
process (fmpy), once per input signal; then all of them, two instances each
with different input signals, run together in another process.  The outputs
after every step must be identical.  (The refusal of a mismatched bundled
``components`` is tested in tests/fmus/test_adapter.py.)
"""

import numpy as np

from interop_hosts import run_fmpy_host, write_plan

SHIFTS = (0, 1)  # the two instances of each FMU get differently phased inputs


def _run(plan_path, members):
    columns = write_plan(plan_path, members)
    run = run_fmpy_host(plan_path)
    assert run.returncode == 0 and run.done, f"{plan_path.name}: {run.stderr[-2000:]}"
    return dict(zip(["time"] + columns, run.values.T))


def test_all_fmus_two_instances_each_in_one_process_match_alone(built_fmus, tmp_path):
    assert {"GaitReference", "LinearActuator", "RotaryActuator", "Plant", "RPBC",
            "IJSMC"} <= set(built_fmus), f"missing FMUs: found {sorted(built_fmus)}"
    alone = {}
    for model, fmu in built_fmus.items():
        for shift in SHIFTS:
            alone.update(_run(tmp_path / f"{model}_{shift}.plan", [(fmu, f"{model}_{shift}", shift)]))
    together = _run(tmp_path / "all.plan", [(fmu, f"{model}_{shift}", shift)
                                             for model, fmu in built_fmus.items()
                                             for shift in SHIFTS])
    assert set(together) == set(alone)
    for column, values in together.items():
        np.testing.assert_array_equal(values, alone[column],
                                      err_msg=f"{column} differs when all FMUs share a process")
    differs = [m for m in built_fmus if built_fmus[m].inputs and not np.array_equal(
        together[f"{m}_0.{built_fmus[m].outputs[0][2]}"],
        together[f"{m}_1.{built_fmus[m].outputs[0][2]}"])]
    assert differs, "no FMU's two instances were fed distinguishable inputs"
