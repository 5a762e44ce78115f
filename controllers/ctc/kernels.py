"""The CTC-PID law (40) and CTC-PID2dof's prefilter as kernels, for any number of joints: one call per sample.

The law, with ``e = q_ref - q`` and the measured velocity in the derivative (ASSUMPTIONS.md §7)::

    I(k) = I(k-1) + Tc e(k),    v = qdd_ref + kp e + kd (qd_ref - qd) + ki I(k),
    u = M(q) v + C(q, qd) qd + Fv qd + g(q) + Fc sgn(qd),

the Coulomb term signed by the measured velocity (0 within the deadband), with optional anti-windup
by conditional integration (a joint driven further into its limit keeps ``I(k-1)``; the torque is
then computed once more), and the torque clipped to the limits. The model's terms ``M(q)`` and
``h = C qd + Fv qd + g`` come from :func:`terms` (the EDDM's analytic model or a serial chain, by the
constants ``P`` of :mod:`models.fast.model`), or from the caller (:func:`law`) for any other arm.

A controller's data live in one float64 workspace ``W`` (:class:`Layout`): the gains, limits and
Coulomb levels per joint, the scalars, then the state (the integral, the last torque, the
prefilter's state) and scratch.
"""

from __future__ import annotations

import math

import numpy as np

from models.fast import njit
from models.fast.chain import K_FV, STRIDE, WIDTH
from models.fast.chain_derivatives import mass_bias

# The workspace: per-joint blocks of n values, in this order, then the scalars, then the state.
KP, KD, KI, UMAX, FC_POS, FC_NEG, INTEGRAL, TORQUE, FILTER, MASS, H = range(11)
"""Per-joint blocks of W (MASS holds n * n values)."""
S_T, S_DEADBAND, S_ANTI_WINDUP, S_POLE, S_INV_TF, S_FEEDFORWARD = range(6)
"""Scalars of W, after the blocks: Tc [s], the Coulomb deadband [rad/s], anti-windup (0/1), the
prefilter's pole exp(-Tc / T_F), 1 / T_F [1/s], feed-forward of the filter's derivatives (0/1)."""
N_SCALARS = 6


class Layout:
    """Offsets of the workspace of an n-joint controller: :meth:`block` of the per-joint values."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.scalars = 10 * n + n * n
        self.size = self.scalars + N_SCALARS

    def block(self, k: int) -> slice:
        """The slice of per-joint block ``k`` (MASS: n * n values)."""
        n = self.n
        start = k * n if k <= MASS else MASS * n + n * n + (k - MASS - 1) * n
        return slice(start, start + (n * n if k == MASS else n))


@njit
def _block(W, n, k):  # noqa: ANN001, ANN201
    start = k * n if k <= MASS else MASS * n + n * n + (k - MASS - 1) * n
    return W[start : start + (n * n if k == MASS else n)]


@njit
def _scalar(W, n, k):  # noqa: ANN001, ANN201
    return W[10 * n + n * n + k]


@njit
def _coulomb(w, fc_pos, fc_neg, deadband):  # noqa: ANN001, ANN201
    """One joint's Coulomb torque at velocity w: +fc_pos, -fc_neg, or 0 within the deadband [N m]."""
    if w > deadband:
        return fc_pos
    if w < -deadband:
        return -fc_neg
    return 0.0


@njit
def terms(P, n, x, M, h):  # noqa: ANN001, ANN201
    """``M(q)`` (n, n) and ``h = C(q, qd) qd + Fv qd + g(q)`` (n,) of the model ``P`` at ``x = [q; qd]``."""
    if P.ndim == 1:  # the EDDM (33)-(36), scalar
        q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
        p1, p2, p3, p4, p5, fv1, fv2 = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
        s12 = math.sin(q1 + q2)
        c2 = math.cos(q2)
        hs = p3 * math.sin(q2)
        h[0] = -hs * (2.0 * w1 + w2) * w2 + fv1 * w1 + p4 * math.sin(q1) + p5 * s12
        h[1] = hs * w1 * w1 + fv2 * w2 + p5 * s12
        M[0, 0] = p1 + 2.0 * p3 * c2
        M[0, 1] = M[1, 0] = p2 + p3 * c2
        M[1, 1] = p2
    else:  # a serial chain: the composite-rigid-body pass gives M and tau - b at tau = 0
        K = P[0]
        mass_bias(K, n, x[:n], x[n:], np.zeros(n), np.empty((n, WIDTH)), M, h)
        for j in range(n):
            h[j] = -h[j] + K[STRIDE * j + K_FV] * x[n + j]  # b + fv qd


