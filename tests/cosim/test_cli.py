"""cosim.cli: exit codes, one-line errors, run and info."""

import ssd_writer as w
from cosim.cli import main


def _system(tmp_path, fmus):
    comps = [w.component("src", "resources/c.fmu", [("y", "output")]),
             w.component("ctl", "resources/s.fmu", [("r", "input"),
                                                    ("x", "input")])]
    return w.write_ssp(tmp_path / "sys.ssp",
                       w.ssd(comps, [w.connection("src.y", "ctl.r")],
                             start=0, stop=1, step=0.5),
                       {"resources/c.fmu": fmus["CosimTestCounter"],
                        "resources/s.fmu": fmus["CosimTestSampler"]})


def test_run_writes_results(tmp_path, fmus, capsys):
    p = _system(tmp_path, fmus)
    out = tmp_path / "out"
    code = main(["run", str(p), "--output-dir", str(out), "--set",
                 "ctl.gain=3", "--record", "ctl.u", "--duration", "1.5"])
    assert code == 0, capsys.readouterr().err
    lines = (out / "sys.csv").read_text().splitlines()
    assert lines == ['"time","ctl.u"', "0.0,0.0", "0.5,3.0", "1.0,6.0",
                     "1.5,9.0"]
    assert (out / "sys.json").exists()


def test_invalid_input_exit_2_one_line(tmp_path, fmus, capsys):
    p = _system(tmp_path, fmus)
    code = main(["run", str(p), "--output-dir", str(tmp_path), "--set",
                 "ctl.nope=1"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("cosim: error: override ctl.nope: FMU "
                          "'CosimTestSampler' has no variable 'nope'")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert main(["run", str(tmp_path / "missing.ssp")]) == 2


def test_info_prints_order(tmp_path, fmus, capsys):
    assert main(["info", str(_system(tmp_path, fmus))]) == 0
    out = capsys.readouterr().out
    assert "stepping order (gauss-seidel): src, ctl" in out
    assert "src.y -> ctl.r" in out
