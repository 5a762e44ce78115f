"""The paper's analytic model of the EDDM arm: M, C, g, F, the Euler model (3), Jacobians (20), sensitivities.

The one place where the two-link dynamics (33)-(36) are written: the readable functions
(``mass_matrix``, ``bias``, ...), and the scalar kernels of the same equations behind the
:class:`models.robot.RobotModel` interface (:class:`EddmAnalytic`, :class:`EddmModel`). This
module is the controllers' model and never imports MuJoCo. The hot paths (one Euler step,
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

from models.eddm.params import NOMINAL, LumpedParams
from models.errors import ConfigError
from models.robot import EulerModel, RobotModel, augment_delay, coulomb

__all__ = [
    "EddmAnalytic",
    "EddmModel",
    "augment_delay",
    "bias",
    "coriolis_matrix",
    "coulomb_friction",
    "forward_dynamics",
    "friction",
    "gravity",
    "mass_matrix",
]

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
    return np.array(
        [coulomb(float(qd[0]), params.fc1_pos, params.fc1_neg), coulomb(float(qd[1]), params.fc2, params.fc2)]
    )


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


class EddmAnalytic(RobotModel):
    """The paper's EDDM model (33)-(36) as a :class:`models.robot.RobotModel` (n = 2).

    Parameters
    ----------
    params : lumped parameters (the controller's belief, normally NOMINAL).
    """

    def __init__(self, params: LumpedParams = NOMINAL) -> None:
        if not isinstance(params, LumpedParams):
            raise ConfigError(f"params: must be a LumpedParams, got {type(params).__name__}")
        self.params = params
        self.name = "eddm"
        self.n = 2
        self.joint_names = ("shoulder", "elbow")
        self.u_max = np.array(params.u_max, dtype=float)
        self.q_min = np.full(2, -math.inf)
        self.q_max = np.full(2, math.inf)
        self.fv = np.array([params.fv1, params.fv2])
        self.fc_pos = np.array([params.fc1_pos, params.fc2])
        self.fc_neg = np.array([params.fc1_neg, params.fc2])

    def __repr__(self) -> str:
        return f"EddmAnalytic({self.params.name})"

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) of (33) [N m s^2], (2, 2)."""
        return mass_matrix(self.params, q)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` of (34), (36) [N m], (2,)."""
        return bias(self.params, q, qd)

    def ctc_terms(self, q1: float, q2: float, w1: float, w2: float) -> tuple[float, float, float, float, float]:
        """Scalar ``(M11, M12, M22, n1, n2)`` with ``n = C(q, qd) qd + Fv qd + g(q)`` (no Coulomb)."""
        p = self.params
        s12 = _sin(q1 + q2)
        c2 = _cos(q2)
        h = p.p3 * _sin(q2)
        n1 = -h * (2.0 * w1 + w2) * w2 + p.fv1 * w1 + p.p4 * _sin(q1) + p.p5 * s12
        n2 = h * w1 * w1 + p.fv2 * w2 + p.p5 * s12
        return p.p1 + 2.0 * p.p3 * c2, p.p2 + p.p3 * c2, p.p2, n1, n2

    def accel_derivatives(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(a, da/dq, da/dqd, M^-1)`` of the viscous-only model, analytic (see
        :meth:`EddmModel.jacobians`)."""
        A, B = EddmModel(self, 1.0).jacobians([q[0], q[1], qd[0], qd[1]], u)
        a = np.linalg.solve(self.mass_matrix(q), np.asarray(u, dtype=float) - self.bias(q, qd) - self.fv * qd)
        return a, A[2:, :2].copy(), A[2:, 2:] - np.eye(2), B[2:].copy()

    def simulate_euler(
        self, x: Sequence[float], u: Sequence[float], n_substeps: int, Tp: float
    ) -> tuple[float, ...]:
        """The paper's plant: ``n_substeps`` Euler steps of (1)-(3) at ``Tp`` with full friction (35),
        scalar."""
        p = self.params
        p1, p2, p3, p4, p5 = p.p1, p.p2, p.p3, p.p4, p.p5
        fv1, fv2, fc1p, fc1n, fc2 = p.fv1, p.fv2, p.fc1_pos, p.fc1_neg, p.fc2
        u1, u2 = float(u[0]), float(u[1])
        T = float(Tp)
        sin, cos = _sin, _cos
        q1, q2, w1, w2 = (float(a) for a in x)
        for _ in range(n_substeps):
            s2 = sin(q2)
            c2 = cos(q2)
            g2 = p5 * sin(q1 + q2)
            h = p3 * s2
            m11 = p1 + 2.0 * p3 * c2
            m12 = p2 + p3 * c2
            f1 = coulomb(w1, fc1p, fc1n)
            f2 = coulomb(w2, fc2, fc2)
            # r = u - C qd - F(qd) - g
            r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - f1 - p4 * sin(q1) - g2
            r2 = u2 - h * w1 * w1 - fv2 * w2 - f2 - g2
            inv_det = T / (m11 * p2 - m12 * m12)
            q1, q2, w1, w2 = (
                q1 + T * w1,
                q2 + T * w2,
                w1 + (p2 * r1 - m12 * r2) * inv_det,
                w2 + (m11 * r2 - m12 * r1) * inv_det,
            )
        return (q1, q2, w1, w2)

    def discrete(self, Tc: float) -> EddmModel:
        """The Euler model (3) of period ``Tc`` with the scalar kernels."""
        return EddmModel(self, Tc)


class EddmModel(EulerModel):
    """The discrete Euler model (3) of the EDDM arm at period ``Tc``, viscous friction only: the MPC's model.

    Scalar kernels of :class:`models.robot.EulerModel`'s generic methods (for n = 2 several
    times faster than NumPy on 2-vectors), equal to them up to rounding.

    Parameters
    ----------
    params : lumped parameters (the controller's belief, normally NOMINAL), or an EddmAnalytic.
    Tc : sampling period of the model [s].
    """

    def __init__(self, params: LumpedParams | EddmAnalytic, Tc: float) -> None:
        robot = params if isinstance(params, EddmAnalytic) else EddmAnalytic(params)
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        super().__init__(robot, Tc)
        self.params = robot.params

    def step_tuple(self, x: tuple[float, ...], u: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`f` on tuples of floats."""
        return self.step(x[0], x[1], x[2], x[3], u[0], u[1])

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

    def predict(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], n_var: int
    ) -> np.ndarray:
        """Scalar kernel of :meth:`models.robot.EulerModel.predict` (2N,)."""
        N = len(us)
        v0, v1, v2, v3 = v
        q1, q2, w1, w2 = x
        head: list[float] = []
        step = self.step
        for p in range(n_var):
            ua = us[p]
            q1, q2, w1, w2 = step(q1, q2, w1, w2, ua[0], ua[1])
            q1, q2, w1, w2 = q1 + v0, q2 + v1, w1 + v2, w2 + v3
            head += (q1, q2)
        if n_var == N:
            return np.array(head)
        tail = self.free_trajectory((q1, q2, w1, w2), us[-1], v, N - n_var).ravel()
        return np.concatenate([head, tail]) if head else tail

    def rollout_sens(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], d: int, Nu: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scalar kernel of :meth:`models.robot.EulerModel.rollout_sens`: ``Y`` (2N,), ``J`` (2N, 2Nu).

        One fused pass: the Euler step reuses the Jacobian's M^-1 and accelerations, and nothing
        is allocated per sample (about 6 us per sample for Nu = 2).
        """
        N = len(us)
        v1, v2, v3, v4 = (float(a) for a in v)
        pr = self.params
        T = self.Tc
        p1, p2, p3, p4, p5, fv1, fv2 = pr.p1, pr.p2, pr.p3, pr.p4, pr.p5, pr.fv1, pr.fv2
        sin, cos = _sin, _cos
        nc = 2 * Nu
        S = [0.0] * (4 * nc)  # column c of dx/dz is S[4c : 4c + 4]
        Y = [0.0] * (2 * N)
        J = [0.0] * (2 * N * nc)  # row-major (2N, nc)
        q1, q2, w1, w2 = (float(a) for a in x)
        cols = range(nc)
        for p in range(N):
            u1, u2 = us[p]
            s2, c2 = sin(q2), cos(q2)
            s12 = sin(q1 + q2)
            m11 = p1 + 2.0 * p3 * c2
            m12 = p2 + p3 * c2
            det = m11 * p2 - m12 * m12
            i11, i12, i22 = p2 / det, -m12 / det, m11 / det  # M^-1
            hs = p3 * s2
            r1 = u1 + hs * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * sin(q1) - p5 * s12
            r2 = u2 - hs * w1 * w1 - fv2 * w2 - p5 * s12
            a1 = i11 * r1 + i12 * r2  # accelerations [rad/s^2]
            a2 = i12 * r1 + i22 * r2
            if p >= d:
                hc = p3 * c2
                pc12 = p5 * cos(q1 + q2)
                # Columns of dn/dx, n = C qd + Fv qd + g, with dM/dq2 a folded into the q2 column.
                g10, g20 = p4 * cos(q1) + pc12, pc12
                g11 = -hc * (2.0 * w1 + w2) * w2 + pc12 - 2.0 * hs * a1 - hs * a2
                g21 = hc * w1 * w1 + pc12 - hs * a1
                g12, g22 = -2.0 * hs * w2 + fv1, 2.0 * hs * w1
                g13, g23 = -2.0 * hs * (w1 + w2), fv2
                ti11, ti12, ti22 = T * i11, T * i12, T * i22
                A20 = -(ti11 * g10 + ti12 * g20)
                A21 = -(ti11 * g11 + ti12 * g21)
                A22 = 1.0 - (ti11 * g12 + ti12 * g22)
                A23 = -(ti11 * g13 + ti12 * g23)
                A30 = -(ti12 * g10 + ti22 * g20)
                A31 = -(ti12 * g11 + ti22 * g21)
                A32 = -(ti12 * g12 + ti22 * g22)
                A33 = 1.0 - (ti12 * g13 + ti22 * g23)
                n_act = 2 * min(p - d, Nu - 1) + 2  # columns of the moves already made
                row = 2 * p * nc
                for c in cols:
                    o = 4 * c
                    x0, x1, x2, x3 = S[o], S[o + 1], S[o + 2], S[o + 3]
                    y0 = x0 + T * x2
                    y1 = x1 + T * x3
                    y2 = A20 * x0 + A21 * x1 + A22 * x2 + A23 * x3
                    y3 = A30 * x0 + A31 * x1 + A32 * x2 + A33 * x3
                    if c < n_act:  # + B_p E_p: B = [0; T M^-1]
                        if c & 1:
                            y2 += ti12
                            y3 += ti22
                        else:
                            y2 += ti11
                            y3 += ti12
                    S[o], S[o + 1], S[o + 2], S[o + 3] = y0, y1, y2, y3
                    J[row + c] = y0
                    J[row + nc + c] = y1
            q1, q2, w1, w2 = q1 + T * w1 + v1, q2 + T * w2 + v2, w1 + T * a1 + v3, w2 + T * a2 + v4
            Y[2 * p] = q1
            Y[2 * p + 1] = q2
        return np.array(Y), np.array(J).reshape(2 * N, nc)


_REFERENCE_METHODS = {
    name: EddmModel.__dict__[name]
    for name in (
        "step", "step_tuple", "f", "free_trajectory", "rollout", "jacobians", "predict", "rollout_sens"
    )
}
_REFERENCE_ANALYTIC = {
    name: EddmAnalytic.__dict__[name] for name in ("ctc_terms", "simulate_euler", "discrete")
}


def reference_unmodified() -> bool:
    """Whether the scalar methods above are still the ones defined here (not replaced at run time).

    The compiled kernels of :mod:`models.fast.eddm` are checked equal to these methods; when one
    of them has been swapped (a fault-injection test, a user's patch), ``kernel = 'auto'`` keeps
    the Python path so that the swapped method is the one that runs.
    """
    return all(EddmModel.__dict__.get(k) is v for k, v in _REFERENCE_METHODS.items()) and all(
        EddmAnalytic.__dict__.get(k) is v for k, v in _REFERENCE_ANALYTIC.items()
    )
