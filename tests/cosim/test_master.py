"""prosthesis_rig_cosim.master end to end with small test FMUs, against analytic answers."""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

import ssd_writer as w
from prosthesis_rig_cosim.errors import CosimWarning, ExperimentError, SspError
from prosthesis_rig_cosim import simulate
from prosthesis_rig_cosim.results import read_csv


def _archive(tmp_path, fmus, comps, conns, kinds, name="sys", **kw):
    """comps: list of (instance, model, connectors, bindings)."""
    files = {f"resources/{m}.fmu": fmus[m] for m in kinds}
    elems = [w.component(n, f"resources/{m}.fmu", c, b)
             for n, m, c, b in comps]
    return w.write_ssp(tmp_path / f"{name}.ssp",
                       w.ssd(elems, conns, **kw), files)


def _timing_system(tmp_path, fmus, **kw):
    comps = [("src", "CosimTestCounter", [("y", "output")], []),
             ("plant", "CosimTestIntegrator", [("u", "input"),
                                               ("x", "output")], []),
             ("ctl", "CosimTestSampler", [("r", "input"), ("x", "input"),
                                          ("u", "output")], [])]
    conns = [w.connection("src.y", "ctl.r"), w.connection("ctl.u", "plant.u"),
             w.connection("plant.x", "ctl.x")]
    return _archive(tmp_path, fmus, comps, conns,
                    ("CosimTestCounter", "CosimTestIntegrator",
                     "CosimTestSampler"), start=0, stop=2.0, step=0.25, **kw)


def _run(path, tmp_path, **kw):
    kw.setdefault("output_dir", tmp_path / "out")
    return simulate(path, **kw)


def test_timing_gauss_seidel(tmp_path, fmus):
    r = _run(_timing_system(tmp_path, fmus), tmp_path)
    assert r.success, r.message
    d, h = r.data, 0.25
    assert r.plan.order == ["src", "plant", "ctl"]
    # the controller samples reference and state at the same instant
    np.testing.assert_array_equal(d["ctl.r_s"][1:], d["src.y"][1:])
    np.testing.assert_array_equal(d["ctl.x_s"][1:], d["plant.x"][1:])
    # the plant integrates over [t_k, t_k+1) the voltage computed at t_k
    np.testing.assert_array_equal(d["plant.x"][1:],
                                  d["plant.x"][:-1] + h * d["ctl.u"][:-1])
    np.testing.assert_array_equal(d["plant.x"][1:],
                                  d["plant.x"][:-1] + h * d["src.y"][:-1])


def test_timing_jacobi_adds_one_step_of_delay(tmp_path, fmus):
    r = _run(_timing_system(tmp_path, fmus), tmp_path, algorithm="jacobi")
    assert r.success, r.message
    d, h = r.data, 0.25
    np.testing.assert_array_equal(d["ctl.r_s"][1:], d["src.y"][:-1])
    np.testing.assert_array_equal(d["ctl.x_s"][1:], d["plant.x"][:-1])
    np.testing.assert_array_equal(d["plant.x"][1:],
                                  d["plant.x"][:-1] + h * d["ctl.u"][:-1])
    # so the plant sees the reference of t_k-1 over [t_k, t_k+1)
    np.testing.assert_array_equal(d["plant.x"][2:],
                                  d["plant.x"][1:-1] + h * d["src.y"][:-2])


def test_time_stamps_exact_and_initial_row(tmp_path, fmus):
    path = _timing_system(tmp_path, fmus)
    r = _run(path, tmp_path, step_size=0.1, stop_time=3.0,
             set={"plant.x0": "1.5"})
    assert r.success, r.message
    assert r.time.tolist() == [k * 0.1 for k in range(31)], "t == k*h exactly"
    assert r["plant.x"][0] == 1.5, "initial row read after init"
    assert r["src.n"].tolist() == list(range(31)), "stair"


def test_output_interval(tmp_path, fmus):
    path = _timing_system(tmp_path, fmus)
    r = _run(path, tmp_path, output_interval=0.5)
    assert r.time.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    with pytest.raises(ExperimentError, match="output interval 0.3 is not an "
                       "integer multiple of the step size 0.25"):
        _run(path, tmp_path, output_interval=0.3)


def test_deterministic_csv(tmp_path, fmus):
    path = _timing_system(tmp_path, fmus)
    a = _run(path, tmp_path, output_dir=tmp_path / "a")
    b = _run(path, tmp_path, output_dir=tmp_path / "b")
    assert a.csv_path.read_bytes() == b.csv_path.read_bytes()
    head = a.csv_path.read_text().splitlines()[0]
    assert head.startswith('"time","src.y","src.n","plant.x [1]"')


