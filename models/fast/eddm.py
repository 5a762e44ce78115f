"""Compiled kernels of the EDDM's model (33)-(36): Euler model (3), free trajectory, Jacobians, sensitivities.

Each kernel repeats, operation for operation, the scalar code of
:class:`models.eddm.analytic.EddmModel` / :meth:`models.eddm.analytic.EddmAnalytic.simulate_euler`,
so its results are bit-identical to the reference (same IEEE operations in the same order, the
same libm ``sin``/``cos``); ``tests/test_fast_eddm.py`` checks it. :class:`CompiledEddmModel` puts
them behind the :class:`models.robot.EulerModel` interface.

The model's constants travel as one float array ``P = [p1, p2, p3, p4, p5, fv1, fv2, fc1_pos,
fc1_neg, fc2]`` (:func:`params_array`); states are ``x = [q1, q2, qd1, qd2]`` ([rad], [rad/s]),
torques ``u = [u1, u2]`` [N m]; trajectories are flat, sample-major, as in :mod:`controllers.mpc`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from models.eddm.analytic import EddmAnalytic, EddmModel
from models.eddm.params import LumpedParams
from models.fast import njit

_sin = math.sin
_cos = math.cos


def params_array(params: LumpedParams) -> np.ndarray:
    """The kernels' constant vector ``P`` (10,) of a LumpedParams."""
    p = params
    return np.array([p.p1, p.p2, p.p3, p.p4, p.p5, p.fv1, p.fv2, p.fc1_pos, p.fc1_neg, p.fc2], dtype=float)


@njit
def step(P, T, q1, q2, w1, w2, u1, u2):  # noqa: ANN001, ANN201
    """(3) for one period ``T``: ``(q1, q2, qd1, qd2)`` one period later (EddmModel.step)."""
    p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    s2 = _sin(q2)
    c2 = _cos(q2)
    s12 = _sin(q1 + q2)
    h = p3 * s2
    m11 = p1 + 2.0 * p3 * c2
    m12 = p2 + p3 * c2
    m22 = p2
    r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * _sin(q1) - p5 * s12
    r2 = u2 - h * w1 * w1 - fv2 * w2 - p5 * s12
    inv_det = T / (m11 * m22 - m12 * m12)
    return (
        q1 + T * w1,
        q2 + T * w2,
        w1 + (m22 * r1 - m12 * r2) * inv_det,
        w2 + (m11 * r2 - m12 * r1) * inv_det,
    )


@njit
def step_tuple(P, T, x, u):  # noqa: ANN001, ANN201
    """:func:`step` on a state (4,) and a torque (2,) (arrays or tuples)."""
    return step(P, T, x[0], x[1], x[2], x[3], u[0], u[1])


@njit
def free_into(P, T, q1, q2, w1, w2, u1, u2, v, N, out, o):  # noqa: ANN001, ANN201
    """Free trajectory (13)-(14) of N samples into ``out[o : o + 2N]``; returns the last state.

    The input ``u`` is held and the disturbance ``v`` (4,) added after each step
    (EddmModel.free_trajectory).
    """
    p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    v1, v2, v3, v4 = v[0], v[1], v[2], v[3]
    for i in range(N):
        s2 = _sin(q2)
        c2 = _cos(q2)
        s12p5 = p5 * _sin(q1 + q2)
        h = p3 * s2
        m11 = p1 + 2.0 * p3 * c2
        m12 = p2 + p3 * c2
        r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * _sin(q1) - s12p5
        r2 = u2 - h * w1 * w1 - fv2 * w2 - s12p5
        inv_det = T / (m11 * p2 - m12 * m12)
        q1, q2, w1, w2 = (
            q1 + T * w1 + v1,
            q2 + T * w2 + v2,
            w1 + (p2 * r1 - m12 * r2) * inv_det + v3,
            w2 + (m11 * r2 - m12 * r1) * inv_det + v4,
        )
        out[o + 2 * i] = q1
        out[o + 2 * i + 1] = q2
    return q1, q2, w1, w2


@njit
def free_trajectory(P, T, x, u, v, N, out):  # noqa: ANN001, ANN201
    """EddmModel.free_trajectory into ``out`` (2N,)."""
    free_into(P, T, x[0], x[1], x[2], x[3], u[0], u[1], v, N, out, 0)


