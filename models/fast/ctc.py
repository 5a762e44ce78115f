"""Compiled CTC-PID law (40) of the EDDM arm, with CTC-PID2dof's prefilter: one kernel call per sample.

The same scalar arithmetic as :meth:`controllers.ctc._CtcPidLaw._law2`,
:meth:`models.eddm.analytic.EddmAnalytic.ctc_terms` and :meth:`controllers.ctc.SetpointPrefilter.step`
(bit-identical results, ``tests/test_fast_ctc.py``).

All of a controller's data live in one float64 workspace ``W`` (:func:`workspace`), so that a
sample is one call with few arguments (each array argument costs numba ~0.05 us to unbox):

- ``W[0:10]``: the EDDM's ``P`` of :func:`models.fast.eddm.params_array`;
- ``W[10:28]``: ``[kp1, kp2, kd1, kd2, ki1, ki2, umax1, umax2, Tc, deadband, fc1_pos, fc1_neg,
  fc2_pos, fc2_neg, anti_windup, a, 1 / T_F, feedforward]``;
- ``W[STATE:STATE + 6]`` (``STATE = 28``), the state: the integral (2,), the last torque (2,)
  and the prefilter's state (2,) (views :data:`INTEGRAL`, :data:`TORQUE`, :data:`FILTER`).
"""

from __future__ import annotations

import math

import numpy as np

from models.fast import njit

_sin = math.sin
_cos = math.cos

STATE = 28
"""Offset of the state in the workspace."""
INTEGRAL = slice(STATE, STATE + 2)
"""The integral I(k) of the last step [rad s]."""
TORQUE = slice(STATE + 2, STATE + 4)
"""The last step's clipped torque [N m]."""
FILTER = slice(STATE + 4, STATE + 6)
"""CTC-PID2dof's prefilter state r_f [rad]."""
SIZE = STATE + 6


def workspace(
    P: np.ndarray,
    kp: tuple[float, ...],
    kd: tuple[float, ...],
    ki: tuple[float, ...],
    umax: tuple[float, ...],
    Tc: float,
    deadband: float,
    fc_pos: tuple[float, ...],
    fc_neg: tuple[float, ...],
    anti_windup: bool,
    a: float = 0.0,
    t_f: float = 1.0,
    feedforward: bool = True,
) -> np.ndarray:
    """The kernels' workspace ``W`` (SIZE,) (module docstring): the constants, the state zero."""
    W = np.zeros(SIZE)
    W[:STATE] = [
        *P,
        *kp,
        *kd,
        *ki,
        *umax,
        Tc,
        deadband,
        fc_pos[0],
        fc_neg[0],
        fc_pos[1],
        fc_neg[1],
        float(anti_windup),
        a,
        1.0 / t_f,
        float(feedforward),
    ]
    return W


@njit
def _coulomb(w, fc_pos, fc_neg, deadband):  # noqa: ANN001, ANN201
    if w > deadband:
        return fc_pos
    if w < -deadband:
        return -fc_neg
    return 0.0