def _dahlquist(tmp_path, fmus, name):
    comps = [("x", "CosimTestIntegrator", [("u", "input"), ("x", "output")],
              [w.binding([("x0", "Real", 1.0)])]),
             ("g", "CosimTestGain", [("u", "input"), ("y", "output")],
              [w.binding([("k", "Real", -2.0)])])]
    conns = [w.connection("x.x", "g.u"), w.connection("g.y", "x.u")]
    return _archive(tmp_path, fmus, comps, conns,
                    ("CosimTestIntegrator", "CosimTestGain"), name=name,
                    start=0, stop=1.0)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_dahlquist_first_order(tmp_path, fmus, algorithm):
    path = _dahlquist(tmp_path, fmus, algorithm)
    errs = []
    for h in (0.01, 0.005):
        r = _run(path, tmp_path, step_size=h, algorithm=algorithm,
                 record=["x.x"])
        assert r.success, r.message
        errs.append(abs(r["x.x"][-1] - math.exp(-2.0)))
    order = math.log2(errs[0] / errs[1])
    assert 0.9 < order < 1.1, f"observed order {order}"


def test_two_mass_oscillator(tmp_path, fmus):
    m, k = 1.0, 4.0
    comps = [("a", "CosimTestMass", [("F", "input"), ("x", "output")],
              [w.binding([("m", "Real", m), ("x0", "Real", -0.5)])]),
             ("b", "CosimTestMass", [("F", "input"), ("x", "output")],
              [w.binding([("m", "Real", m), ("x0", "Real", 0.5)])]),
             ("s", "CosimTestSpring", [("xa", "input"), ("xb", "input"),
                                       ("fa", "output"), ("fb", "output")],
              [w.binding([("k", "Real", k)])])]
    conns = [w.connection("a.x", "s.xa"), w.connection("b.x", "s.xb"),
             w.connection("s.fa", "a.F"), w.connection("s.fb", "b.F")]
    path = _archive(tmp_path, fmus, comps, conns,
                    ("CosimTestMass", "CosimTestSpring"), start=0, stop=10.0,
                    step=1e-3)
    r = _run(path, tmp_path, record=["a.*", "b.*"])
    assert r.success, r.message
    d = r.data
    rel = d["b.x"] - d["a.x"]  # rest length 0: oscillates about 0
    omega = math.sqrt(2 * k / m)
    crossings = r.time[1:][np.diff(np.sign(rel)) != 0]
    period = 2 * np.mean(np.diff(crossings))
    assert period == pytest.approx(2 * math.pi / omega, rel=2e-3)
    energy = 0.5 * m * (d["a.v"] ** 2 + d["b.v"] ** 2) + 0.5 * k * rel ** 2
    # explicit coupling: the energy error is first order in h (2 % here)
    assert np.max(np.abs(energy / energy[0] - 1)) < 0.03


def test_feedthrough_every_type(tmp_path, fmus):
    comps = [("src", "CosimTestTypes", [(f"{n}_src", "output", t)
                                        for n, t in _TYPES], []),
             ("ft", "CosimTestTypes", [(f"{n}_in", "input", t)
                                       for n, t in _TYPES], [])]
    conns = [w.connection(f"src.{n}_src", f"ft.{n}_in") for n, _ in _TYPES]
    path = _archive(tmp_path, fmus, comps, conns, ("CosimTestTypes",),
                    start=0, stop=1.0, step=0.25)
    with pytest.warns(CosimWarning, match=r"input src\.\w_in is not connected"):
        r = _run(path, tmp_path, record=["src.*_src", "ft.*_out"])
    assert r.success, r.message
    for n, _ in _TYPES:
        assert list(r[f"ft.{n}_out"]) == list(r[f"src.{n}_src"])
    assert list(r["ft.s_out"]) == ["n0", "n1", "n2", "n3", "n4"]
    assert list(r["ft.b_out"]) == [0, 1, 0, 1, 0]


_TYPES = (("r", "Real"), ("i", "Integer"), ("b", "Boolean"), ("s", "String"))


def test_parameters_inline_ssv_and_set(tmp_path, fmus):
    ssv = w.ssv_file([("x0", "Real", 3.0), ("gain", "Real", 5.0)])
    comps = [w.component("plant", "resources/i.fmu", [("u", "input")],
                         [w.binding([("x0", "Real", 2.0)]),
                          w.binding(source="resources/p.ssv")])]
    path = w.write_ssp(tmp_path / "p.ssp", w.ssd(comps, start=0, stop=1,
                                                 step=0.5),
                       {"resources/i.fmu": fmus["CosimTestIntegrator"],
                        "resources/p.ssv": ssv.replace(
                            '<ssv:Parameter name="gain"><ssv:Real value="5.0"/></ssv:Parameter>', "")})
    with pytest.warns(UserWarning, match="plant.u is not connected"):
        r = _run(path, tmp_path)
    assert r["plant.x"][0] == 3.0, ".ssv binding after inline wins"
    with pytest.warns(CosimWarning, match="plant.u is not connected"):
        r = _run(path, tmp_path, set={"plant.x0": "-1"})
    assert r["plant.x"][0] == -1.0
    assert r.summary["parameters"] == {"plant.x0": -1.0}


