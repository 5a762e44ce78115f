"""Compiled kernels of the EDDM's model (33)-(36): the Euler model (3), its free trajectory, Jacobians (20),
sensitivities, and the paper's plant (full friction (35)).

The one implementation of the two-link dynamics that runs; ``tests/test_fast_eddm.py`` holds it to
the plain NumPy statement of :mod:`models.eddm.analytic` and to finite differences. Written in scalar
arithmetic (for n = 2 that beats any vector form).

The model's constants travel as one float array ``P = [p1, p2, p3, p4, p5, fv1, fv2, fc1_pos,
fc1_neg, fc2]`` (:func:`params_array`); states are ``x = [q1, q2, qd1, qd2]`` ([rad], [rad/s]),
torques ``u = [u1, u2]`` [N m]; trajectories are flat, sample-major, as in :mod:`controllers.mpc`.
"""

from __future__ import annotations

import math

import numpy as np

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


def warm_up() -> None:
    """Compile (or load) the kernels that are called from Python: the paper's plant and the Jacobians."""
    P = params_array(LumpedParams())
    simulate_euler(P, 1e-4, np.zeros(4), 0.0, 0.0, 2)
    jacobians_into(P, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.empty((4, 4)), np.empty((4, 2)))
