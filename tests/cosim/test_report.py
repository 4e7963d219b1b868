"""Tests of cosim.calibrate and cosim.report: search logic, file edits, tables, targets."""

import json
import math

import numpy as np
import pytest

from cosim import calibrate


def _ramp_peak(h):
    """Peak force growing 50 N/mm above 0.050 m: 1000 N at exactly 0.070 m."""
    return max(0.0, 5.0e4 * (h - 0.050))


def test_calibrate_finds_linear_crossing_within_tolerance():
    cal = calibrate.calibrate("x.ssp", evaluate=_ramp_peak, tolerance=0.001)
    assert cal.hip_offset == pytest.approx(0.070, abs=5e-5)
    assert abs(cal.relative_error) <= 0.001
    scan = [h for h, _ in cal.history[:8]]
    assert scan[:3] == pytest.approx([0.044, 0.048, 0.052]), "coarse scan in 4 mm steps"


def _non_monotonic_peak(h):
    """A backlash-like hump at 0.058 m on the ramp: crosses 1000 N near 0.057 m, falls
    back below it at 0.061 m and crosses again at 0.070 m."""
    return _ramp_peak(h) + 800.0 * math.exp(-((h - 0.058) / 0.003) ** 2)


def test_calibrate_scan_brackets_the_first_crossing():
    cal = calibrate.calibrate("x.ssp", evaluate=_non_monotonic_peak, tolerance=0.001)
    assert 0.056 <= cal.hip_offset <= 0.058, "must stay on the first branch"
    assert abs(cal.relative_error) <= 0.001
    # plain bisection on the whole range [0.044, 0.090] would take the other branch
    lo, hi = 0.044, 0.090
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _non_monotonic_peak(mid) < 1000.0 else (lo, mid)
    assert lo > 0.065


def test_calibrate_steps_down_when_start_is_above():
    cal = calibrate.calibrate("x.ssp", evaluate=_ramp_peak, start=0.090, tolerance=0.001)
    assert cal.hip_offset == pytest.approx(0.070, abs=5e-5)


def test_calibrate_raises_when_target_unreachable():
    with pytest.raises(ValueError, match="stays below 1000 N up to hip_offset = 60.0 mm"):
        calibrate.calibrate("x.ssp", evaluate=lambda h: 10.0, scan_max=0.060)


def test_write_hip_offsets_changes_only_those_numbers(tmp_path):
    text = ('{\n  "_comment": ["gait.hip_offset is a placeholder"],\n'
            '  "a": {"system": "rpbc.ssd", "parameters": {"gait.hip_offset": 0.069}},\n'
            '  "b": {"parameters": {"gait.hip_offset": 0.069, "x.y": 1}}\n}\n')
    path = tmp_path / "scenarios.json"
    path.write_text(text)
    calibrate.write_hip_offsets({"b": 0.0654321}, path)
    new = path.read_text()
    assert json.loads(new)["b"]["parameters"] == {"gait.hip_offset": 0.065432, "x.y": 1}
    assert json.loads(new)["a"]["parameters"]["gait.hip_offset"] == 0.069
    assert new.replace("0.065432", "0.069") == text
