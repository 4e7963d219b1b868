"""cosim tune: specs, studies on Optuna through the sweep engine (in sequence, a local
cluster, a scheduler and workers), resume after a killed process, failed trials, outputs."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from prosthesis_rig_cosim import tune
from prosthesis_rig_cosim.cli import main
from prosthesis_rig_cosim.sweeps import read_table
from prosthesis_rig_cosim.tune import STORAGE_NAME, TRIALS_NAME, load_spec

from test_sweep import dask_cluster  # noqa: F401  (the fixture: a scheduler and two workers)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

ROOT = Path(__file__).parents[2]
#: Columns that depend on where and when a trial ran, not on what it computed.
_PLACE_AND_TIME = {"wall_time_s", "worker"}


@pytest.fixture(scope="module")
def archives(tmp_path_factory):
    """Private copies of the archives the tests and the examples run (built first when stale)."""
    from prosthesis_rig_cosim.rig.calibrate import snapshot
    from prosthesis_rig_cosim.rig.systems import ssp_dir
    names = ["rpbc_backlash.ssp", "rpbc_nominal.ssp", "smc_nominal.ssp"]
    copies = snapshot([ssp_dir() / n for n in names], tmp_path_factory.mktemp("archives"))
    return dict(zip([Path(n).stem for n in names], copies))


def _spec(folder, archive, body, name="tune.toml"):
    path = Path(folder) / name
    path.write_text(f'system = "{archive}"\n' + body)
    return path


#: 4 trials of 0.5 s of the RPBC, two thigh gains, seeded TPE.
_SMALL = """
objectives = ["chatter_u2"]
constraints = ["rms_q2_deg <= 3.0"]
trials = 4
seed = 3
reference = "the paper's gains"

[run]
stop_time = 0.5

