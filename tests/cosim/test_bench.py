"""cosim bench: a short smoke run of the machinery with numeric sanity checks (no timing)."""

import json
import math
from pathlib import Path

import numpy as np

from cosim.rig.bench import run_bench, stride_stats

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


def test_bench_smoke(tmp_path):
    from cosim.rig.artefacts import ensure_built
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    b = run_bench(ssp, duration=0.2, repeats=1, output_dir=tmp_path, memory=False,
                  report=None)
    assert json.loads((tmp_path / "bench.json").read_text()) == json.loads(json.dumps(b))
    assert b["errors"] == {}
    assert b["steps"] == 400
    for key in ("real_time_factor", "vs_fmpy", "vs_floor", "vs_monolithic", "peak_rss_mb"):
        assert isinstance(b[key], float) and math.isfinite(b[key]) and b[key] > 0, key
    diff = b["final_state_max_abs_diff_vs_master"]
    assert diff["compared_values"] == 26, "every exchanged Real output compared"
    assert diff["floor_refresh"] == 0.0, "the floor with the master's calls is bit-identical"
    assert diff["monolithic"] < 1e-6, "the no-FMI loop computes the same closed loop"
    split = b["time_split_s"]
    assert set(split["do_step_per_fmu"]) == {"gait", "hip_drive", "thigh_drive", "plant",
                                             "sensors", "controller"}
    assert 0 < split["do_step_total"] and 0 < split["fmi_set_get_and_loop"], "doStep is part of the loop"
