"""`cosim sweep` under faults, through the CLI in a subprocess (issue 30).

Signals on a local dask cluster (exit 130 within 2 s, the finished rows in a
valid table, no process of the cluster left, nothing left in TMPDIR), SIGKILL
(the workers end themselves), the folder lock shared with `cosim run`, the
per-run time limit, `--resume` after the experiment changed, and a file-size
limit (exit 1, a valid table).
"""

import csv
import signal
import subprocess
import sys
import time

import pytest

import ssd_writer as w
from processes import family as processes_below, gone

_PACED = [("step_sleep", "Real", 0.01)]


def _system(tmp_path, fmus, name="paced", params=_PACED):
    model = "ReliabilityTestHostile"
    comp = w.component("f", f"resources/{model}.fmu", [("y", "output")],
                       [w.binding(list(params))])
    text = w.ssd([comp], [], start=0, stop=1.0, step=0.01)
    return w.write_ssp(tmp_path / f"{name}.ssp", text, {f"resources/{model}.fmu": fmus[model]})


def _spec(tmp_path, system, values, run="", name="spec.toml"):
    path = tmp_path / name
    path.write_text(f'system = "{system}"\n[run]\n{run}\n[parameters]\n'
                    f'"f.event_time" = {values}\n')
    return path


def _table(path):
    """The rows of a table; every line a whole row with as many cells as the header."""
    text = path.read_text()
    assert text.endswith("\n")
    rows = list(csv.reader(text.splitlines()))
    assert all(len(r) == len(rows[0]) for r in rows), "whole rows"
    return [dict(zip(rows[0], r)) for r in rows[1:]]


def _error_line(err):
    lines = [ln for ln in err.splitlines() if ln.startswith("cosim: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _start_sweep(cli, spec, out, wait, *extra):
    proc = cli.popen("sweep", spec, "--workers", "2", "--output-dir", out, "--quiet", *extra)
    wait(lambda: (out / "sweep.csv").exists() and len(_table(out / "sweep.csv")) >= 2,
         timeout=120)
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["int", "term"])
def test_a_signal_ends_a_sweep_within_2_s_with_its_rows(tmp_path, fmus, cli, wait, sig):
    spec = _spec(tmp_path, _system(tmp_path, fmus), [2.0 + k for k in range(40)])
    out = tmp_path / "out"
    proc = _start_sweep(cli, spec, out, wait)
    family = processes_below(proc.pid)
    assert len(family) >= 2, "the cluster's workers run"
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0
    assert proc.returncode == 130, err
    line = _error_line(err)
    assert line.startswith(f"cosim: error: sweep interrupted by {sig.name}: "), line
    rows = _table(out / "sweep.csv")
    assert 2 <= len(rows) < 40 and all(r["status"] == "ok" for r in rows)
    assert f"{len(rows)} runs finished" in line
    assert gone(family, 2.0) == [], "no process of the cluster outlives the sweep"
    assert cli.leftovers() == [], "dask's scratch space and the runs' folders removed"
    assert sorted(p.name for p in out.iterdir()) == ["sweep.csv"]


def test_workers_end_when_the_sweep_is_killed(tmp_path, fmus, cli, wait):
    spec = _spec(tmp_path, _system(tmp_path, fmus), [2.0 + k for k in range(12)])
    out = tmp_path / "out"
    proc = _start_sweep(cli, spec, out, wait)
    family = processes_below(proc.pid)
    proc.kill()
    proc.communicate(timeout=30)
    assert gone(family, 2.0) == [], "the workers noticed their parent is gone"
    rows = _table(out / "sweep.csv")
    assert len(rows) >= 2
    # the next command removes what the killed one could not (its folders name its pid)
    rc, _, err = cli("sweep", spec, "--sequential", "--output-dir", out, "--quiet", "--resume")
    assert rc == 0, err
    assert cli.leftovers() == []
    assert len(_table(out / "sweep.csv")) == 12


def test_one_sweep_or_run_at_a_time_per_folder(tmp_path, fmus, cli, wait):
    system = _system(tmp_path, fmus)
    spec = _spec(tmp_path, system, [2.0 + k for k in range(40)])
    out = tmp_path / "out"
    first = _start_sweep(cli, spec, out, wait)
    try:
        rc, _, err = cli("sweep", spec, "--sequential", "--output-dir", out, "--quiet")
        assert rc == 2, err
        assert _error_line(err).startswith(f"cosim: error: output folder {out} is in use by "
                                           f"another run (pid {first.pid}")
        rc, _, err = cli("run", system, "--output-dir", out, "--quiet")
        assert rc == 2 and "is in use by another run" in _error_line(err)
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=30)
    assert first.returncode == 130
    assert all(r["status"] == "ok" for r in _table(out / "sweep.csv"))