def test_unit_conversion_with_offset(tmp_path, fmus):
    comps = [("src", "CosimTestCounter", [("y", "output", "Real", "degC")],
              []),
             ("ctl", "CosimTestSampler", [("r", "input", "Real", "K"),
                                          ("x", "input")], [])]
    path = _archive(tmp_path, fmus, comps,
                    [w.connection("src.y", "ctl.r")],
                    ("CosimTestCounter", "CosimTestSampler"),
                    units=("degC", "K"), start=0, stop=1, step=0.5)
    with pytest.warns(UserWarning):
        r = _run(path, tmp_path)
    np.testing.assert_allclose(r["ctl.r_s"][1:],
                               r["src.y"][1:] + 273.15, rtol=0,
                               atol=1e-12)


def test_linear_transformation(tmp_path, fmus):
    comps = [("src", "CosimTestCounter", [("y", "output")], []),
             ("ctl", "CosimTestSampler", [("r", "input"), ("x", "input")],
              [])]
    path = _archive(tmp_path, fmus, comps,
                    [w.connection("src.y", "ctl.r", w.linear(10.0, -1.0))],
                    ("CosimTestCounter", "CosimTestSampler"),
                    start=0, stop=1, step=0.5)
    with pytest.warns(UserWarning):
        r = _run(path, tmp_path)
    assert list(r["ctl.r_s"]) == [0.0, 9.0, 19.0]


def _failer(tmp_path, fmus, mode):
    comps = [("f", "CosimTestFailer", [], [w.binding([
        ("fail_time", "Real", 0.5), ("mode", "Integer", mode)])])]
    return _archive(tmp_path, fmus, comps, [], ("CosimTestFailer",),
                    name=f"fail{mode}", start=0, stop=1.0, step=0.125)


# The adapter base answers a model exception with fmi2Discard + terminated and
# logs the reason (pythonfmu would make it fmi2Fatal and corrupt the process).
@pytest.mark.parametrize("mode, reason", [(0, ""), (1, "failing on purpose")],
                         ids=["discard", "exception"])
