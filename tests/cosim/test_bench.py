"""cosim bench: a short smoke run of the machinery with numeric sanity checks (no timing)."""

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import zipfile

from prosthesis_rig_cosim.rig.bench import run_bench, stride_stats, summary_lines

ROOT = Path(__file__).resolve().parent.parent.parent


def test_stride_stats_cuts_at_phase_wrap():
    t = np.arange(0, 6, 0.01)
    phase = (t / 1.5) % 1.0
    q3 = np.sin(2 * np.pi * t / 1.5) * (1 + 0.0 * t)
    fe = 1000 * np.clip(np.sin(2 * np.pi * t / 1.5), 0, None)
    st = stride_stats(t, phase, q3, fe, after=1.0)
    assert st["start"].tolist() == [1.5, 3.0], "complete strides after 1 s only"
    assert np.allclose(st["knee_range"], 2.0, atol=1e-3)
    assert np.allclose(st["peak_fe"], 1000.0, atol=1.0)


@pytest.mark.slow
def test_bench_smoke(tmp_path):
    from prosthesis_rig_cosim.rig.artefacts import ensure_built
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    b = run_bench(ssp, duration=0.2, repeats=1, output_dir=tmp_path, memory=False,
                  report=None)
    assert json.loads((tmp_path / "bench.json").read_text()) == json.loads(json.dumps(b))
    assert b["steps"] == 400
    machine = b["machine"]
    assert machine["cores"] == os.cpu_count() and machine["processor"]
    assert 0.0 < machine["reference_s"] < 60.0 and 0.0 < machine["reference_s_after"] < 60.0
    assert {g["goal"].split()[0] for g in b["goals"]} >= {
        "compiled.real_time_factor", "interpreted.real_time_factor", "compiled.vs_fmpy",
        "compiled.vs_floor"}
    lines = summary_lines(b)
    assert lines[0].startswith("machine: ") and f"{machine['cores']} cores" in lines[0]
    for name in ("compiled", "interpreted"):
        row = next(line for line in lines if line.startswith(name))
        assert f"{b[name]['real_time_factor']:.2f}" in row and row.endswith("none"), row
    verdicts = [line for line in lines if line.startswith("goal ")]
    assert len(verdicts) == len(b["goals"])
    assert all(line.endswith((", met", ", not met", ", not measured")) for line in verdicts)
    with zipfile.ZipFile(tmp_path / "interpreted" / "rpbc_backlash.ssp") as archive:
        plant = archive.read("resources/Plant.fmu")
    (tmp_path / "Plant.fmu").write_bytes(plant)
    names = zipfile.ZipFile(tmp_path / "Plant.fmu").namelist()
    assert not any("kernels_compiled" in n for n in names), "built without compiled kernels"
    for name in ("compiled", "interpreted"):
        c = b[name]
        assert c["errors"] == {}, name
        for key in ("real_time_factor", "vs_fmpy", "vs_floor", "vs_monolithic", "peak_rss_mb"):
            assert isinstance(c[key], float) and math.isfinite(c[key]) and c[key] > 0, (name, key)
        diff = c["final_state_max_abs_diff_vs_master"]
        assert diff["compared_values"] == 26, "every exchanged Real output compared"
        assert diff["floor"] == 0.0, "the floor makes the master's calls: bit-identical"
        assert diff["monolithic"] < 1e-6, "the no-FMI loop computes the same closed loop"
        split = c["time_split_s"]
        assert set(split["fmi_calls_per_fmu"]) == {"gait", "hip_drive", "thigh_drive", "plant",
                                                   "sensors", "controller"}
        calls = sum(sum(row.values()) for row in split["fmi_calls_per_fmu"].values())
        assert 0.5 * split["fmi_calls_timed_run"] < calls < split["fmi_calls_timed_run"], \
            "the timed calls make most of the timed loop"
        assert 0 < split["do_step_total"] < calls
        assert split["setup_and_teardown"] > 0
    _check_instructions(b, lines, names)