@njit
def rollout(P, T, x, U, v, out):  # noqa: ANN001, ANN201
    """EddmModel.rollout: states (len(U), 4) into ``out`` for inputs ``U`` (len, 2)."""
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    for i in range(U.shape[0]):
        q1, q2, w1, w2 = step(P, T, q1, q2, w1, w2, U[i, 0], U[i, 1])
        q1 += v[0]
        q2 += v[1]
        w1 += v[2]
        w2 += v[3]
        out[i, 0] = q1
        out[i, 1] = q2
        out[i, 2] = w1
        out[i, 3] = w2


@njit
def jacobians_into(P, T, q1, q2, w1, w2, u1, u2, A, B):  # noqa: ANN001, ANN201
    """EddmModel.jacobians: ``A`` (4, 4) and ``B`` (4, 2) written in place (top-left block of larger arrays
    allowed)."""
    p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    s1, s2, c2 = _sin(q1), _sin(q2), _cos(q2)
    s12, c12 = _sin(q1 + q2), _cos(q1 + q2)
    c1 = _cos(q1)
    m11 = p1 + 2.0 * p3 * c2
    m12 = p2 + p3 * c2
    m22 = p2
    det = m11 * m22 - m12 * m12
    i11, i12, i22 = m22 / det, -m12 / det, m11 / det
    hs = p3 * s2
    hc = p3 * c2
    n1 = -hs * (2.0 * w1 + w2) * w2 + fv1 * w1 + p4 * s1 + p5 * s12
    n2 = hs * w1 * w1 + fv2 * w2 + p5 * s12
    a1 = i11 * (u1 - n1) + i12 * (u2 - n2)
    a2 = i12 * (u1 - n1) + i22 * (u2 - n2)
    g10, g20 = p4 * c1 + p5 * c12, p5 * c12
    dq20, dq21 = -hc * (2.0 * w1 + w2) * w2 + p5 * c12, hc * w1 * w1 + p5 * c12
    dma0, dma1 = -2.0 * hs * a1 - hs * a2, -hs * a1
    g11, g21 = dq20 + dma0, dq21 + dma1
    g12, g22 = -2.0 * hs * w2 + fv1, 2.0 * hs * w1
    g13, g23 = -2.0 * hs * (w1 + w2), fv2
    for r in range(4):
        for c in range(4):
            A[r, c] = 1.0 if r == c else 0.0
    A[0, 2] = T
    A[1, 3] = T
    A[2, 0] -= T * (i11 * g10 + i12 * g20)
    A[3, 0] -= T * (i12 * g10 + i22 * g20)
    A[2, 1] -= T * (i11 * g11 + i12 * g21)
    A[3, 1] -= T * (i12 * g11 + i22 * g21)
    A[2, 2] -= T * (i11 * g12 + i12 * g22)
    A[3, 2] -= T * (i12 * g12 + i22 * g22)
    A[2, 3] -= T * (i11 * g13 + i12 * g23)
    A[3, 3] -= T * (i12 * g13 + i22 * g23)
    for r in range(2):
        B[r, 0] = 0.0
        B[r, 1] = 0.0
    B[2, 0] = T * i11
    B[2, 1] = T * i12
    B[3, 0] = T * i12
    B[3, 1] = T * i22


@njit
def jacobians(P, T, x, u, A, B):  # noqa: ANN001, ANN201
    """:func:`jacobians_into` on a state (4,) and a torque (2,)."""
    jacobians_into(P, T, x[0], x[1], x[2], x[3], u[0], u[1], A, B)


