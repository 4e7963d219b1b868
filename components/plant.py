"""The plant: robot + passive knee prosthesis + treadmill (docs/architecture.md "Plant"), Eq. (1)-(3).

State x = [q1, q2, q3, q1_dot, q2_dot, q3_dot] (m, rad, rad, m/s, rad/s, rad/s),
input u = [F1, tau2]: generalized forces along +q1 (N, down) and +q2 (N*m).
Conventions of ``components.kinematics`` (q1 positive down, z down).

Equations of motion, Eq. (1) with every term on the left::

    M(q) qdd + C(q, qd) qd + g(q) + [b_slide q1d + f tanh(q1d / v_f), b q2d, R(q3, q3d) - tau_stop]
        = [F1, tau2, 0] + J_x^T F_x - J_z^T F_e

* M, C, g: ``components.dynamics`` (incl. m0 and Jm r^2; 0 removes them).
* Slide Coulomb friction f sign(q1d), regularised as f tanh(q1d / v_f) with
  v_f = ``slide_friction_velocity`` (smooth, odd, slope f / v_f at rest).
* R: knee damper of Eq. (2)-(3), dissipative sign (``knee_damper_torque``).
* tau_stop: one-sided compliant extension stop at q3 = 0,
  tau_stop = max(0, -k_s q3 - c_s q3d) for q3 < 0, else 0; it never pulls.
* Treadmill: d = z_LC - belt_z is the penetration of the contact point below the
  belt surface (Eq. (A1)); F_e = max(0, k_c d + c_c d_dot) for d > 0, else 0,
  never negative. The ground pushes the foot up (-z). Belt friction
  F_x = -mu F_e tanh(v_rel / v_b) with v_rel = x_LC_dot + belt_speed, the foot's
  velocity relative to a belt moving toward -x. J_x, J_z are rows x and z of J_e.

Integration (:class:`PlantIntegrator`). The stiff part of this model is the
regularised belt friction: its slope mu F_e / v_b (about 1e4 N*s/m at 1000 N)
through a lever of up to 0.9 m on a small inertia has eigenvalues near
-1e4 1/s, which limits explicit RK4 to 25-50 us steps (docs/model.md
s. 5). The integrator therefore splits it off (Strang splitting): a half step of
the friction flow, a classical RK4 step of everything else, another half step of
the friction flow. With q, F_e and J_x frozen, the friction flow moves the
velocities along M^{-1} J_x^T and the relative slip obeys the scalar ODE
dv/dt = -a tanh(v / v_b), a = mu F_e J_x M^{-1} J_x^T, which has the exact
solution sinh(v(t) / v_b) = sinh(v0 / v_b) exp(-a t / v_b). The friction half
steps are thus unconditionally stable and exact; the split is second order.
All hot-path code uses Python floats and a closed-form (cofactor) 3x3 solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import theta2
from .parameters import PlantParameters

__all__ = ["PlantConstants", "PlantOutputs", "plant_rhs", "plant_outputs", "PlantIntegrator",
           "initial_state", "DEFAULT_SUBSTEP"]

#: Internal step: 2 substeps per 5e-4 s communication step (see the convergence test).
DEFAULT_SUBSTEP = 2.5e-4

#: Above this |v / v_b| the friction is saturated to double precision (tanh = 1),
#: and sinh would overflow near 710: the friction flow is then a constant deceleration.
_SATURATED_SLIP = 30.0


@dataclass(frozen=True)
class PlantOutputs:
    """Outputs of the plant at one state (docs/architecture.md, Plant outputs besides the state).

    Attributes
    ----------
    Fe : float
        Vertical ground reaction magnitude, >= 0, N (pushes the foot up).
    Fx : float
        Horizontal belt friction force on the foot along +x, N.
    z_foot : float
        Contact point position along +z, Eq. (A1), m.
    in_contact : bool
        True while the contact point is below the belt surface and F_e > 0.
    energy : float
        Kinetic + gravity + knee-stop spring + belt spring energy, J.
    """

    Fe: float
    Fx: float
    z_foot: float
    in_contact: bool
    energy: float


class PlantConstants:
    """Lumped constants of the plant, computed once from validated parameters.

    Parameters
    ----------
    p : PlantParameters
        Validated here (``ValueError`` naming a bad parameter).
    """

    def __init__(self, p: PlantParameters):
        p.validated()
        self.parameters = p
        a, b, th3, th4, th5, _ = (float(v) for v in theta2(p))
        self.m11 = p.m0 + p.m1 + p.m2 + p.m3
        self.a, self.b_m3c3, self.th3, self.th4, self.th5 = a, b, th3, th4, th5
        self.weight = (p.m1 + p.m2 + p.m3) * p.g
        self.g_a, self.g_b = p.g * a, p.g * b
        self.l2, self.reach, self.l_cy = p.l2, p.c3 + p.l_cx, p.l_cy
        self.b_slide, self.b_thigh, self.f = p.b_slide, p.b, p.f
        self.inv_v_slide = 1.0 / p.slide_friction_velocity
        self.v_belt_reg = p.belt_friction_velocity
        self.damper_lever2 = (p.o_d * p.r_d) ** 2
        self.damper_sq, self.damper_2or = p.o_d ** 2 + p.r_d ** 2, 2.0 * p.o_d * p.r_d
        self.b_flex, self.b_ext = p.b_flex, p.b_ext
        self.k_stop, self.c_stop = p.knee_stop_stiffness, p.knee_stop_damping
        self.belt_z, self.k_belt, self.c_belt = p.belt_z, p.belt_stiffness, p.belt_damping
        self.belt_speed, self.mu = p.belt_speed, p.belt_friction
        self.accelerations = _make_accelerations(self)
        self.friction_flow = _make_friction_flow(self)


def _solve_symmetric(m11, m12, m13, m22, m23, m33, r1, r2, r3):
    """Solve the symmetric 3x3 system M x = r by cofactors (Cramer)."""
    c11 = m22 * m33 - m23 * m23
    c12 = m13 * m23 - m12 * m33
    c13 = m12 * m23 - m13 * m22
    inv_det = 1.0 / (m11 * c11 + m12 * c12 + m13 * c13)
    c22 = m11 * m33 - m13 * m13
    c23 = m12 * m13 - m11 * m23
    c33 = m11 * m22 - m12 * m12
    return ((c11 * r1 + c12 * r2 + c13 * r3) * inv_det,
            (c12 * r1 + c22 * r2 + c23 * r3) * inv_det,
            (c13 * r1 + c23 * r2 + c33 * r3) * inv_det)


def _make_accelerations(k: PlantConstants):
    """Return accelerations(q1, q2, q3, qd1, qd2, qd3, f1, tau2, with_belt_friction).

    The constants are bound as closure variables: this is the hot path of the
    plant, written with Python floats only.
    """
    m11, a, bm, th3, th4, th5 = k.m11, k.a, k.b_m3c3, k.th3, k.th4, k.th5
    weight, g_a, g_b = k.weight, k.g_a, k.g_b
    l2, reach, l_cy = k.l2, k.reach, k.l_cy
    b_slide, b_thigh, f_slide, inv_v_slide = k.b_slide, k.b_thigh, k.f, k.inv_v_slide
    lever2, d_sq, d_2or, b_flex, b_ext = k.damper_lever2, k.damper_sq, k.damper_2or, k.b_flex, k.b_ext
    k_stop, c_stop = k.k_stop, k.c_stop
    belt_z, k_belt, c_belt, belt_speed, mu = k.belt_z, k.k_belt, k.c_belt, k.belt_speed, k.mu
    inv_v_belt = 1.0 / k.v_belt_reg
    sin, cos, tanh = math.sin, math.cos, math.tanh
    solve = _solve_symmetric

    def accelerations(q1, q2, q3, qd1, qd2, qd3, f1, tau2, with_belt_friction):
        s2, c2 = sin(q2), cos(q2)
        sp, cp = sin(q2 + q3), cos(q2 + q3)
        s3, c3 = sin(q3), cos(q3)
        qd23 = qd2 + qd3
        b_cp = bm * cp
        m12, m22, m23 = a * c2 + b_cp, th3 + 2.0 * th4 * c3, th5 + th4 * c3
        # generalized forces: inputs - C qd - g - dissipation
        r1 = (f1 + a * s2 * qd2 * qd2 + bm * sp * qd23 * qd23 + weight
              - b_slide * qd1 - f_slide * tanh(qd1 * inv_v_slide))
        r2 = tau2 + th4 * s3 * (qd2 + qd23) * qd3 + g_a * c2 + g_b * cp - b_thigh * qd2
        b_k = b_flex if qd3 > 0.0 else b_ext
        r3 = -th4 * s3 * qd2 * qd2 + g_b * cp - b_k * lever2 * c3 * c3 / (d_sq + d_2or * s3) * qd3
        if q3 < 0.0:
            tau_stop = -k_stop * q3 - c_stop * qd3
            if tau_stop > 0.0:
                r3 += tau_stop
        shank_x = reach * cp + l_cy * sp
        shank_z = reach * sp - l_cy * cp
        penetration = q1 + l2 * s2 + shank_z - belt_z
        if penetration > 0.0:
            jz2 = l2 * c2 + shank_x
            fe = k_belt * penetration + c_belt * (qd1 + jz2 * qd2 + shank_x * qd3)
            if fe > 0.0:
                r1 -= fe
                r2 -= fe * jz2
                r3 -= fe * shank_x
                if with_belt_friction and mu > 0.0:
                    jx2, jx3 = -l2 * s2 - shank_z, -shank_z
                    fx = -mu * fe * tanh((jx2 * qd2 + jx3 * qd3 + belt_speed) * inv_v_belt)
                    r2 += fx * jx2
                    r3 += fx * jx3
        return solve(m11, m12, b_cp, m22, m23, th5, r1, r2, r3)

    return accelerations


def _accelerations(k: PlantConstants, x, f1, tau2, with_belt_friction):
    """Joint accelerations (floats) at state ``x``; optionally without the belt friction."""
    return k.accelerations(*x, f1, tau2, with_belt_friction)


def _normal_force(k: PlantConstants, x) -> tuple[float, float, float, float]:
    """(F_e, penetration, J_x2, J_x3) at state ``x``; F_e = 0 out of contact."""
    q1, q2, q3, qd1, qd2, qd3 = x
    s2, sp, cp = math.sin(q2), math.sin(q2 + q3), math.cos(q2 + q3)
    shank_x = k.reach * cp + k.l_cy * sp
    shank_z = k.reach * sp - k.l_cy * cp
    penetration = q1 + k.l2 * s2 + shank_z - k.belt_z
    jx2, jx3 = -k.l2 * s2 - shank_z, -shank_z
    if penetration <= 0.0:
        return 0.0, penetration, jx2, jx3
    jz2 = k.l2 * math.cos(q2) + shank_x
    fe = k.k_belt * penetration + k.c_belt * (qd1 + jz2 * qd2 + shank_x * qd3)
    return max(fe, 0.0), penetration, jx2, jx3


def _exact_slip(v0: float, decay: float, v_reg: float) -> float:
    """Solution of dv/dt = -a tanh(v / v_reg) after time t, with decay = a t / v_reg."""
    ratio = v0 / v_reg
    if abs(ratio) > _SATURATED_SLIP:
        shifted = abs(ratio) - decay
        if shifted > _SATURATED_SLIP:
            return math.copysign(shifted * v_reg, v0)
        ratio = math.copysign(shifted, v0)  # tanh = 1 to double precision until here
        decay = 0.0
    return v_reg * math.asinh(math.sinh(ratio) * math.exp(-decay))


def _belt_friction_flow(k: PlantConstants, x, duration: float):
    """Exact flow of the belt friction alone over ``duration`` with q and F_e frozen."""
    if k.mu <= 0.0:
        return x
    fe, _, jx2, jx3 = _normal_force(k, x)
    if fe <= 0.0:
        return x
    q1, q2, q3, qd1, qd2, qd3 = x
    c3, cp = math.cos(q3), math.cos(q2 + q3)
    m12 = k.a * math.cos(q2) + k.b_m3c3 * cp
    y1, y2, y3 = _solve_symmetric(k.m11, m12, k.b_m3c3 * cp, k.th3 + 2.0 * k.th4 * c3,
                                  k.th5 + k.th4 * c3, k.th5, 0.0, jx2, jx3)
    mobility = jx2 * y2 + jx3 * y3  # J_x M^-1 J_x^T, 1/kg
    if mobility <= 0.0:
        return x
    slip = jx2 * qd2 + jx3 * qd3 + k.belt_speed
    decay = k.mu * fe * mobility * duration / k.v_belt_reg
    impulse = (_exact_slip(slip, decay, k.v_belt_reg) - slip) / mobility
    return (q1, q2, q3, qd1 + y1 * impulse, qd2 + y2 * impulse, qd3 + y3 * impulse)


def _make_friction_flow(k: PlantConstants):
    """Return friction_flow(x, duration): :func:`_belt_friction_flow` with bound constants.

    The same arithmetic as ``_normal_force`` and ``_belt_friction_flow``; what
    depends on q alone (penetration, lever arms, M^-1 J_x^T) is kept for the
    last q seen, since the flow does not move q: the second half step of one
    substep and the first of the next (and of the next communication step)
    share it.
    """
    mu = k.mu
    if mu <= 0.0:
        return lambda x, duration: x
    m11, a, bm, th3, th4, th5 = k.m11, k.a, k.b_m3c3, k.th3, k.th4, k.th5
    l2, reach, l_cy, belt_z = k.l2, k.reach, k.l_cy, k.belt_z
    k_belt, c_belt, belt_speed, v_reg = k.k_belt, k.c_belt, k.belt_speed, k.v_belt_reg
    sin, cos = math.sin, math.cos
    cache = [None, None]  # [q, geometry of q]

    def geometry(q1, q2, q3):
        s2, sp, cp = sin(q2), sin(q2 + q3), cos(q2 + q3)
        shank_x = reach * cp + l_cy * sp
        shank_z = reach * sp - l_cy * cp
        penetration = q1 + l2 * s2 + shank_z - belt_z
        if penetration <= 0.0:
            return (penetration,)
        jx2, jx3 = -l2 * s2 - shank_z, -shank_z
        jz2 = l2 * cos(q2) + shank_x
        c3 = cos(q3)
        m12 = a * cos(q2) + bm * cp
        y1, y2, y3 = _solve_symmetric(m11, m12, bm * cp, th3 + 2.0 * th4 * c3,
                                      th5 + th4 * c3, th5, 0.0, jx2, jx3)
        return penetration, jz2, shank_x, jx2, jx3, y1, y2, y3, jx2 * y2 + jx3 * y3

    def friction_flow(x, duration):
        q1, q2, q3, qd1, qd2, qd3 = x
        q = (q1, q2, q3)
        if cache[0] == q:
            g = cache[1]
        else:
            g = geometry(q1, q2, q3)
            cache[0], cache[1] = q, g
        if len(g) == 1:
            return x
        penetration, jz2, shank_x, jx2, jx3, y1, y2, y3, mobility = g
        fe = k_belt * penetration + c_belt * (qd1 + jz2 * qd2 + shank_x * qd3)
        if fe <= 0.0 or mobility <= 0.0:
            return x
        slip = jx2 * qd2 + jx3 * qd3 + belt_speed
        decay = mu * fe * mobility * duration / v_reg
        impulse = (_exact_slip(slip, decay, v_reg) - slip) / mobility
        return (q1, q2, q3, qd1 + y1 * impulse, qd2 + y2 * impulse, qd3 + y3 * impulse)

    return friction_flow


def _rk4_step(k: PlantConstants, x, f1, tau2, h):
    """One classical RK4 step of the dynamics without belt friction (unrolled)."""
    acc = k.accelerations
    q1, q2, q3, v1, v2, v3 = x
    hh = 0.5 * h
    a1, a2, a3 = acc(q1, q2, q3, v1, v2, v3, f1, tau2, False)
    b1, b2, b3 = v1 + hh * a1, v2 + hh * a2, v3 + hh * a3
    e1, e2, e3 = acc(q1 + hh * v1, q2 + hh * v2, q3 + hh * v3, b1, b2, b3, f1, tau2, False)
    c1, c2, c3 = v1 + hh * e1, v2 + hh * e2, v3 + hh * e3
    g1, g2, g3 = acc(q1 + hh * b1, q2 + hh * b2, q3 + hh * b3, c1, c2, c3, f1, tau2, False)
    d1, d2, d3 = v1 + h * g1, v2 + h * g2, v3 + h * g3
    k1, k2, k3 = acc(q1 + h * c1, q2 + h * c2, q3 + h * c3, d1, d2, d3, f1, tau2, False)
    sixth = h / 6.0
    return (q1 + sixth * (v1 + 2.0 * (b1 + c1) + d1),
            q2 + sixth * (v2 + 2.0 * (b2 + c2) + d2),
            q3 + sixth * (v3 + 2.0 * (b3 + c3) + d3),
            v1 + sixth * (a1 + 2.0 * (e1 + g1) + k1),
            v2 + sixth * (a2 + 2.0 * (e2 + g2) + k2),
            v3 + sixth * (a3 + 2.0 * (e3 + g3) + k3))


_CONSTANTS_CACHE: dict[PlantParameters, PlantConstants] = {}


def _constants(p: PlantParameters) -> PlantConstants:
    constants = _CONSTANTS_CACHE.get(p)
    if constants is None:
        constants = _CONSTANTS_CACHE[p] = PlantConstants(p)
    return constants


def plant_rhs(t: float, x, u, p: PlantParameters) -> np.ndarray:
    """State derivative of the plant (python-control ``updfcn`` signature).

    Parameters
    ----------
    t : float
        Time, s (unused: the plant is time-invariant).
    x : array_like, shape (6,)
        State [q1, q2, q3, q1_dot, q2_dot, q3_dot] (m, rad, rad, m/s, rad/s, rad/s).
    u : array_like, shape (2,)
        [F1 (N, along +q1), tau2 (N*m, along +q2)].
    p : PlantParameters

    Returns
    -------
    numpy.ndarray, shape (6,)
        [q_dot, q_ddot], all terms of the model included.
    """
    state = tuple(float(v) for v in x)
    accelerations = _accelerations(_constants(p), state, float(u[0]), float(u[1]), True)
    return np.array(state[3:] + accelerations)


def plant_outputs(x, p: PlantParameters) -> PlantOutputs:
    """Ground reaction, foot height, contact flag and mechanical energy at state ``x``.

    Parameters
    ----------
    x : array_like, shape (6,)
        Plant state (SI).
    p : PlantParameters

    Returns
    -------
    PlantOutputs
        Fe, Fx in N, z_foot in m, in_contact, energy in J (gravity potential zero
        with all centres of mass at the level of the slide's zero, z = 0).
    """
    return _outputs(_constants(p), tuple(float(v) for v in x))


def _outputs(k: PlantConstants, state) -> PlantOutputs:
    q1, q2, q3, qd1, qd2, qd3 = state
    fe, penetration, jx2, jx3 = _normal_force(k, state)
    slip = jx2 * qd2 + jx3 * qd3 + k.belt_speed
    fx = -k.mu * fe * math.tanh(slip / k.v_belt_reg) if fe > 0.0 else 0.0
    return PlantOutputs(Fe=fe, Fx=fx, z_foot=penetration + k.belt_z, in_contact=fe > 0.0,
                        energy=_energy(k, state, penetration))


def _energy(k: PlantConstants, x, penetration: float) -> float:
    q1, q2, q3, qd1, qd2, qd3 = x
    c3, cp = math.cos(q3), math.cos(q2 + q3)
    m12 = k.a * math.cos(q2) + k.b_m3c3 * cp
    kinetic = 0.5 * (k.m11 * qd1 * qd1 + (k.th3 + 2.0 * k.th4 * c3) * qd2 * qd2 + k.th5 * qd3 * qd3) \
        + m12 * qd1 * qd2 + k.b_m3c3 * cp * qd1 * qd3 + (k.th5 + k.th4 * c3) * qd2 * qd3
    gravity = -(k.weight * q1 + k.g_a * math.sin(q2) + k.g_b * math.sin(q2 + q3))
    stop = 0.5 * k.k_stop * q3 * q3 if q3 < 0.0 else 0.0
    belt = 0.5 * k.k_belt * penetration * penetration if penetration > 0.0 else 0.0
    return kinetic + gravity + stop + belt


def initial_state(p: PlantParameters) -> tuple[float, ...]:
    """The state (q1_start, ..., q3_dot_start) of ``p``."""
    return (p.q1_start, p.q2_start, p.q3_start, p.q1_dot_start, p.q2_dot_start, p.q3_dot_start)


class PlantIntegrator:
    """Fixed-substep integrator of the plant over one communication step.

    Strang splitting: exact belt-friction flow for h_i / 2, RK4 of the rest for
    h_i, exact belt-friction flow for h_i / 2 (see the module docstring).

    Parameters
    ----------
    p : PlantParameters
        Validated at construction (``ValueError`` naming a bad parameter).
    substep : float
        Largest internal step h_i, s. A communication step h is split into
        n = ceil(h / substep) equal substeps, with n = h / substep when that ratio
        is an integer within floating-point tolerance (``math.isclose``).

    Raises
    ------
    ValueError
        If ``substep`` is not positive and finite.
    """

    def __init__(self, p: PlantParameters, substep: float = DEFAULT_SUBSTEP):
        if not (math.isfinite(substep) and substep > 0.0):
            raise ValueError(f"parameter substep must be > 0 and finite; got {substep!r}")
        self.constants = PlantConstants(p)
        self.parameters = p
        self.substep = substep

    def substeps(self, h: float) -> int:
        """Number of equal internal steps for a communication step ``h``."""
        ratio = h / self.substep
        nearest = round(ratio)
        if nearest >= 1 and math.isclose(ratio, nearest, rel_tol=1e-9):
            return int(nearest)
        return max(1, math.ceil(ratio))

    def step(self, x, u, h: float) -> tuple[float, ...]:
        """Advance the state by ``h`` seconds with the input held constant.

        Parameters
        ----------
        x : sequence of 6 float
            State at the start of the step (SI).
        u : sequence of 2 float
            [F1 (N), tau2 (N*m)], held over the step.
        h : float
            Communication step, s, > 0.

        Returns
        -------
        tuple of 6 float
            State at the end of the step.
        """
        k = self.constants
        f1, tau2 = float(u[0]), float(u[1])
        n = self.substeps(h)
        hi = h / n
        half = 0.5 * hi
        state = tuple(float(v) for v in x)
        flow = k.friction_flow
        for _ in range(n):
            state = flow(state, half)
            state = _rk4_step(k, state, f1, tau2, hi)
            state = flow(state, half)
        return state

    def outputs(self, x) -> PlantOutputs:
        """:func:`plant_outputs` of state ``x`` with this integrator's parameters."""
        return _outputs(self.constants, tuple(float(v) for v in x))

    def simulate(self, x0, u, duration: float, h: float) -> np.ndarray:
        """States at 0, h, 2h, ..., duration with a constant input ``u``.

        Returns
        -------
        numpy.ndarray, shape (n + 1, 6)
            n = round(duration / h) communication steps.
        """
        steps = int(round(duration / h))
        states = [tuple(float(v) for v in x0)]
        for _ in range(steps):
            states.append(self.step(states[-1], u, h))
        return np.array(states)
