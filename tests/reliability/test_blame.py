"""Each FMU message and failure is credited to the FMU that sent it, and printed once.

Every system here has two or more FMUs and the failing one is instantiated
first (the master instantiates in SSD order), so that a master crediting
messages to the most recently instantiated FMU (fmpy's formatting shim keeps
one logger callback per process) names the wrong one.  Through ``cosim run``
in a subprocess, as a user meets it.
"""

import re
from pathlib import Path

import ssd_writer as w

ROOT = Path(__file__).resolve().parent.parent.parent


def _system(tmp_path, fmus, failing, params, name):
    """`failing` (instance ``a``) first, then two healthy counters ``b`` and ``c``."""
    comps = [w.component("a", f"resources/{failing}.fmu", [], [w.binding(params)]),
             w.component("b", "resources/CosimTestCounter.fmu", [("y", "output")]),
             w.component("c", "resources/CosimTestCounter.fmu", [("y", "output")])]
    text = w.ssd(comps, [], start=0, stop=1.0, step=0.125)
    files = {f"resources/{m}.fmu": fmus[m] for m in (failing, "CosimTestCounter")}
    return w.write_ssp(tmp_path / f"{name}.ssp", text, files)


def _error_line(err):
    lines = [ln for ln in err.splitlines() if ln.startswith("cosim: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_initialization_failure_names_the_first_instantiated_fmu_once(tmp_path, fmus, cli):
    path = _system(tmp_path, fmus, "CosimTestFailer", [("fail_time", "Real", -1.0)], "init")
    rc, _, err = cli("run", path, "--output-dir", tmp_path / "out", "--quiet")
    assert rc == 1, err
    line = _error_line(err)
    assert line.startswith("cosim: error: a: fmi2ExitInitializationMode failed with "
                           "status 3 (error) at t = 0.0 s: CosimTestFailer instance 'a': "
                           "initialization: parameter fail_time must be >= 0; got -1.0"), line
    assert err.count("fail_time must be >= 0") == 1, err


def test_failed_step_is_not_retried_when_the_fmu_logged_an_error(tmp_path, fmus, cli):
    # CosimTestDiscarder can roll back; its failure (an error message, then
    # fmi2Discard) must be reported, not retried: the decision reads the error
    # count of the FMU that failed, not of the last one instantiated.
    path = _system(tmp_path, fmus, "CosimTestDiscarder",
                   [("fail_time", "Real", 0.5), ("max_step", "Real", 1.0)], "step")
    rc, _, err = cli("run", path, "--output-dir", tmp_path / "out", "--quiet")
    assert rc == 1, err
    line = _error_line(err)
    assert re.match(r"cosim: error: a: fmi2DoStep failed with status 2 \(discard\) at "
                    r"t = 0\.5 s: CosimTestDiscarder instance 'a': t = 0\.5 s: failing on "
                    r"purpose \(results so far in ", line), line
    assert err.count("failing on purpose") == 1, err


def test_rig_parameter_error_names_the_plant_once(tmp_path, cli):
    ssp = ROOT / "ssp" / "rpbc_nominal.ssp"
    rc, _, err = cli("run", ssp, "--set", "plant.m1=0", "--stop-time", "0.1",
                     "--output-dir", tmp_path / "out")
    assert rc == 1, err
    line = _error_line(err)
    assert line.startswith("cosim: error: plant: fmi2ExitInitializationMode failed with "
                           "status 3 (error) at t = 0.0 s: Plant instance 'plant': "
                           "initialization: parameter m1 must be > 0; got 0.0"), line
    assert err.count("m1 must be > 0") == 1, err