@njit
def sens_into(P, T, x, us, v, d, Nu, Y, J, S):  # noqa: ANN001, ANN201
    """EddmModel.rollout_sens: ``Y`` (2N,) and ``J`` (2N, 2 Nu) in place; ``S`` a (4 * 2 Nu,) scratch."""
    N = us.shape[0]
    p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    v1, v2, v3, v4 = v[0], v[1], v[2], v[3]
    nc = 2 * Nu
    for i in range(4 * nc):
        S[i] = 0.0
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    for p in range(N):
        u1 = us[p, 0]
        u2 = us[p, 1]
        s2, c2 = _sin(q2), _cos(q2)
        s12 = _sin(q1 + q2)
        m11 = p1 + 2.0 * p3 * c2
        m12 = p2 + p3 * c2
        det = m11 * p2 - m12 * m12
        i11, i12, i22 = p2 / det, -m12 / det, m11 / det
        hs = p3 * s2
        r1 = u1 + hs * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * _sin(q1) - p5 * s12
        r2 = u2 - hs * w1 * w1 - fv2 * w2 - p5 * s12
        a1 = i11 * r1 + i12 * r2
        a2 = i12 * r1 + i22 * r2
        if p >= d:
            hc = p3 * c2
            pc12 = p5 * _cos(q1 + q2)
            g10, g20 = p4 * _cos(q1) + pc12, pc12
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
            n_act = 2 * min(p - d, Nu - 1) + 2
            for c in range(nc):
                o = 4 * c
                x0, x1, x2, x3 = S[o], S[o + 1], S[o + 2], S[o + 3]
                y0 = x0 + T * x2
                y1 = x1 + T * x3
                y2 = A20 * x0 + A21 * x1 + A22 * x2 + A23 * x3
                y3 = A30 * x0 + A31 * x1 + A32 * x2 + A33 * x3
                if c < n_act:
                    if c & 1:
                        y2 += ti12
                        y3 += ti22
                    else:
                        y2 += ti11
                        y3 += ti12
                S[o] = y0
                S[o + 1] = y1
                S[o + 2] = y2
                S[o + 3] = y3
                J[2 * p, c] = y0
                J[2 * p + 1, c] = y1
        else:
            for c in range(nc):
                J[2 * p, c] = 0.0
                J[2 * p + 1, c] = 0.0
        q1, q2, w1, w2 = q1 + T * w1 + v1, q2 + T * w2 + v2, w1 + T * a1 + v3, w2 + T * a2 + v4
        Y[2 * p] = q1
        Y[2 * p + 1] = q2


@njit
def rollout_sens(P, T, x, us, v, d, Nu, Y, J, S):  # noqa: ANN001, ANN201
    """:func:`sens_into` (a kernel entry point)."""
    sens_into(P, T, x, us, v, d, Nu, Y, J, S)


@njit
def predict_into(P, T, x, us, v, n_var, out):  # noqa: ANN001, ANN201
    """EddmModel.predict into ``out`` (2N,): ``n_var`` varying inputs, then the last one held."""
    N = us.shape[0]
    v0, v1, v2, v3 = v[0], v[1], v[2], v[3]
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    for p in range(n_var):
        q1, q2, w1, w2 = step(P, T, q1, q2, w1, w2, us[p, 0], us[p, 1])
        q1, q2, w1, w2 = q1 + v0, q2 + v1, w1 + v2, w2 + v3
        out[2 * p] = q1
        out[2 * p + 1] = q2
    if n_var < N:
        free_into(P, T, q1, q2, w1, w2, us[N - 1, 0], us[N - 1, 1], v, N - n_var, out, 2 * n_var)


@njit
def predict(P, T, x, us, v, n_var, out):  # noqa: ANN001, ANN201
    """:func:`predict_into` (a kernel entry point)."""
    predict_into(P, T, x, us, v, n_var, out)


@njit
def simulate_euler(P, T, x, u1, u2, n_substeps):  # noqa: ANN001, ANN201
    """EddmAnalytic.simulate_euler: ``n_substeps`` Euler steps at ``T`` with full friction (35)."""
    p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    fc1p, fc1n, fc2 = P[7], P[8], P[9]
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    for _ in range(n_substeps):
        s2 = _sin(q2)
        c2 = _cos(q2)
        g2 = p5 * _sin(q1 + q2)
        h = p3 * s2
        m11 = p1 + 2.0 * p3 * c2
        m12 = p2 + p3 * c2
        f1 = fc1p if w1 > 0.0 else (-fc1n if w1 < 0.0 else 0.0)
        f2 = fc2 if w2 > 0.0 else (-fc2 if w2 < 0.0 else 0.0)
        r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - f1 - p4 * _sin(q1) - g2
        r2 = u2 - h * w1 * w1 - fv2 * w2 - f2 - g2
        inv_det = T / (m11 * p2 - m12 * m12)
        q1, q2, w1, w2 = (
            q1 + T * w1,
            q2 + T * w2,
            w1 + (p2 * r1 - m12 * r2) * inv_det,
            w2 + (m11 * r2 - m12 * r1) * inv_det,
        )
    return q1, q2, w1, w2


