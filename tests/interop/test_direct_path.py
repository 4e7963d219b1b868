"""The lean runtime's direct path: gets and sets done in C read and store what the slave's
methods would, with both native runtimes (fmus/runtime/rig_fmi2.c, ``direct_get``,
``direct_set``).

The ideal drive's outputs follow its inputs algebraically, so every reading has
an exact value: a get right after a set must see the set (the feedthrough runs
first), a get after the step the same, a tunable parameter and a NaN input take
the slave's own methods (the NaN fails the step that follows).
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

HOST = Path(__file__).parent / "direct_path_host.py"
GAIN, U_MAX = 321.5, 8.0     # the LinearActuator's defaults (its model description)
FMI2_DISCARD = 2


def _drive(u, x_load, v_load, gain=GAIN):
    """effort, u_applied, x_drive, v_drive of the ideal drive."""
    u_applied = min(max(u, -U_MAX), U_MAX)
    return [gain * u_applied, u_applied, x_load, v_load]


def test_direct_gets_and_sets_read_and_store_what_the_slave_would(built_fmus, runtime):
    fmu = built_fmus["LinearActuator"]
    run = subprocess.run([sys.executable, str(HOST), str(fmu.directory), fmu.model, fmu.guid],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.splitlines()[-1])
    (_, init_inputs, init_read), *steps, moved, (_, after_gain) = out["readings"]
    assert init_read == _drive(*init_inputs)[:2]
    saturated = set()
    for _, inputs, after_set, again, engaged, after_step in steps:
        expected = _drive(*inputs)
        assert after_set == expected, (runtime, inputs)
        assert again == expected[2:3] and engaged == [True]
        assert after_step == expected[:2]
        saturated.add((inputs[0] > U_MAX) - (inputs[0] < -U_MAX))
    assert saturated == {-1, 0, 1}, "inputs inside and past the saturation, both ways"
    _, inputs, refreshed, read_again = moved
    assert refreshed == _drive(*inputs), "the entries moved: the set still reached the slave"
    assert read_again == _drive(*inputs)[2:], "the entries moved: read where they are now"
    assert after_gain == _drive(*inputs, gain=100.0)[:2], "the tunable gain took effect"
    assert out["nan_step_status"] == FMI2_DISCARD, "a NaN input fails the step after it"
    if runtime == "lean":
        # per step: the set, the second get, the Boolean get and the get after the step;
        # after the entries moved, the set and the second get; then the get after the
        # gain's step (the first get after each set refreshes)
        assert out["direct_calls"] == 4 * len(steps) + 2 + 1
    else:
        assert out["direct_calls"] is None
