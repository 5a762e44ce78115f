"""The paper's analytic model of the EDDM arm: M, C, g, F, the Euler model (3), Jacobians (20), delay (32).

This module is the controllers' model and never imports MuJoCo. The hot paths (one Euler step,
the free trajectory, the Jacobians) are written in scalar arithmetic on Python floats: for
n = 2 that is several times faster than NumPy calls on 2-vectors.

Conventions: state ``x = [q1, q2, qd1, qd2]`` ([rad], [rad/s]); torque ``u = [u1, u2]`` [N m].
Eq. (34) is used with the physically consistent sign ``C21 = +p3 sin(q2) qd1``
(ASSUMPTIONS.md §5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from models.errors import ConfigError
from models.params import LumpedParams

_sin = math.sin
_cos = math.cos


def mass_matrix(params: LumpedParams, q: Sequence[float]) -> np.ndarray:
    """Inertia matrix M(q) of (33) [N m s^2], (2, 2)."""
    c2 = _cos(q[1])
    m12 = params.p2 + params.p3 * c2
    return np.array([[params.p1 + 2.0 * params.p3 * c2, m12], [m12, params.p2]])


def coriolis_matrix(params: LumpedParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """Coriolis/centripetal matrix C(q, qd) of (34) with C21 = +p3 sin(q2) qd1 [N m s], (2, 2)."""
    h = params.p3 * _sin(q[1])
    return np.array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], 0.0]])


def gravity(params: LumpedParams, q: Sequence[float]) -> np.ndarray:
    """Gravity vector g(q) of (36) [N m], (2,)."""
    s12 = _sin(q[0] + q[1])
    return np.array([params.p4 * _sin(q[0]) + params.p5 * s12, params.p5 * s12])


def coulomb_friction(params: LumpedParams, qd: Sequence[float]) -> np.ndarray:
    """Coulomb part of (35), ``Fc sgn(qd)`` with joint 1's asymmetry [N m], (2,)."""
    f1 = params.fc1_pos if qd[0] > 0.0 else (-params.fc1_neg if qd[0] < 0.0 else 0.0)
    f2 = math.copysign(params.fc2, qd[1]) if qd[1] != 0.0 else 0.0
    return np.array([f1, f2])


def friction(params: LumpedParams, qd: Sequence[float], coulomb: bool = True) -> np.ndarray:
    """Friction F(qd) of (35): viscous, plus Coulomb when ``coulomb`` [N m], (2,)."""
    viscous = np.array([params.fv1 * qd[0], params.fv2 * qd[1]])
    return viscous + coulomb_friction(params, qd) if coulomb else viscous