@njit
def _law2(W, q1, q2, w1, w2, r1, r2, rd1, rd2, rdd1, rdd2):  # noqa: ANN001, ANN201
    """_CtcPidLaw._law2: the torque into W[TORQUE], the integral W[INTEGRAL] updated; saturation code 0-3
    (u_max[0] + 2 u_max[1]), or -1 (nothing updated) if the torque is not finite."""
    p1, p2, p3, p4, p5, fv1, fv2 = W[0], W[1], W[2], W[3], W[4], W[5], W[6]
    kp1, kp2, kd1, kd2, ki1, ki2 = W[10], W[11], W[12], W[13], W[14], W[15]
    um1, um2, T, db = W[16], W[17], W[18], W[19]
    fcp1, fcn1, fcp2, fcn2 = W[20], W[21], W[22], W[23]
    s12 = _sin(q1 + q2)
    c2 = _cos(q2)
    h = p3 * _sin(q2)
    n1 = -h * (2.0 * w1 + w2) * w2 + fv1 * w1 + p4 * _sin(q1) + p5 * s12
    n2 = h * w1 * w1 + fv2 * w2 + p5 * s12
    m11, m12, m22 = p1 + 2.0 * p3 * c2, p2 + p3 * c2, p2
    n1 += _coulomb(w1, fcp1, fcn1, db)
    n2 += _coulomb(w2, fcp2, fcn2, db)
    e1 = r1 - q1
    e2 = r2 - q2
    i1_old = W[STATE]
    i2_old = W[STATE + 1]
    i1 = i1_old + T * e1
    i2 = i2_old + T * e2
    pd1 = rdd1 + kp1 * e1 + kd1 * (rd1 - w1)
    pd2 = rdd2 + kp2 * e2 + kd2 * (rd2 - w2)
    v1 = pd1 + ki1 * i1
    v2 = pd2 + ki2 * i2
    u1 = m11 * v1 + m12 * v2 + n1
    u2 = m12 * v1 + m22 * v2 + n2
    if W[24] != 0.0:  # anti-windup
        hold1 = (u1 > um1 and e1 > 0.0) or (u1 < -um1 and e1 < 0.0)
        hold2 = (u2 > um2 and e2 > 0.0) or (u2 < -um2 and e2 < 0.0)
        if hold1 or hold2:
            if hold1:
                i1 = i1_old
                v1 = pd1 + ki1 * i1
            if hold2:
                i2 = i2_old
                v2 = pd2 + ki2 * i2
            u1 = m11 * v1 + m12 * v2 + n1
            u2 = m12 * v1 + m22 * v2 + n2
    if not (math.isfinite(u1) and math.isfinite(u2)):
        return -1
    W[STATE] = i1
    W[STATE + 1] = i2
    sat = 0
    if u1 > um1:
        u1 = um1
        sat = 1
    elif u1 < -um1:
        u1 = -um1
        sat = 1
    if u2 > um2:
        u2 = um2
        sat += 2
    elif u2 < -um2:
        u2 = -um2
        sat += 2
    W[STATE + 2] = u1
    W[STATE + 3] = u2
    return sat


@njit(nogil=False)  # the law takes ~0.05 us, and sweeps run in processes: releasing the GIL would only add
def ctc_step(W, x, q, qd, qdd):  # noqa: ANN001, ANN201
    """CtcPid.step: the law at the reference's row 0 (``q``, ``qd``, ``qdd`` each (rows, 2)); as _law2."""
    return _law2(W, x[0], x[1], x[2], x[3], q[0, 0], q[0, 1], qd[0, 0], qd[0, 1], qdd[0, 0], qdd[0, 1])


@njit(nogil=False)
def ctc2dof_step(W, x, q):  # noqa: ANN001, ANN201
    """CtcPid2dof.step: the prefilter (state W[FILTER], advanced), then the law on its output; as _law2."""
    a, inv_t = W[25], W[26]
    f1 = W[STATE + 4]
    f2 = W[STATE + 5]
    r1 = q[0, 0]
    r2 = q[0, 1]
    rd1 = (r1 - f1) * inv_t
    rd2 = (r2 - f2) * inv_t
    W[STATE + 4] = a * f1 + (1.0 - a) * r1
    W[STATE + 5] = a * f2 + (1.0 - a) * r2
    if W[27] != 0.0:  # feed-forward of the filter's velocity and acceleration
        return _law2(W, x[0], x[1], x[2], x[3], f1, f2, rd1, rd2, -rd1 * inv_t, -rd2 * inv_t)
    return _law2(W, x[0], x[1], x[2], x[3], f1, f2, 0.0, 0.0, 0.0, 0.0)


def warm_up() -> None:
    """Compile (or load from numba's disk cache) this module's kernels for float64 C arrays, the types
    the controllers pass (``controllers.ctc`` calls it when a compiled controller is built)."""
    from models.eddm.params import LumpedParams
    from models.fast.eddm import params_array

    W = workspace(
        params_array(LumpedParams()),
        (1.0, 1.0),
        (1.0, 1.0),
        (1.0, 1.0),
        (10.0, 10.0),
        0.005,
        0.0,
        (0.0, 0.0),
        (0.0, 0.0),
        False,
    )
    Q = np.zeros((1, 2))
    ctc_step(W, np.zeros(4), Q, Q, Q)
    ctc2dof_step(W, np.zeros(4), Q)