[parameters]
"controller.lambda2" = { range = [2.0, 20.0], log = true }
"controller.pi2" = { range = [0.01, 1.0], log = true }
"""


def _outcome(rows):
    """What each trial computed (no wall times, no worker names), by system and trial."""
    return {(r["system"], r["trial"]): {k: v for k, v in r.items() if k not in _PLACE_AND_TIME}
            for r in rows}


@pytest.fixture(scope="module")
def in_sequence(archives, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sequence")
    return tune(_spec(folder, archives["rpbc_backlash"], _SMALL), output_dir=folder / "out",
                sequential=True)


def test_a_study_in_sequence_writes_trials_front_figure_and_sets(in_sequence):
    rows = read_table(in_sequence.table)
    assert [r["trial"] for r in rows] == ["reference", "0", "1", "2", "3"]
    reference = rows[0]
    assert (reference["controller.lambda2"], reference["controller.pi2"]) == ("7.5", "0.1"), \
        "the reference point is the archive's own values, the paper's gains"
    assert all(r["status"] == "ok" for r in rows) and all(float(r["wall_time_s"]) > 0
                                                          for r in rows)
    for r in rows[1:]:
        assert 2.0 <= float(r["controller.lambda2"]) <= 20.0
        assert 0.01 <= float(r["controller.pi2"]) <= 1.0
        assert r["feasible"] == ("true" if float(r["rms_q2_deg"]) <= 3.0 else "false")
    assert len({r["chatter_u2"] for r in rows}) == 5, "the gains reached the controller"
    feasible = [r for r in rows[1:] if r["feasible"] == "true"]
    best = min(feasible, key=lambda r: float(r["chatter_u2"]))
    front = read_table(in_sequence.front_table)
    assert [f["point"] for f in front] == [f"trial {best['trial']}", "the paper's gains"]
    assert front[0]["chatter_u2"] == best["chatter_u2"]
    assert in_sequence.figure.stat().st_size > 5000
    assert [p.name for p in in_sequence.sets] == [f"rpbc_backlash_trial_{int(best['trial']):04d}.ssv"]
    assert (in_sequence.table.parent / STORAGE_NAME).stat().st_size > 0


def test_a_front_point_runs_again_from_its_parameter_set_and_its_set_line(in_sequence, tmp_path,
                                                                          archives):
    """``cosim run --parameter-set`` of a front point's SSV gives the trial's metrics exactly."""
    (point, _reference) = read_table(in_sequence.front_table)
    code = main(["run", str(archives["rpbc_backlash"]), "--stop-time", "0.5", "--quiet",
                 "--parameter-set", point["ssv"], "--output-dir", str(tmp_path / "ssv"),
                 "--name", "point"])
    assert code == 0
    metrics = json.loads((tmp_path / "ssv" / "point.json").read_text())["metrics"]
    assert repr(metrics["chatter_u2"]) == point["chatter_u2"]
    sets = point["command"].split(" --set ")[1:]
    assert [s.split("=")[0] for s in sets] == ["controller.lambda2", "controller.pi2"]
    assert [s.split("=")[1] for s in sets] == [point["controller.lambda2"], point["controller.pi2"]]


def test_a_study_takes_the_folder_lock_of_run_and_sweep_and_leaves_no_lock(in_sequence, archives,
                                                                          tmp_path):
    from prosthesis_rig_cosim.results import FolderLock, OutputLocked
    assert not (in_sequence.table.parent / FolderLock.NAME).exists(), "released at the end"
    held = FolderLock(tmp_path / "out")
    held.acquire()  # as a cosim run of this (live) process would
    try:
        with pytest.raises(OutputLocked, match="in use by another run"):
            tune(_spec(tmp_path, archives["rpbc_backlash"], _SMALL), output_dir=tmp_path / "out",
                 sequential=True)
    finally:
        held.release()


def test_the_same_seed_in_sequence_gives_the_same_trials(in_sequence, archives, tmp_path):
    again = tune(_spec(tmp_path, archives["rpbc_backlash"], _SMALL), output_dir=tmp_path / "out",
                 sequential=True)
    assert _outcome(again.trials) == _outcome(in_sequence.trials)
    other = tune(_spec(tmp_path, archives["rpbc_backlash"], _SMALL.replace("seed = 3", "seed = 4"),
                       "other.toml"), output_dir=tmp_path / "other", sequential=True)
    assert [r["controller.lambda2"] for r in other.trials[1:]] != \
        [r["controller.lambda2"] for r in in_sequence.trials[1:]], "the seed matters"


def test_a_study_on_a_scheduler_and_two_workers(archives, in_sequence, tmp_path, dask_cluster):
    result = tune(_spec(tmp_path, archives["rpbc_backlash"], _SMALL), output_dir=tmp_path / "out",
                  scheduler=dask_cluster)
    trials = [r for r in result.trials if r["trial"] != "reference"]
    assert [r["trial"] for r in trials] == [0, 1, 2, 3]
    assert [r["status"] for r in trials] == ["ok"] * 4
    from distributed import Client
    with Client(dask_cluster, timeout=30) as client:
        workers = set(client.scheduler_info()["workers"])
    assert {r["worker"] for r in result.trials} == workers, "both workers ran trials"
    reference = _outcome(result.trials)[("rpbc_backlash", "reference")]
    assert reference == _outcome(in_sequence.trials)[("rpbc_backlash", "reference")]


def test_a_failing_run_is_a_failed_trial_and_the_study_goes_on(archives, tmp_path):
    """An impossible plant mass fails its run: recorded as failed with the message; the
    other trials are told as usual."""
    body = ('objectives = ["rms_q2_deg"]\ntrials = 6\nseed = 1\nsampler = "random"\n'
            '[run]\nstop_time = 0.3\n[parameters]\n"plant.m1" = [3.0, 0.0]\n'
            '"controller.lambda2" = { range = [5.0, 10.0] }\n')
    storage = f"sqlite:///{tmp_path / 'elsewhere.db'}"  # any SQLAlchemy URL
    result = tune(_spec(tmp_path, archives["rpbc_backlash"], body), output_dir=tmp_path / "out",
                  sequential=True, storage=storage)
    assert not (tmp_path / "out" / STORAGE_NAME).exists()
    trials = [r for r in result.trials if r["trial"] != "reference"]
    assert len(trials) == 6
    assert {r["status"] for r in trials} == {"ok", "failed"}
    for r in trials:
        assert (r["status"] == "failed") == (r["plant.m1"] == 0.0)
        if r["status"] == "failed":
            assert "m1" in r["error"] and "rms_q2_deg" not in r
    import optuna
    study = optuna.load_study(study_name="tune/rpbc_backlash", storage=storage)
    states = {t.number: t.state.name for t in study.trials}
    assert states == {r["trial"]: "COMPLETE" if r["status"] == "ok" else "FAIL" for r in trials}


def _complete_count(db: Path) -> int:
    """Complete trials in a study database another process writes (0 while it has none).

    Read with sqlite3, not Optuna: Optuna would create the tables the other
    process is creating.
    """
    import sqlite3
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as db_:
            return db_.execute("SELECT count(*) FROM trials WHERE state = 'COMPLETE'").fetchone()[0]
    except sqlite3.Error:
        return 0


def _finished(db: Path, name: str) -> list:
    """``(number, params, values)`` of the complete trials of a study."""
    import optuna
    study = optuna.load_study(study_name=name, storage=f"sqlite:///{db}")
    return [(t.number, t.params, t.values) for t in study.trials if t.state.name == "COMPLETE"]


def test_resume_after_kill_9_keeps_the_finished_trials_and_their_numbers(archives, tmp_path):
    spec = _spec(tmp_path, archives["rpbc_backlash"], _SMALL.replace("trials = 4", "trials = 6"))
    out, db = tmp_path / "out", tmp_path / "out" / STORAGE_NAME
    cosim = str(Path(sys.executable).with_name("cosim"))
    process = subprocess.Popen([cosim, "tune", str(spec), "--sequential", "--quiet",
                                "--output-dir", str(out)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while _complete_count(db) < 2 and time.monotonic() < deadline:
        assert process.poll() is None, process.stderr.read()
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    process.stderr.close()
    before = _finished(db, "tune/rpbc_backlash")
    assert 2 <= len(before) < 6, "killed mid-study"
    assert main(["tune", str(spec), "--sequential", "--output-dir", str(out)]) == 2, \
        "without --resume an existing study is refused"
    result = tune(spec, output_dir=out, sequential=True, resume=True)
    after = _finished(db, "tune/rpbc_backlash")
    assert after[:len(before)] == before, "the finished trials are kept, with their numbers"
    assert len(after) == 6, "the budget counts finished trials only"
    trials = [r for r in result.trials if r["trial"] != "reference"]
    numbers = [r["trial"] for r in trials]
    assert numbers == list(range(len(numbers))), "numbered on from where the study was"
    interrupted = [r for r in trials if r["status"] == "interrupted"]
    assert len(interrupted) <= 1 and len(trials) == 6 + len(interrupted)
    for lost in interrupted:  # asked again with the same point, as a later trial
        if not {"controller.lambda2", "controller.pi2"} <= set(lost):
            continue  # killed before its point was drawn whole: none is repeated
        again = [r for r in trials if r["trial"] > lost["trial"] and r["status"] == "ok"
                 and r["controller.lambda2"] == lost["controller.lambda2"]]
        assert len(again) == 1
    assert sum(r["trial"] == "reference" for r in result.trials) == 1, "the reference ran once"




@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["int", "term"])
def test_a_signal_ends_a_study_within_2_s_its_tables_written_and_no_worker_left(
        archives, tmp_path, sig):
    """``cosim tune`` keeps ``cosim sweep``'s promise (exit 130, the rows so far, no process
    of its local cluster left), and the study resumes from where the signal left it."""
    from processes import family as processes_below, gone
    spec = _spec(tmp_path, archives["rpbc_backlash"], _SMALL.replace("trials = 4", "trials = 40"))
    out, db = tmp_path / "out", tmp_path / "out" / STORAGE_NAME
    cosim = str(Path(sys.executable).with_name("cosim"))
    process = subprocess.Popen([cosim, "tune", str(spec), "--workers", "2", "--quiet",
                                "--output-dir", str(out)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while _complete_count(db) < 2 and time.monotonic() < deadline:
        assert process.poll() is None, process.stderr.read()
        time.sleep(0.05)
    family = processes_below(process.pid)
    assert len(family) >= 2, "the local cluster's workers run"
    sent = time.monotonic()
    process.send_signal(sig)
    _, err = process.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0
    assert process.returncode == 130, err
    assert f"cosim: error: interrupted by {sig.name}; the study is kept" in err, err
    assert "Traceback" not in err
    assert gone(family, 2.0) == [], "no process of the local cluster outlives the study"
    rows = read_table(out / TRIALS_NAME)
    finished = [r for r in rows if r["trial"] != "reference" and r["status"] == "ok"]
    assert 2 <= len(finished) < 40
    before = _finished(db, "tune/rpbc_backlash")
    resumed = tune(spec, output_dir=out, sequential=True, resume=True)
    assert _finished(db, "tune/rpbc_backlash")[:len(before)] == before
    assert sum(r["status"] == "ok" for r in resumed.trials if r["trial"] != "reference") == 40


@pytest.mark.parametrize("drawn, asked_again", [
    ({}, False), ({"a": 0.5}, False), ({"a": 0.5, "b": 2.0}, True)])
def test_a_trial_left_running_is_asked_again_only_with_its_whole_point(tmp_path, drawn, asked_again):
    """A process killed between ``ask`` and the last ``suggest`` ran nothing: no point to repeat."""
    import optuna
    from optuna.distributions import FloatDistribution
    from prosthesis_rig_cosim.tune import _recover
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}", study_name="s")
    study.set_user_attr("signature", {"objectives": ["f"], "parameters": ["a", "b"]})
    trial = study.ask()
    for name, value in drawn.items():
        trial.suggest_float(name, value, value)
    _recover(study)
    states = [(t.number, t.state.name, t.user_attrs.get("outcome")) for t in study.trials]
    assert states[0] == (0, "FAIL", "interrupted")
    waiting = [t for t in study.trials if t.state.name == "WAITING"]
    assert [t.system_attrs["fixed_params"] for t in waiting] == ([drawn] if asked_again else [])


@pytest.mark.parametrize("body, line, words", [
    ('objectives = ["chatter_u2"]\ntrials = 2\ntrails = 3\n[parameters]\n'
     '"controller.pi2" = { range = [0.1, 1.0] }\n', 4, "unknown key 'trails'"),
    ('objectives = ["a", "b", "c"]\ntrials = 2\n[parameters]\n'
     '"controller.pi2" = { range = [0.1, 1.0] }\n', 2, "one or two different metrics"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[parameters]\n'
     '"controller.pi2" = { range = [0.0, 1.0], log = true }\n', 5, "log-scale range needs low > 0"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[parameters]\n'
     '"controller.pi2" = { range = [1.0, 0.5] }\n', 5, "low < high"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[parameters]\n"controller.pi2" = [0.1]\n'
     '"controller.bogus" = { range = [0.1, 1.0] }\n', 6, "has no variable 'bogus'"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[parameters]\n'
     '"controller.pi2" = { range = [0.1, 2e6] }\n', 5, "above the maximum"),
    ('objectives = ["chatter_u2"]\nconstraints = ["rms_q1_mm < 2"]\ntrials = 2\n[parameters]\n'
     '"controller.pi2" = [0.1]\n', 3, "is not of the form"),
    ('objectives = ["chatter_u2"]\nreference = false\nconstraints = ["rms_q1_mm <= reference"]\n'
     'trials = 2\n[parameters]\n"controller.pi2" = [0.1]\n', 4, "reference = false"),
    ('objectives = ["chatter_u2"]\n[parameters]\n"controller.pi2" = [0.1]\n', None, "trials = N"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[parameters.smc_nominal]\n'
     '"controller.pi2" = [0.1]\n', 4, "names no system of the spec"),
    ('objectives = ["chatter_u2"]\ntrials = 2\n[run]\nstop_time = -1\n[parameters]\n'
     '"controller.pi2" = [0.1]\n', 5, "run.stop_time must be"),
    ('objectives = ["chatter_u2"]\ntrials = 2\nstart_at_reference = true\n[parameters]\n'
     '"controller.pi2" = { range = [0.2, 1.0] }\n', 4, "outside its range [0.2, 1.0] (line 6)"),
])
def test_spec_errors_name_the_line_before_any_run(archives, tmp_path, capsys, body, line, words):
    spec = _spec(tmp_path, archives["rpbc_backlash"], body)
    code = main(["tune", str(spec), "--sequential", "--output-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2, err
    where = f"{spec}:{line}" if line else f"{spec}"
    assert err.startswith(f"cosim: error: {where}: ") and words in err, err
    assert not (tmp_path / "out").exists(), "no run started"


def test_an_objective_no_run_gives_is_an_error_naming_its_line(archives, tmp_path, capsys):
    spec = _spec(tmp_path, archives["rpbc_backlash"], _SMALL.replace(
        '["chatter_u2"]', '["chatter_u9"]'))
    code = main(["tune", str(spec), "--sequential", "--output-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and f"{spec}:3: system" in err and "no run metric 'chatter_u9'" in err, err
    assert not read_table(tmp_path / "out" / TRIALS_NAME), "no trial ran"


@pytest.mark.parametrize("example, where", [("tune_rpbc_chatter", {"sequential": True}),
                                            ("tune_both", {"workers": 2})])
def test_the_examples_run_at_a_small_budget(archives, tmp_path, example, where):
    spec = load_spec(ROOT / "examples" / f"{example}.toml")
    small = replace(spec, trials=3, population=2,
                    settings=replace(spec.settings, stop_time=0.4))
    systems = [archives[s.stem] for s in spec.systems]
    result = tune(small, output_dir=tmp_path / "out", systems=systems, **where)
    stems = [s.stem for s in spec.systems]
    assert [(r["system"], r["trial"]) for r in result.trials] == [
        (stem, n) for stem in stems for n in ("reference", 0, 1, 2)]
    assert all(r["status"] == "ok" for r in result.trials)
    assert [r["point"] for r in result.front if r["system"] in stems].count(
        "the paper's gains") == len(stems)
    assert result.figure.stat().st_size > 5000
    assert spec.start_at_reference
    for system in spec.systems:  # each trial 0 is the paper's point: its reference run again
        reference, first = [r for r in result.trials if r["system"] == system.stem][:2]
        names = [r.name for r in system.parameters]
        assert [first[n] for n in names] == [reference[n] for n in names]
        assert first["chatter_u2"] == reference["chatter_u2"]