def bias(params: LumpedParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """``C(q, qd) qd + g(q)`` [N m], (2,) (MuJoCo's ``qfrc_bias``)."""
    return coriolis_matrix(params, q, qd) @ np.asarray(qd, dtype=float) + gravity(params, q)


def forward_dynamics(
    params: LumpedParams,
    q: Sequence[float],
    qd: Sequence[float],
    u: Sequence[float],
    coulomb: bool = False,
) -> np.ndarray:
    """Joint accelerations ``qdd = M^-1 (u - C qd - F(qd) - g)`` [rad/s^2], (2,)."""
    rhs = np.asarray(u, dtype=float) - bias(params, q, qd) - friction(params, qd, coulomb)
    return np.linalg.solve(mass_matrix(params, q), rhs)


class EddmModel:
    """The discrete Euler model (3) at period ``Tc`` with viscous friction only: the MPC's model.

    Parameters
    ----------
    params : lumped parameters (the controller's belief, normally NOMINAL).
    Tc : sampling period of the model [s].
    """

    def __init__(self, params: LumpedParams, Tc: float) -> None:
        if not (math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        self.params = params
        self.Tc = float(Tc)

    # -- one step ---------------------------------------------------------------------------
    def f(self, x: Sequence[float], u: Sequence[float]) -> np.ndarray:
        """``x(k+1) = f(x(k), u(k))`` of (3)/(5), (4,)."""
        return np.array(self.step(x[0], x[1], x[2], x[3], u[0], u[1]))

    def step(
        self, q1: float, q2: float, w1: float, w2: float, u1: float, u2: float
    ) -> tuple[float, float, float, float]:
        """Scalar form of (3): returns ``(q1, q2, qd1, qd2)`` one period later."""
        p = self.params
        T = self.Tc
        s2 = _sin(q2)
        c2 = _cos(q2)
        s12 = _sin(q1 + q2)
        h = p.p3 * s2
        m11 = p.p1 + 2.0 * p.p3 * c2
        m12 = p.p2 + p.p3 * c2
        m22 = p.p2
        r1 = u1 + h * (2.0 * w1 + w2) * w2 - p.fv1 * w1 - p.p4 * _sin(q1) - p.p5 * s12
        r2 = u2 - h * w1 * w1 - p.fv2 * w2 - p.p5 * s12
        inv_det = T / (m11 * m22 - m12 * m12)
        return (
            q1 + T * w1,
            q2 + T * w2,
            w1 + (m22 * r1 - m12 * r2) * inv_det,
            w2 + (m11 * r2 - m12 * r1) * inv_det,
        )

    # -- trajectories -----------------------------------------------------------------------
    def free_trajectory(
        self,
        x: Sequence[float],
        u: Sequence[float],
        v: Sequence[float],
        N: int,
    ) -> np.ndarray:
        """Output trajectory (13)-(14) for a constant input ``u`` and state disturbance ``v``.

        Returns ``Y0`` with rows ``y0(k+p|k) = q``, p = 1..N, shape (N, 2).
        """
        p = self.params
        T = self.Tc
        p1, p2, p3, p4, p5, fv1, fv2 = p.p1, p.p2, p.p3, p.p4, p.p5, p.fv1, p.fv2
        q1, q2, w1, w2 = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        u1, u2 = float(u[0]), float(u[1])
        v1, v2, v3, v4 = float(v[0]), float(v[1]), float(v[2]), float(v[3])
        out = [0.0] * (2 * N)
        sin, cos = _sin, _cos
        for i in range(N):
            s2 = sin(q2)
            c2 = cos(q2)
            s12p5 = p5 * sin(q1 + q2)
            h = p3 * s2
            m11 = p1 + 2.0 * p3 * c2
            m12 = p2 + p3 * c2
            r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * sin(q1) - s12p5
            r2 = u2 - h * w1 * w1 - fv2 * w2 - s12p5
            inv_det = T / (m11 * p2 - m12 * m12)
            q1, q2, w1, w2 = (
                q1 + T * w1 + v1,
                q2 + T * w2 + v2,
                w1 + (p2 * r1 - m12 * r2) * inv_det + v3,
                w2 + (m11 * r2 - m12 * r1) * inv_det + v4,
            )
            out[2 * i] = q1
            out[2 * i + 1] = q2
        return np.array(out).reshape(N, 2)

    def rollout(
        self,
        x: Sequence[float],
        U: np.ndarray,
        v: Sequence[float] | None = None,
    ) -> np.ndarray:
        """States ``x(k+p|k)``, p = 1..len(U), for inputs ``U`` (len, 2) per (11), shape (len, 4)."""
        vv = (0.0, 0.0, 0.0, 0.0) if v is None else tuple(float(a) for a in v)
        q1, q2, w1, w2 = (float(a) for a in x)
        out = np.empty((len(U), 4))
        for i, (u1, u2) in enumerate(np.asarray(U, dtype=float)):
            q1, q2, w1, w2 = self.step(q1, q2, w1, w2, u1, u2)
            q1 += vv[0]
            q2 += vv[1]
            w1 += vv[2]
            w2 += vv[3]
            out[i] = (q1, q2, w1, w2)
        return out

    # -- linearisation ----------------------------------------------------------------------
    def jacobians(self, x: Sequence[float], u: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians ``A = df/dx`` (4, 4) and ``B = df/du`` (4, 2) of (3), see (19)-(20).

        ``B = [0; Tc M(q)^-1]``. Eq. (20) as printed shows the upper block of A as [0 I]; the
        Jacobian of (3) is ``A = I + Tc [[0, I], [dh/dq, dh/dqd]]`` with
        ``h = M^-1 (u - C qd - Fv qd - g)``, which is what is returned.
        """
        p = self.params
        T = self.Tc
        q1, q2, w1, w2 = (float(a) for a in x)
        u1, u2 = float(u[0]), float(u[1])
        s1, s2, c2 = _sin(q1), _sin(q2), _cos(q2)
        s12, c12 = _sin(q1 + q2), _cos(q1 + q2)
        c1 = _cos(q1)
        m11 = p.p1 + 2.0 * p.p3 * c2
        m12 = p.p2 + p.p3 * c2
        m22 = p.p2
        det = m11 * m22 - m12 * m12
        i11, i12, i22 = m22 / det, -m12 / det, m11 / det  # M^-1 (symmetric)
        hs = p.p3 * s2
        hc = p.p3 * c2
        # n(q, qd) = C qd + Fv qd + g; h = M^-1 (u - n) are the accelerations.
        n1 = -hs * (2.0 * w1 + w2) * w2 + p.fv1 * w1 + p.p4 * s1 + p.p5 * s12
        n2 = hs * w1 * w1 + p.fv2 * w2 + p.p5 * s12
        a1 = i11 * (u1 - n1) + i12 * (u2 - n2)
        a2 = i12 * (u1 - n1) + i22 * (u2 - n2)
        # dn/dq1, dn/dq2, dn/dqd1, dn/dqd2 (each a 2-vector).
        dq1 = (p.p4 * c1 + p.p5 * c12, p.p5 * c12)
        dq2 = (-hc * (2.0 * w1 + w2) * w2 + p.p5 * c12, hc * w1 * w1 + p.p5 * c12)
        dw1 = (-2.0 * hs * w2 + p.fv1, 2.0 * hs * w1)
        dw2 = (-2.0 * hs * (w1 + w2), p.fv2)
        # dM/dq2 h = [[-2 hs, -hs], [-hs, 0]] @ a
        dm_a = (-2.0 * hs * a1 - hs * a2, -hs * a1)
        cols = (
            dq1,
            (dq2[0] + dm_a[0], dq2[1] + dm_a[1]),
            dw1,
            dw2,
        )
        A = np.eye(4)
        A[0, 2] = T
        A[1, 3] = T
        for j, (g1, g2) in enumerate(cols):
            A[2, j] -= T * (i11 * g1 + i12 * g2)
            A[3, j] -= T * (i12 * g1 + i22 * g2)
        B = np.zeros((4, 2))
        B[2, 0] = T * i11
        B[2, 1] = T * i12
        B[3, 0] = T * i12
        B[3, 1] = T * i22
        return A, B


def augment_delay(A: np.ndarray, B: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Delay-augmented linear model (32) for an input delay of ``d >= 0`` samples.

    The augmented state is ``[x; z_1; ...; z_d]`` where ``z_1`` is the torque acting now
    (computed d samples ago) and ``z_d = u(k-1)``; ``x(k+1) = f(x, z_1)``, ``z_i(k+1) =
    z_{i+1}(k)``, ``z_d(k+1) = u(k)``. Returns ``(A_aug, B_aug)`` of sizes (4 + 2d) square and
    (4 + 2d, 2); ``d = 0`` returns the inputs unchanged.
    """
    if d < 0:
        raise ConfigError(f"delay: must be an integer number of samples >= 0, got {d!r}")
    if d == 0:
        return A, B
    nx, nu = B.shape
    n = nx + nu * d
    A_aug = np.zeros((n, n))
    A_aug[:nx, :nx] = A
    A_aug[:nx, nx : nx + nu] = B
    for i in range(d - 1):
        r = nx + nu * i
        A_aug[r : r + nu, r + nu : r + 2 * nu] = np.eye(nu)
    B_aug = np.zeros((n, nu))
    B_aug[n - nu :, :] = np.eye(nu)
    return A_aug, B_aug
