"""Tests of ``cosim identify``: estimator recovery, CSV errors, linearization, rig end to end."""

import dataclasses
import math
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from cosim.rig.identify import (CHANNELS, Recording, estimate, fit_percent, identification_plant,
                            identify_recording, linearized_check, read_recording, run_identify,
                            validate)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "fmus"))
from prosthesis_rig_excitation import multisine_table, prbs_bits  # noqa: E402

H = 5e-4


def _synthetic(b, k, *, offset=0.0, gravity=0.0, scale=1.0, theta0=math.pi / 2, seconds=6.0,
               noise=0.0, seed=0, amplitude=1.0):
    """Exact zero-order-hold response of theta'' = -b theta' + k u + offset + gravity cos(theta/scale).

    ``noise``: std of a seeded white disturbance acceleration, relative to k * amplitude.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds / H)
    table = multisine_table(0.2, 20.0, 0.25)
    u = amplitude * table[(np.arange(n) * H * 0.25 % 1.0 * len(table)).astype(int)]
    alpha = math.exp(-b * H)
    theta, w = np.empty(n), np.empty(n)
    theta[0], w[0] = theta0 * scale, 0.0
    for i in range(n - 1):
        force = (k * u[i] + offset + gravity * math.cos(theta[i] / scale)
                 + noise * k * amplitude * rng.standard_normal())
        w[i + 1] = alpha * w[i] + (1 - alpha) / b * force
        theta[i + 1] = theta[i] + force / b * H + (w[i] - force / b) * (1 - alpha) / b
    return Recording(np.arange(n) * H, u, theta, w, source="synthetic")


@pytest.mark.parametrize("channel, b, k, offset, gravity", [
    ("hip", 44.4, 1610.0, 2400.0, 0.0),
    ("thigh", 6.5, 10.0, 0.0, 12.8),
], ids=["hip", "thigh"])
def test_estimate_recovers_known_constants_with_noise(channel, b, k, offset, gravity):
    rec = _synthetic(b, k, offset=offset, gravity=gravity, scale=CHANNELS[channel].scale,
                     noise=0.05, seed=7, amplitude=1.0 if channel == "hip" else 0.3)
    est = estimate(rec, channel)
    assert est.b == pytest.approx(b, rel=0.02), "b/J within 2 %"
    assert est.k == pytest.approx(k, rel=0.02), "k/J within 2 %"
    if channel == "thigh":
        assert est.gravity == pytest.approx(gravity, rel=0.02), "gravity term within 2 %"


def test_estimate_is_insensitive_to_a_one_sample_input_shift():
    rec = _synthetic(6.5, 10.0, gravity=12.8, amplitude=0.3)
    shifted = dataclasses.replace(rec, voltage=np.roll(rec.voltage, 1))
    est = estimate(shifted, "thigh")
    assert est.b == pytest.approx(6.5, rel=1e-3)
    assert est.k == pytest.approx(10.0, rel=1e-3)


def test_validate_fits_a_second_record_of_the_same_system():
    est = estimate(_synthetic(6.5, 10.0, gravity=12.8, amplitude=0.3, seed=1, noise=0.01), "thigh")
    val = validate(est, _synthetic(6.5, 10.0, gravity=12.8, amplitude=0.2, seconds=4.0))
    assert val.fit_velocity > 98.0
    wrong = dataclasses.replace(est, k=2.0 * est.k)
    assert validate(wrong, _synthetic(6.5, 10.0, gravity=12.8, amplitude=0.2)).fit_velocity < 60.0


def test_fit_percent_reference_values():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="constant signal"):
        fit_percent(np.ones(3), np.ones(3))


def _write_csv(path, time, voltage, position):
    lines = ["time,voltage,position"] + [f"{float(t)!r},{float(u)!r},{float(x)!r}" for t, u, x in
                                         zip(time, voltage, position)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_round_trip_identifies_the_thigh(tmp_path):
    rec = _synthetic(6.5, 10.0, gravity=12.8, amplitude=0.3, seconds=8.0, noise=0.01, seed=3)
    path = _write_csv(tmp_path / "thigh.csv", rec.time, rec.voltage, rec.position)
    report = identify_recording(path, "thigh", tmp_path / "out", plots=False)
    assert report["thigh"]["b"] == pytest.approx(6.5, rel=0.02)
    assert report["thigh"]["k"] == pytest.approx(10.0, rel=0.02)
    assert report["thigh"]["fit"] > 95.0
    assert (tmp_path / "out" / "identify.json").is_file()


def _good(n=2000):
    t = np.arange(n) * H
    return t, np.sin(2 * math.pi * 3 * t), np.cumsum(np.sin(2 * math.pi * 3 * t)) * H


@pytest.mark.parametrize("mutate, message", [
    (lambda t, u, x: ("time,volts,position", t, u, x), "missing column"),
    (lambda t, u, x: (None, t[:500], u[:500], x[:500]), "too short: 500 samples"),
    (lambda t, u, x: (None, np.where(np.arange(len(t)) == 100, t[99], t), u, x),
     "not strictly increasing at data row 101"),
    (lambda t, u, x: (None, t * (1 + 0.5 * (np.arange(len(t)) > 1000)), u, x), "uneven"),
    (lambda t, u, x: (None, t, np.sign(u) * 10.0, x), "saturated at the"),
    (lambda t, u, x: (None, t, np.zeros_like(u), x), "voltage is constant"),
], ids=["missing", "short", "non-monotone", "uneven", "saturated", "constant"])
def test_read_recording_rejects_bad_files(tmp_path, mutate, message):
    header, t, u, x = mutate(*_good())
    path = _write_csv(tmp_path / "bad.csv", t, u, x)
    if header:
        text = path.read_text().splitlines()
        path.write_text("\n".join([header] + text[1:]) + "\n")
    with pytest.raises(ValueError, match=message) as info:
        read_recording(path, "thigh")
    assert str(path) in str(info.value), "the message names the file"


def test_cli_handler_reports_bad_file_as_one_line(tmp_path, capsys):
    path = tmp_path / "empty.csv"
    path.write_text("")
    args = Namespace(data=path, channel="hip", output_dir=tmp_path, coulomb=False,
                     no_plots=True, stop_time=None)
    assert run_identify(args) == 1
    assert capsys.readouterr().err.strip() == f"cosim: error: {path}: the file is empty; " \
        "expected a header with time, voltage, position"


def test_linearized_hip_without_friction_gives_the_paper_constants():
    from components.parameters import NOMINAL_PLANT
    lin = linearized_check("hip", identification_plant(dataclasses.replace(NOMINAL_PLANT, f=0.0)))
    assert lin.b == pytest.approx(44.4, rel=1e-3), "b_slide / M_eq"
    assert lin.k == pytest.approx(1610.0, rel=1e-3), "K_a1 2 pi / p / M_eq"
    assert min(abs(p) for p in lin.poles) < 1e-6, "free slide: a pole at the origin"


def test_linearized_thigh_with_locked_knee_gives_the_paper_constants():
    lin = linearized_check("thigh")
    assert lin.b == pytest.approx(6.5, rel=0.01)
    assert lin.k == pytest.approx(10.0, rel=0.01)
    assert lin.stiffness > 0.0, "hanging thigh: a gravity pendulum"


def test_multisine_has_unit_peak_and_only_in_band_harmonics():
    table = multisine_table(1.0, 5.0, 0.5, samples=4096)
    assert np.max(np.abs(table)) == pytest.approx(1.0)
    spectrum = np.abs(np.fft.rfft(table))
    excited = np.nonzero(spectrum > 1e-6 * spectrum.max())[0]
    assert list(excited) == list(range(2, 11)), "harmonics 2..10 of 0.5 Hz, nothing else"


def test_prbs_is_balanced_and_seeded():
    bits = prbs_bits(32767, seed=5)
    assert set(np.unique(bits)) == {-1.0, 1.0}
    assert abs(bits.sum()) == 1.0, "maximum-length sequence: one more +1 than -1"
    assert not np.array_equal(prbs_bits(100, 5), prbs_bits(100, 6))


def test_identify_simulated_rig_end_to_end(tmp_path):
    args = Namespace(data=None, channel="both", output_dir=tmp_path, coulomb=False,
                     no_plots=False, stop_time=3.0)
    assert run_identify(args) == 0
    import json
    report = json.loads((tmp_path / "identify.json").read_text())
    for channel in ("hip", "thigh"):
        entry = report[channel]
        assert abs(entry["error_percent"]["b"]) < 15.0, f"{channel} b/J within 15 % of the paper"
        assert abs(entry["error_percent"]["k"]) < 15.0, f"{channel} k/J within 15 % of the paper"
        assert entry["fit"] >= 90.0, f"{channel} validation fit"
        assert all(Path(p).is_file() for p in entry["plots"])


def test_identification_archive_builds_are_byte_identical(tmp_path):
    """Two builds give the same bytes, whatever the time stamps of the files they pack."""
    import os
    import zipfile

    from cosim.rig.identify import build_fmus, build_system

    first = build_system("thigh", tmp_path / "a")  # builds its own FMUs
    fmus = build_fmus(tmp_path / "fmus")
    day_ago = first.stat().st_mtime - 86400.0
    for fmu in fmus:
        os.utime(fmu, (day_ago, day_ago))
    second = build_system("thigh", tmp_path / "b", fmus)
    assert first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(second) as archive:
        names = archive.namelist()
    assert names == sorted(names) and "SystemStructure.ssd" in names
    assert {f"resources/{f.name}" for f in fmus} <= set(names)