def _f64(a: Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    """``a`` as a contiguous float64 array of n values (no copy when it already is one)."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous and a.ndim == 1:
        return a
    return np.ascontiguousarray(a, dtype=np.float64).reshape(n)


def _rows(us: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    if type(us) is np.ndarray and us.dtype == np.float64 and us.flags.c_contiguous and us.ndim == 2:
        return us
    return np.ascontiguousarray(us, dtype=np.float64).reshape(-1, 2)


class CompiledEddmModel(EddmModel):
    """:class:`models.eddm.analytic.EddmModel` with every method a compiled kernel (same numbers, bit for
    bit).

    Parameters
    ----------
    params : lumped parameters or an EddmAnalytic (the controller's belief).
    Tc : sampling period of the model [s].
    """

    compiled = True
    """Every method is a compiled kernel."""
    fused = True
    """The MPC controllers may run one fused kernel per sample on this model (models.fast.mpc.mpc_step)."""
    kernel_modules = ("eddm",)
    """The kernel modules it runs (for :func:`models.fast.warm_up`)."""

    def __init__(self, params: LumpedParams | EddmAnalytic, Tc: float) -> None:
        super().__init__(params, Tc)
        self.P = params_array(self.params)
        """The kernels' constants (10,) (see :func:`params_array`)."""
        self._S = np.zeros(4 * 2 * 64)

    def step(self, q1: float, q2: float, w1: float, w2: float, u1: float, u2: float) -> tuple[float, ...]:
        """Scalar form of (3) (a kernel call)."""
        return step_tuple(
            self.P, self.Tc, (float(q1), float(q2), float(w1), float(w2)), (float(u1), float(u2))
        )

    def step_tuple(self, x: tuple[float, ...], u: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`f` on tuples of floats."""
        return step_tuple(self.P, self.Tc, _f64(x, 4), _f64(u, 2))

    def f(self, x: Sequence[float], u: Sequence[float]) -> np.ndarray:
        """``x(k+1) = f(x(k), u(k))`` of (3), (4,)."""
        return np.array(step_tuple(self.P, self.Tc, _f64(x, 4), _f64(u, 2)))

    def free_trajectory(
        self, x: Sequence[float], u: Sequence[float], v: Sequence[float], N: int
    ) -> np.ndarray:
        """Output trajectory (13)-(14), shape (N, 2)."""
        out = np.empty(2 * N)
        free_trajectory(self.P, self.Tc, _f64(x, 4), _f64(u, 2), _f64(v, 4), int(N), out)
        return out.reshape(N, 2)

    def rollout(self, x: Sequence[float], U: np.ndarray, v: Sequence[float] | None = None) -> np.ndarray:
        """States ``x(k+p|k)``, p = 1..len(U), shape (len, 4)."""
        U = _rows(U)
        out = np.empty((len(U), 4))
        rollout(self.P, self.Tc, _f64(x, 4), U, np.zeros(4) if v is None else _f64(v, 4), out)
        return out

    def jacobians(self, x: Sequence[float], u: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians ``A`` (4, 4) and ``B`` (4, 2) of (3)."""
        A = np.empty((4, 4))
        B = np.empty((4, 2))
        jacobians(self.P, self.Tc, _f64(x, 4), _f64(u, 2), A, B)
        return A, B

    def predict(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], n_var: int
    ) -> np.ndarray:
        """Outputs (11)-(12), (2N,)."""
        us = _rows(us)
        out = np.empty(2 * len(us))
        predict(self.P, self.Tc, _f64(x, 4), us, _f64(v, 4), int(n_var), out)
        return out

    def rollout_sens(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], d: int, Nu: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``Y`` (2N,) and ``J`` (2N, 2 Nu) of :meth:`models.robot.EulerModel.rollout_sens`."""
        us = _rows(us)
        N = len(us)
        Y = np.empty(2 * N)
        J = np.empty((2 * N, 2 * Nu))
        if len(self._S) < 8 * Nu:
            self._S = np.zeros(8 * Nu)
        rollout_sens(self.P, self.Tc, _f64(x, 4), us, _f64(v, 4), int(d), int(Nu), Y, J, self._S)
        return Y, J


def warm_up() -> None:
    """Compile (or load) this module's kernels for float64 arrays."""
    P = params_array(LumpedParams())
    x, u, v = np.zeros(4), np.zeros(2), np.zeros(4)
    step_tuple(P, 0.005, x, u)
    step_tuple(P, 0.005, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0))
    free_trajectory(P, 0.005, x, u, v, 3, np.empty(6))
    rollout(P, 0.005, x, np.zeros((3, 2)), v, np.empty((3, 4)))
    jacobians(P, 0.005, x, u, np.empty((4, 4)), np.empty((4, 2)))
    predict(P, 0.005, x, np.zeros((3, 2)), v, 2, np.empty(6))
    rollout_sens(P, 0.005, x, np.zeros((3, 2)), v, 0, 2, np.empty(6), np.empty((6, 4)), np.zeros(16))
    simulate_euler(P, 1e-4, x, 0.0, 0.0, 2)