def test_a_hanging_run_is_ended_at_its_limit_and_the_sweep_goes_on(tmp_path, fmus, cli):
    system = _system(tmp_path, fmus, "hang", [("mode", "Integer", 1)])  # sleeps from event_time
    spec = _spec(tmp_path, system, [2.0, 0.5, 3.0])
    out = tmp_path / "out"
    began = time.monotonic()
    rc, _, err = cli("sweep", spec, "--workers", "2", "--output-dir", out, "--quiet",
                     "--run-timeout", "2")
    assert time.monotonic() - began < 60
    assert rc == 1, err
    assert "run_0001: run exceeded the time limit of 2 s per run" in _error_line(err)
    rows = _table(out / "sweep.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert float(rows[1]["wall_time_s"]) == 2.0
    assert cli.leftovers() == []


def test_resume_reruns_the_rows_of_another_experiment(tmp_path, fmus, cli):
    system = _system(tmp_path, fmus, params=[])
    out = tmp_path / "out"
    rc, _, err = cli("sweep", _spec(tmp_path, system, [2.0, 3.0, 4.0], "stop_time = 1.0"),
                     "--sequential", "--output-dir", out, "--quiet")
    assert rc == 0, err
    first = _table(out / "sweep.csv")
    assert {r["run_settings"] for r in first} == {"stop_time=1.0"}
    rc, _, err = cli("sweep", _spec(tmp_path, system, [2.0, 3.0, 4.0, 5.0], "stop_time = 1.0"),
                     "--sequential", "--output-dir", out, "--resume")
    assert rc == 0, err
    assert "resume: kept 3 of the 4 runs" in err and "again" not in err
    rc, _, err = cli("sweep", _spec(tmp_path, system, [2.0, 3.0, 4.0, 5.0], "stop_time = 0.5"),
                     "--sequential", "--output-dir", out, "--resume")
    assert rc == 0, err
    assert ("resume: kept 0 of the 4 runs" in err and "running 4 again: 4 were made with "
            "other run settings (stop_time=1.0 instead of stop_time=0.5)" in err), err
    rows = _table(out / "sweep.csv")
    assert [float(r["f.event_time"]) for r in rows] == [2.0, 3.0, 4.0, 5.0]
    assert {r["run_settings"] for r in rows} == {"stop_time=0.5"}
    rebuilt = _system(tmp_path, fmus, params=[("step_sleep", "Real", 0.0)])  # other content
    rc, _, err = cli("sweep", _spec(tmp_path, rebuilt, [2.0, 3.0, 4.0, 5.0], "stop_time = 0.5"),
                     "--sequential", "--output-dir", out, "--resume")
    assert rc == 0 and "4 were made from another version of the system" in err, err


def test_a_full_disk_leaves_a_valid_table_and_exit_1(tmp_path, fmus, cli):
    spec = _spec(tmp_path, _system(tmp_path, fmus, params=[]), [2.0 + k for k in range(30)])
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                             capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("cannot mount a tmpfs here")
    try:
        out = disk / "out"
        out.mkdir()
        filler = disk / "filler"
        with open(filler, "wb") as f:   # the disk full but for two pages
            try:
                f.write(b"x" * (64 << 10))
            except OSError:
                pass
        with open(filler, "r+b") as f:
            f.truncate(max(0, filler.stat().st_size - (8 << 10)))
        rc, _, err = cli("sweep", spec, "--sequential", "--output-dir", out, "--quiet")
        assert rc == 1, err
        line = _error_line(err)
        assert "No space left on device" in line and "sweep.csv" in line, line
        rows = _table(out / "sweep.csv")
        assert 1 <= len(rows) < 30 and all(r["status"] == "ok" for r in rows)
        assert f"holds {len(rows)} of the" in line or f"with {len(rows)} runs" in line, line
        assert sorted(p.name for p in out.iterdir()) == ["sweep.csv"], "no cut or temporary file"
    finally:
        subprocess.run(["umount", str(disk)], check=True)
    assert cli.leftovers() == []