def test_failure_keeps_partial_results(tmp_path, fmus, mode, reason):
    r = _run(_failer(tmp_path, fmus, mode), tmp_path)
    assert not r.success
    assert r.message.startswith("f: fmi2DoStep failed with status 2")
    assert "at t = 0.5 s" in r.message
    assert reason in r.message
    time, cols = read_csv(r.csv_path)
    assert time.tolist() == [0.0, 0.125, 0.25, 0.375, 0.5]
    assert cols["f.y"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert r.summary["complete"] is False and r.summary["success"] is False


def _temp_dirs():
    return {p for p in Path(tempfile.gettempdir()).glob("cosim-test-tmp-*")}


def test_temp_folders_removed(tmp_path, fmus, monkeypatch):
    from prosthesis_rig_cosim import master
    monkeypatch.setattr(master, "TEMP_PREFIX", "cosim-test-tmp-")
    before = _temp_dirs()
    _run(_timing_system(tmp_path, fmus), tmp_path)
    _run(_failer(tmp_path, fmus, 1), tmp_path)
    with pytest.raises(SspError):
        _run(_timing_system(tmp_path, fmus), tmp_path,
             set={"plant.nope": "1"})
    assert before == set() and _temp_dirs() == before, "all removed"


def test_zip_slip_refused(tmp_path, fmus):
    path = w.write_ssp(tmp_path / "evil.ssp", "x", {"../evil.txt": "boom"})
    with pytest.raises(SspError, match="zip slip"):
        _run(path, tmp_path)
    assert not (tmp_path.parent / "evil.txt").exists()


def _discarder(tmp_path, fmus, max_step, name="discard"):
    comps = [("d", "CosimTestDiscarder", [], [w.binding([
        ("max_step", "Real", max_step), ("rate", "Real", 2.0)])])]
    return _archive(tmp_path, fmus, comps, [], ("CosimTestDiscarder",),
                    name=name, start=0, stop=1.0, step=0.25)


def test_discard_rolled_back_and_retried_with_halved_steps(tmp_path, fmus):
    # 0.25 and 0.125 are refused, 0.0625 accepted: 4 sub-steps per step
    r = _run(_discarder(tmp_path, fmus, 0.1), tmp_path)
    assert r.success, r.message
    assert r.time.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    # exact: the spoilt accumulator and time were restored by the rollback
    assert r["d.x"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert r["d.steps"].tolist() == [0, 4, 8, 12, 16]
    assert r["d.discards"].tolist() == [0, 3, 6, 9, 12]


def test_discard_beyond_max_halvings_stops_cleanly(tmp_path, fmus):
    from prosthesis_rig_cosim.stepping import MAX_HALVINGS
    # accepted only after MAX_HALVINGS + 1 halvings: the master gives up
    r = _run(_discarder(tmp_path, fmus, 0.25 / 2 ** (MAX_HALVINGS + 1),
                        name="toofine"), tmp_path)
    assert not r.success
    assert r.message.startswith("d: fmi2DoStep failed with status 2")
    assert "at t = 0.0 s" in r.message
    assert r.csv_path.read_text().splitlines()[1:] == ["0.0,0.0,0,0"]


def test_fmi_prototypes_kept_from_the_first_fmu_are_fmpys_own(tmp_path, fmus):
    """The instances reuse the C prototypes worked out for the first FMU; every later
    FMU's functions get the types fmpy itself gives them, bound to its own library."""
    import zipfile

    from fmpy.fmi2 import FMU2Slave

    from prosthesis_rig_cosim import instances

    names = sorted(fmus)[:2]
    loaded = []
    for name in names:
        folder = tmp_path / name
        zipfile.ZipFile(fmus[name]).extractall(folder)
        md = instances.load_model_description(fmus[name], unzip_dir=folder)
        ours = instances._load_library(name, folder, md)
        theirs = FMU2Slave(guid=md.guid, unzipDirectory=str(folder),
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        loaded.append((ours, theirs))
    assert instances.FMU2PrototypedSlave._prototypes is not None
    for ours, theirs in loaded:
        assert set(ours._functions) == set(theirs._functions) and len(ours._functions) > 30
        for fname, mine in ours._functions.items():
            fmpys = theirs._functions[fname]
            assert (mine.argnames, mine.argtypes, mine.restype) == (
                fmpys.argnames, fmpys.argtypes, fmpys.restype), fname
            assert mine.__name__ == fname
    (first, _), (second, _) = loaded
    assert first._functions["fmi2DoStep"] is not second._functions["fmi2DoStep"]
    for ours, theirs in loaded:
        ours.freeLibrary()
        theirs.freeLibrary()


def test_a_run_writes_an_archives_fmus_only_where_the_cache_does_not_know_them(
        tmp_path, fmus, monkeypatch):
    """The FMU members of an SSP archive are written into the run's folder only to be
    hashed or unpacked: the first run writes each, the second (digests remembered,
    entries cached) none, a run without the cache each again; the results are the same."""
    from prosthesis_rig_cosim import fmucache, master

    monkeypatch.setenv("COSIM_FMU_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(fmucache, "SETTLED_SECONDS", 0.0)
    written = []
    real = master.extract_member

    def counting(archive, dest, name):
        written.append(name)
        return real(archive, dest, name)
    monkeypatch.setattr(master, "extract_member", counting)
    ssp = _timing_system(tmp_path, fmus)
    first = _run(ssp, tmp_path, output_dir=tmp_path / "a")
    assert first.success and len(written) == 3 and all(n.endswith(".fmu") for n in written)
    second = _run(ssp, tmp_path, output_dir=tmp_path / "b")
    assert second.success and len(written) == 3, "remembered and cached: none written"
    monkeypatch.setenv("COSIM_FMU_CACHE", "off")
    third = _run(ssp, tmp_path, output_dir=tmp_path / "c")
    assert third.success and len(written) == 6
    for run in (second, third):
        np.testing.assert_array_equal(run.data["plant.x"], first.data["plant.x"])


def test_a_second_run_takes_the_model_descriptions_kept_in_the_fmu_cache(tmp_path, fmus,
                                                                         monkeypatch):
    """The second run of the same archive reads no modelDescription.xml: each FMU's is
    kept in its cache entry; with another reader version they are read again."""
    from prosthesis_rig_cosim import master

    monkeypatch.setenv("COSIM_FMU_CACHE", str(tmp_path / "cache"))
    read = []
    real = master.load_model_description

    def counting(*args, **kwargs):
        read.append(args[0])
        return real(*args, **kwargs)
    monkeypatch.setattr(master, "load_model_description", counting)
    ssp = _timing_system(tmp_path, fmus)
    first = _run(ssp, tmp_path, output_dir=tmp_path / "a")
    assert first.success and len(read) == 3
    second = _run(ssp, tmp_path, output_dir=tmp_path / "b")
    assert second.success and len(read) == 3, "kept: nothing read again"
    np.testing.assert_array_equal(second.data["plant.x"], first.data["plant.x"])
    monkeypatch.setattr(master, "_MODEL_DESCRIPTION_VERSION", "another reader")
    assert _run(ssp, tmp_path, output_dir=tmp_path / "c").success and len(read) == 6
