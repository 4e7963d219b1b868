"""Kinematics against homogeneous transforms of Fig. 2 and finite differences."""

import math

import numpy as np
import pytest

from components.kinematics import (centre_of_mass_positions, contact_jacobian, contact_point,
                                   knee_position)
from components.parameters import NOMINAL_PLANT

RNG = np.random.default_rng(20140101)
CONFIGURATIONS = [np.array([RNG.uniform(-0.1, 0.1), RNG.uniform(0.6, 2.4), RNG.uniform(-0.2, 1.3)])
                  for _ in range(8)]


def _trans(axis: int, distance: float) -> np.ndarray:
    t = np.eye(4)
    t[axis, 3] = distance
    return t


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def frame3_to_world(q, p, d0: float = 0.1) -> np.ndarray:
    """Composite transform A10 A21 A32 (z0 down, y0 out of plane), with the d0 offset."""
    a10 = _trans(2, q[0]) @ _rot_x(math.pi / 2)
    a21 = _rot_z(q[1]) @ _trans(2, d0) @ _trans(0, p.l2)
    a32 = _rot_z(q[2]) @ _trans(0, p.c3)
    return a10 @ a21 @ a32


@pytest.mark.parametrize("q", CONFIGURATIONS)
def test_contact_point_equals_composite_transform(q):
    point = frame3_to_world(q, NOMINAL_PLANT) @ np.array([NOMINAL_PLANT.l_cx, -NOMINAL_PLANT.l_cy, 0, 1])
    x_lc, z_lc = contact_point(q, NOMINAL_PLANT)
    assert x_lc == pytest.approx(point[0], abs=1e-12)
    assert z_lc == pytest.approx(point[2], abs=1e-12)


@pytest.mark.parametrize("q", CONFIGURATIONS)
def test_contact_jacobian_equals_finite_differences(q):
    step = 1e-6
    numeric = np.zeros((3, 3))
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = step
        plus, minus = contact_point(q + dq, NOMINAL_PLANT), contact_point(q - dq, NOMINAL_PLANT)
        numeric[0, j] = (plus[0] - minus[0]) / (2 * step)
        numeric[2, j] = (plus[1] - minus[1]) / (2 * step)
    np.testing.assert_allclose(contact_jacobian(q, NOMINAL_PLANT), numeric, atol=1e-8)


def test_contact_point_hanging_leg_is_below_hip_and_forward_by_l_cy():
    p = NOMINAL_PLANT
    x_lc, z_lc = contact_point([0.02, math.pi / 2, 0.0], p)
    assert z_lc == pytest.approx(0.02 + p.l2 + p.c3 + p.l_cx)
    assert x_lc == pytest.approx(p.l_cy)


def test_q1_positive_moves_foot_down():
    lower = contact_point([0.05, 1.4, 0.2], NOMINAL_PLANT)[1]
    upper = contact_point([0.0, 1.4, 0.2], NOMINAL_PLANT)[1]
    assert lower - upper == pytest.approx(0.05)


@pytest.mark.parametrize("q", CONFIGURATIONS[:3])
def test_centre_of_mass_positions_match_transforms(q):
    p = NOMINAL_PLANT
    a30 = frame3_to_world(q, p)
    a20 = _trans(2, q[0]) @ _rot_x(math.pi / 2) @ _rot_z(q[1]) @ _trans(0, p.l2)
    thigh = a20 @ np.array([p.c2, 0, 0, 1])
    com = centre_of_mass_positions(q, p)
    np.testing.assert_allclose(com[1], thigh[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(com[2], a30[[0, 2], 3], atol=1e-12)
    np.testing.assert_allclose(knee_position(q, p), a20[[0, 2], 3], atol=1e-12)