@njit
def law(W, n, x, r, rd, rdd, M, h):  # noqa: ANN001, ANN201
    """The law (module docstring) at the state ``x`` (2n,) for the reference ``r``, ``rd``, ``rdd`` (n,) with
    the model's ``M`` and ``h`` (Coulomb added here): the clipped torque into W's TORQUE and the integral
    updated; returns the saturated joints as bits (joint j: 1 << j), or -1 (nothing updated) if the
    torque is not finite."""
    kp, kd, ki = _block(W, n, KP), _block(W, n, KD), _block(W, n, KI)
    umax, fcp, fcn = _block(W, n, UMAX), _block(W, n, FC_POS), _block(W, n, FC_NEG)
    integral, torque = _block(W, n, INTEGRAL), _block(W, n, TORQUE)
    T, db = _scalar(W, n, S_T), _scalar(W, n, S_DEADBAND)
    e = np.empty(n)
    inew = np.empty(n)
    pd = np.empty(n)
    v = np.empty(n)
    u = np.empty(n)
    for j in range(n):
        h[j] += _coulomb(x[n + j], fcp[j], fcn[j], db)
        e[j] = r[j] - x[j]
        inew[j] = integral[j] + T * e[j]
        pd[j] = rdd[j] + kp[j] * e[j] + kd[j] * (rd[j] - x[n + j])
        v[j] = pd[j] + ki[j] * inew[j]
    _torque(M, v, h, u)
    if _scalar(W, n, S_ANTI_WINDUP) != 0.0:
        held = False
        for j in range(n):
            if (u[j] > umax[j] and e[j] > 0.0) or (u[j] < -umax[j] and e[j] < 0.0):
                inew[j] = integral[j]
                v[j] = pd[j] + ki[j] * inew[j]
                held = True
        if held:
            _torque(M, v, h, u)
    for j in range(n):
        if not math.isfinite(u[j]):
            return -1
    sat = 0
    for j in range(n):
        integral[j] = inew[j]
        if u[j] > umax[j]:
            u[j] = umax[j]
            sat |= 1 << j
        elif u[j] < -umax[j]:
            u[j] = -umax[j]
            sat |= 1 << j
        torque[j] = u[j]
    return sat


@njit
def _torque(M, v, h, u):  # noqa: ANN001, ANN201
    """``u = M v + h``, each row's products summed in order, then h added."""
    n = v.shape[0]
    for j in range(n):
        s = M[j, 0] * v[0]
        for k in range(1, n):
            s += M[j, k] * v[k]
        u[j] = s + h[j]


@njit(nogil=False)  # the law takes ~0.05 us, and sweeps run in processes: releasing the GIL would only add
def ctc_step(P, W, x, q, qd, qdd):  # noqa: ANN001, ANN201
    """CTC-PID at the reference's row 0 (``q``, ``qd``, ``qdd`` each (rows, n)): :func:`law` on the model
    ``P``'s terms."""
    n = q.shape[1]
    M = _block(W, n, MASS).reshape((n, n))
    h = _block(W, n, H)
    terms(P, n, x, M, h)
    return law(W, n, x, q[0], qd[0], qdd[0], M, h)


@njit
def prefilter(W, n, r, f, rd, rdd):  # noqa: ANN001, ANN201
    """CTC-PID2dof's first-order lag ``1/(T_F s + 1)`` per joint, exact for the input ``r(k)`` held: its
    output ``f = r_f(k)`` and derivatives ``rd = (r - r_f) / T_F``, ``rdd = -rd / T_F`` at ``k Tc+``
    (zero without feed-forward), then the state advanced, ``r_f(k+1) = a r_f(k) + (1 - a) r(k)``."""
    a, inv_t = _scalar(W, n, S_POLE), _scalar(W, n, S_INV_TF)
    ff = _scalar(W, n, S_FEEDFORWARD) != 0.0
    state = _block(W, n, FILTER)
    for j in range(n):
        fj = state[j]
        d = (r[j] - fj) * inv_t
        state[j] = a * fj + (1.0 - a) * r[j]
        f[j] = fj
        rd[j] = d if ff else 0.0
        rdd[j] = -d * inv_t if ff else 0.0


def prefiltered(t_f: float, Tc: float, r: np.ndarray, feedforward: bool = True):  # noqa: ANN201
    """The prefilter over a whole reference ``r`` (K, n) from rest at ``r[0]``: ``(r_f, rd_f, rdd_f)`` (K, n)
    each, sample by sample as CTC-PID2dof sees it (:func:`prefilter`)."""
    r = np.ascontiguousarray(r, dtype=float)
    K, n = r.shape
    lay = Layout(n)
    W = np.zeros(lay.size)
    W[lay.scalars + S_POLE] = math.exp(-Tc / t_f)
    W[lay.scalars + S_INV_TF] = 1.0 / t_f
    W[lay.scalars + S_FEEDFORWARD] = float(feedforward)
    W[lay.block(FILTER)] = r[0]
    f, rd, rdd = np.empty((K, n)), np.empty((K, n)), np.empty((K, n))
    for k in range(K):
        prefilter(W, n, r[k], f[k], rd[k], rdd[k])
    return f, rd, rdd


@njit(nogil=False)
def ctc2dof_step(P, W, x, q):  # noqa: ANN001, ANN201
    """CTC-PID2dof: the prefilter on the position reference's row 0, then :func:`law` on its output."""
    n = q.shape[1]
    f, rd, rdd = np.empty(n), np.empty(n), np.empty(n)
    prefilter(W, n, q[0], f, rd, rdd)
    M = _block(W, n, MASS).reshape((n, n))
    h = _block(W, n, H)
    terms(P, n, x, M, h)
    return law(W, n, x, f, rd, rdd, M, h)


def warm_up() -> None:
    """Compile (or load) the kernels for the EDDM's constants and float64 C arrays."""
    from models.eddm.params import LumpedParams
    from models.fast.eddm import params_array

    P = params_array(LumpedParams())
    W = np.zeros(Layout(2).size)
    Q = np.zeros((1, 2))
    ctc_step(P, W, np.zeros(4), Q, Q, Q)
    ctc2dof_step(P, W, np.zeros(4), Q)
    law(W, 2, np.zeros(4), Q[0], Q[0], Q[0], np.eye(2), np.zeros(2))