def test_master_and_floor_take_turns_and_merge(monkeypatch, tmp_path):
    from prosthesis_rig_cosim.rig import bench

    spawned = []

    def fake_spawn(kind, ssp, duration, step, repeats, out, *extra, env=None):
        spawned.append((kind, repeats, extra))
        k = len(spawned)
        figures = {"loop_s": [float(k)], "final": {"x": k}}
        if kind == "master":
            figures["peak_rss_mb"] = 100.0 - k
        if extra:
            figures["calls_s"] = {"plant": {"do_step": 0.1}}
        return figures

    monkeypatch.setattr(bench, "_spawn", fake_spawn)
    m, f = bench._master_and_floor("a.ssp", 1.0, 5e-4, 3, tmp_path, None)
    assert [kind for kind, _, _ in spawned] == ["master", "floor"] * 3
    assert all(repeats == 1 for _, repeats, _ in spawned)
    assert [extra for kind, _, extra in spawned if kind == "floor"] == [(), (), ("--timed",)]
    assert m["loop_s"] == [1.0, 3.0, 5.0] and f["loop_s"] == [2.0, 4.0, 6.0]
    assert m["final"] == {"x": 5} and m["peak_rss_mb"] == 99.0
    assert f["calls_s"] == {"plant": {"do_step": 0.1}}
    assert bench._merged([{"loop_s": [1.0]}, {"error": "worker floor exited with 1: boom"}]) == {
        "error": "worker floor exited with 1: boom"}


def test_vs_floor_pairs_each_master_run_with_the_floor_run_after_it():
    """A change of the machine's speed between two pairs moves the ratio of the
    medians, not the median of the pairs' ratios."""
    from prosthesis_rig_cosim.rig.bench import _figures

    master = {"loop_s": [0.33, 0.66, 0.66], "wall_s": [0.5, 0.8, 0.8]}
    floor = {"loop_s": [0.30, 0.30, 0.60]}   # slowed down before the third pair
    figures = _figures(master, floor, {}, {}, 10.0)
    assert figures["vs_floor"] == pytest.approx(1.1)
    assert figures["vs_floor_of_medians"] == pytest.approx(2.2)
    assert figures["runs_loop_s"] == {"master": master["loop_s"], "floor": floor["loop_s"]}
    assert _figures({"loop_s": [0.4]}, {"loop_s": []}, {}, {}, 10.0)["vs_floor"] is None


def _check_instructions(b, lines, names):
    """The instruction split of each configuration adds up; the interpreted one is pythonfmu's."""
    assert not any("prosthesis_rig_hot_compiled" in n for n in names), "hot paths interpreted"
    for name in ("compiled", "interpreted"):
        counted = b[name]["instructions"]
        if not shutil.which("valgrind"):
            assert "valgrind" in counted["skipped"]
            assert b[name]["floor_instructions_per_s"] is None
            continue
        parts = counted["per_step"]
        speed = b[name]["floor_instructions_per_s"]
        assert speed == parts["total"] * b["steps"] / b[name]["floor_loop_s"]
        assert 1e8 < speed < 1e11, "a processor of 0.1 to 100 G instructions/s"
        assert f"  {name} floor ran at {speed / 1e9:.2f} G instructions/s" in "\n".join(lines)
        assert abs(sum(parts[k] for k in ("master", "crossing", "python", "kernels"))
                   - parts["total"]) < 1e-6 * parts["total"], parts
        assert counted["steps"] == 400 and counted["master_loop_per_step"] > parts["total"]
        assert any(line.startswith(f"{name} floor: 400 steps") for line in lines), lines
    if shutil.which("valgrind"):
        assert b["interpreted"]["instructions"]["runtime"] == "pythonfmu", \
            "built without a compiler: pythonfmu's binary"


def test_floor_speed_is_the_counted_instructions_over_the_floors_wall_time():
    from prosthesis_rig_cosim.rig.bench import floor_speed

    figures = {"floor_loop_s": 0.5, "instructions": {"per_step": {"total": 150_000.0}}}
    assert floor_speed(figures, 20_000) == 6e9
    assert floor_speed({"floor_loop_s": 0.5, "instructions": {"skipped": "no valgrind"}},
                       20_000) is None
    assert floor_speed({"floor_loop_s": None, **figures["instructions"]}, 20_000) is None
