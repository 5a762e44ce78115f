"""Compiled analytic derivatives of a serial chain's forward dynamics: the Jacobians (19)-(20) and MPC-NO's
rollout with exact sensitivities for :class:`models.fast.chain.CompiledChainModel`.

The forward dynamics of the prediction model is ``a = M(q)^-1 (u - fv qd - b(q, qd))`` with
``b = C qd + g``; with ``tau(q, qd, a)`` the inverse dynamics (RNEA), differentiating
``tau(q, qd, a(q, qd, u)) = u - fv qd`` gives (as in Carpentier & Mansard, "Analytical
derivatives of rigid body dynamics algorithms", RSS 2018)::

    da/dq = -M^-1 dtau/dq,    da/dqd = -M^-1 (dtau/dqd + diag(fv)),    da/du = M^-1.

:func:`derivatives` computes ``dtau/dq`` and ``dtau/dqd`` at ``(q, qd, a)`` in O(n^2) from
world-coordinate quantities (spatial vectors angular part first, Plücker coordinates at the world
origin, as in :mod:`models.fast.chain`), by the following derivation for a serial chain (every
link k >= j distal to joint j), whose result has the structure of Carpentier & Mansard's
algorithm. Write ``S_j`` for joint j's motion axis, ``dS_j = v_{j-1} x S_j`` (its rate),
``ddS_j = a_{j-1} x S_j + v_{j-1} x dS_j``, ``I_k`` a link's inertia,
``f_k = I_k a_k + v_k x* I_k v_k``, and for a subtree the composite sums ``I^C_i = sum_{k>=i}
I_k``, ``F_i = sum_{k>=i} f_k``, ``B^C_i = sum_{k>=i} B_k`` with ``B_k psi = I_k (psi x v_k) +
psi x* (I_k v_k) + v_k x* (I_k psi)``. Turning joint j moves every distal quantity rigidly about
S_j, except for the parts of v_k and a_k inherited from link j - 1:

    dv_k/dq_j = S_j x v_k + dS_j,    da_k/dq_j = S_j x a_k + ddS_j + dS_j x v_k,
    dv_k/dqd_j = S_j,                da_k/dqd_j = S_j x v_k + 2 dS_j,

so that ``df_k/dq_j = S_j x* f_k + I_k ddS_j + B_k dS_j`` and ``df_k/dqd_j = B_k S_j + 2 I_k dS_j``.
With ``tau_i = S_i' F_i`` and ``dS_i/dq_j = S_j x S_i`` (whose term cancels ``S_i' (S_j x* F_i)``)::

    dtau_i/dq_j  = alpha_i' ddS_j + beta_i' dS_j      (j <= i),   S_i' H_j  (j > i),
    dtau_i/dqd_j = beta_i' S_j + 2 alpha_i' dS_j       (j <= i),   S_i' Kd_j (j > i),

with ``alpha_i = I^C_i S_i``, ``beta_i = B^C_i' S_i``, ``H_j = S_j x* F_j + I^C_j ddS_j +
B^C_j dS_j`` and ``Kd_j = B^C_j S_j + 2 I^C_j dS_j``. Composite sums need no transforms in world
coordinates, and ``B^C`` is kept in two parts: ``B_k = dI_k/dt - X(I_k v_k)``, where
``dI/dt = v x* I - I v x`` is a rigid-body inertia of zero mass (first moment
``dh/dt = w x h + m nu``, rotational part ``P + P' - (h nu' + nu h') + 2 (nu . h) 1`` with
``P = [w]x I_O``) and ``X([n; f]) psi = [n x w + f x nu; f x w]`` is linear in the momentum: the
subtree sums are one rate inertia and one momentum.

The same passes give ``M_ij = alpha_i' S_j`` (j <= i, plus the armature on the diagonal: the
composite-rigid-body algorithm, RBDA ch. 6) and ``b_i = S_i' sum_{k>=i} (I_k a0_k + v_k x*
I_k v_k)`` for the bias accelerations a0 (the RNEA at qdd = 0, RBDA ch. 5); ``a``, ``M^-1`` and
the products with M^-1 come from a Cholesky factor of M.
Tests: ``tests/test_fast_chain.py`` (equal to Pinocchio's ``computeABADerivatives`` and to the
generic :class:`models.robot.EulerModel` to 1e-12).
"""

from __future__ import annotations

import math

import numpy as np

from models.fast import njit
from models.fast.chain import (
    K_ARMATURE,
    K_FV,
    STRIDE,
    W_AXIS,
    W_BIAS,
    W_DAXIS,
    W_INERTIA,
    W_KIN,
    W_MOMENTUM,
    W_VEL,
    WIDTH,
    _cross,
    _dot6,
    aba,
    kinematics,
)

# Per-joint rows of W from W_KIN on (after chain.kinematics' columns).
W_FORCE = W_KIN
"""The link's force I_i a_i + v_i x* I_i v_i (6): first at the bias accelerations a0 (qdd = 0), then at a."""
W_COMPOSITE = W_KIN + 6
"""The subtree's inertia I^C_i = sum_{k>=i} I_k: m, h (3), I_O (6)."""
W_ALPHA = W_KIN + 16
"""alpha_i = I^C_i S_i (6)."""
W_BETA = W_KIN + 22
"""beta_i = B^C_i' S_i (6)."""
W_KQD = W_KIN + 28
"""Kd_i = B^C_i S_i + 2 I^C_i dS_i (6)."""
W_BDS = W_KIN + 34
"""B^C_i dS_i (6)."""
W_DDAXIS = W_KIN + 40
"""ddS_i = a_{i-1} x S_i + v_{i-1} x dS_i (6)."""
W_HQ = W_KIN + 46
"""H_i = S_i x* F_i + I^C_i ddS_i + B^C_i dS_i (6)."""
assert W_HQ + 6 <= WIDTH


@njit
def _inertia_times(m, hx, hy, hz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz, w0, w1, w2, n0, n1, n2):  # noqa: ANN001, ANN201
    """A rigid-body inertia (m, h, I_O) times a motion [w; nu]: [I_O w + h x nu; m nu - h x w]."""
    d0, d1, d2 = _cross(hx, hy, hz, n0, n1, n2)
    e0, e1, e2 = _cross(hx, hy, hz, w0, w1, w2)
    return (
        Ixx * w0 + Ixy * w1 + Ixz * w2 + d0,
        Ixy * w0 + Iyy * w1 + Iyz * w2 + d1,
        Ixz * w0 + Iyz * w1 + Izz * w2 + d2,
        m * n0 - e0,
        m * n1 - e1,
        m * n2 - e2,
    )


@njit
def _momentum_cross(N0, N1, N2, F0, F1, F2, w0, w1, w2, n0, n1, n2):  # noqa: ANN001, ANN201
    """X([N; F]) psi = [N x w + F x nu; F x w] for psi = [w; nu] (so that psi x* [N; F] = -X psi)."""
    a0, a1, a2 = _cross(N0, N1, N2, w0, w1, w2)
    b0, b1, b2 = _cross(F0, F1, F2, n0, n1, n2)
    c0, c1, c2 = _cross(F0, F1, F2, w0, w1, w2)
    return a0 + b0, a1 + b1, a2 + b2, c0, c1, c2


@njit
def _row6(W, i, j):  # noqa: ANN001, ANN201
    return W[i, j], W[i, j + 1], W[i, j + 2], W[i, j + 3], W[i, j + 4], W[i, j + 5]


@njit
def _row10(W, i, j):  # noqa: ANN001, ANN201
    return (
        W[i, j], W[i, j + 1], W[i, j + 2], W[i, j + 3], W[i, j + 4],
        W[i, j + 5], W[i, j + 6], W[i, j + 7], W[i, j + 8], W[i, j + 9],
    )  # fmt: skip


@njit
def _put6(W, i, j, x0, x1, x2, x3, x4, x5):  # noqa: ANN001, ANN201
    W[i, j], W[i, j + 1], W[i, j + 2], W[i, j + 3], W[i, j + 4], W[i, j + 5] = x0, x1, x2, x3, x4, x5


@njit
def _link_forces(K, n, qd, a, W):  # noqa: ANN001, ANN201
    """From the base: the accelerations ``a_i = a_{i-1} + dS_i qd_i + S_i a_i`` (a_{-1} = -gravity) and the
    links' forces ``I_i a_i + v_i x* I_i v_i`` into W_FORCE; with ``a`` None the bias ones (qdd = 0),
    else also ddS_i into W_DDAXIS."""
    g = STRIDE * n
    a0, a1, a2, a3, a4, a5 = 0.0, 0.0, 0.0, -K[g], -K[g + 1], -K[g + 2]
    w0 = w1 = w2 = n0 = n1 = n2 = 0.0  # v_{i-1}
    for i in range(n):
        d0, d1, d2, d3, d4, d5 = _row6(W, i, W_DAXIS)
        if a is not None:
            # ddS = a_{i-1} x S + v_{i-1} x dS (motion cross products [w x w'; w x nu' + nu x w']).
            s0, s1, s2, s3, s4, s5 = _row6(W, i, W_AXIS)
            x0, x1, x2 = _cross(a0, a1, a2, s0, s1, s2)
            y0, y1, y2 = _cross(a0, a1, a2, s3, s4, s5)
            t0, t1, t2 = _cross(a3, a4, a5, s0, s1, s2)
            u0, u1, u2 = _cross(w0, w1, w2, d0, d1, d2)
            e0, e1, e2 = _cross(w0, w1, w2, d3, d4, d5)
            r0, r1, r2 = _cross(n0, n1, n2, d0, d1, d2)
            l0, l1, l2 = y0 + t0 + e0 + r0, y1 + t1 + e1 + r1, y2 + t2 + e2 + r2
            _put6(W, i, W_DDAXIS, x0 + u0, x1 + u1, x2 + u2, l0, l1, l2)
            w0, w1, w2, n0, n1, n2 = _row6(W, i, W_VEL)
            ai = a[i]
            a0 += s0 * ai
            a1 += s1 * ai
            a2 += s2 * ai
            a3 += s3 * ai
            a4 += s4 * ai
            a5 += s5 * ai
        qdi = qd[i]
        a0 += d0 * qdi
        a1 += d1 * qdi
        a2 += d2 * qdi
        a3 += d3 * qdi
        a4 += d4 * qdi
        a5 += d5 * qdi
        f0, f1, f2, f3, f4, f5 = _inertia_times(*_row10(W, i, W_INERTIA), a0, a1, a2, a3, a4, a5)
        b0, b1, b2, b3, b4, b5 = _row6(W, i, W_BIAS)
        _put6(W, i, W_FORCE, f0 + b0, f1 + b1, f2 + b2, f3 + b3, f4 + b4, f5 + b5)


@njit
def _cholesky(M, n, L):  # noqa: ANN001, ANN201
    """Lower Cholesky factor ``M = L L'`` of the symmetric (n, n) ``M`` into ``L``, with the reciprocals of
    its diagonal on L's diagonal (one division per column); False if M is not positive definite."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        inv = 1.0 / math.sqrt(s)
        L[j, j] = inv
        for i in range(j + 1, n):
            t = M[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * inv
    return True


@njit
def _solve_rows(L, n, B, m):  # noqa: ANN001, ANN201
    """Solve ``L L' X = B`` in place for the (n, m) block of B with a factor from :func:`_cholesky`, by rows
    (the inner loops run along a row, over the m columns at once)."""
    for i in range(n):
        for k in range(i):
            lik = L[i, k]
            for c in range(m):
                B[i, c] -= lik * B[k, c]
        inv = L[i, i]
        for c in range(m):
            B[i, c] *= inv
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            lki = L[k, i]
            for c in range(m):
                B[i, c] -= lki * B[k, c]
        inv = L[i, i]
        for c in range(m):
            B[i, c] *= inv


@njit
def mass_bias(K, n, q, qd, tau, W, M, r):  # noqa: ANN001, ANN201
    """The composite-rigid-body pass: ``M`` (n, n) with the armature and ``r = tau - b(q, qd)`` (n,), b the
    bias forces C qd + g (the RNEA at qdd = 0); W's kinematic, force, composite-inertia and alpha rows are
    left for :func:`derivatives`. ``W`` is an (n, WIDTH) scratch."""
    kinematics(K, n, q, qd, W)
    _link_forces(K, n, qd, None, W)
    # From the tip: I^C, alpha = I^C S, M_ij = alpha_i' S_j (j <= i); b_i = S_i' sum_{k>=i} f_k.
    cm = chx = chy = chz = cxx = cxy = cxz = cyy = cyz = czz = 0.0
    F0 = F1 = F2 = F3 = F4 = F5 = 0.0
    for i in range(n - 1, -1, -1):
        m, hx, hy, hz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz = _row10(W, i, W_INERTIA)
        cm += m
        chx += hx
        chy += hy
        chz += hz
        cxx += Ixx
        cxy += Ixy
        cxz += Ixz
        cyy += Iyy
        cyz += Iyz
        czz += Izz
        j = W_COMPOSITE
        W[i, j], W[i, j + 1], W[i, j + 2], W[i, j + 3], W[i, j + 4] = cm, chx, chy, chz, cxx
        W[i, j + 5], W[i, j + 6], W[i, j + 7], W[i, j + 8], W[i, j + 9] = cxy, cxz, cyy, cyz, czz
        f0, f1, f2, f3, f4, f5 = _row6(W, i, W_FORCE)
        F0 += f0
        F1 += f1
        F2 += f2
        F3 += f3
        F4 += f4
        F5 += f5
        s0, s1, s2, s3, s4, s5 = _row6(W, i, W_AXIS)
        al0, al1, al2, al3, al4, al5 = _inertia_times(*_row10(W, i, W_COMPOSITE), s0, s1, s2, s3, s4, s5)
        _put6(W, i, W_ALPHA, al0, al1, al2, al3, al4, al5)
        r[i] = tau[i] - _dot6(s0, s1, s2, s3, s4, s5, F0, F1, F2, F3, F4, F5)
        for k in range(i + 1):
            M[i, k] = _dot6(al0, al1, al2, al3, al4, al5, *_row6(W, k, W_AXIS))
            M[k, i] = M[i, k]
        M[i, i] += K[STRIDE * i + K_ARMATURE]


@njit
def derivatives(K, n, q, qd, tau, W, M, L, a, dq, dv):  # noqa: ANN001, ANN201
    """Forward dynamics and the inverse dynamics' derivatives at a state: see the module docstring.

    Inputs q, qd, the joint torques ``tau`` (n,) (viscous friction already subtracted); writes
    ``M`` (n, n) with the armature, its Cholesky factor ``L`` (:func:`_cholesky`), the
    accelerations ``a = M^-1 (tau - b)``, ``dq = dtau/dq`` and ``dv = dtau/dqd`` at (q, qd, a)
    (n, n, no friction). ``W`` is an (n, WIDTH) scratch. Raises ValueError if M is not positive
    definite.
    """
    mass_bias(K, n, q, qd, tau, W, M, a)
    if not _cholesky(M, n, L):
        raise ValueError("chain_derivatives: the mass matrix is not positive definite")
    _solve_rows(L, n, a.reshape((n, 1)), 1)
    # From the tip, independent of a: the rate inertia dI^C/dt (first moment gh, rotational J) and the
    # momentum [N; P] of the subtree; beta, B^C dS, Kd.
    ghx = ghy = ghz = Jxx = Jxy = Jxz = Jyy = Jyz = Jzz = 0.0
    N0 = N1 = N2 = P0 = P1 = P2 = 0.0
    for i in range(n - 1, -1, -1):
        m, hx, hy, hz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz = _row10(W, i, W_INERTIA)
        # dI/dt of the link: dh = w x h + m nu; P = [w]x I_O; J = P + P' - (h nu' + nu h') + 2 (nu . h) 1.
        w0, w1, w2, n0, n1, n2 = _row6(W, i, W_VEL)
        e0, e1, e2 = _cross(w0, w1, w2, hx, hy, hz)
        ghx += e0 + m * n0
        ghy += e1 + m * n1
        ghz += e2 + m * n2
        p00, p10, p20 = _cross(w0, w1, w2, Ixx, Ixy, Ixz)  # [w]x times I_O's columns
        p01, p11, p21 = _cross(w0, w1, w2, Ixy, Iyy, Iyz)
        p02, p12, p22 = _cross(w0, w1, w2, Ixz, Iyz, Izz)
        nh = 2.0 * (n0 * hx + n1 * hy + n2 * hz)
        Jxx += 2.0 * p00 - 2.0 * hx * n0 + nh
        Jxy += p01 + p10 - (hx * n1 + n0 * hy)
        Jxz += p02 + p20 - (hx * n2 + n0 * hz)
        Jyy += 2.0 * p11 - 2.0 * hy * n1 + nh
        Jyz += p12 + p21 - (hy * n2 + n1 * hz)
        Jzz += 2.0 * p22 - 2.0 * hz * n2 + nh
        N0 += W[i, W_MOMENTUM]
        N1 += W[i, W_MOMENTUM + 1]
        N2 += W[i, W_MOMENTUM + 2]
        P0 += W[i, W_MOMENTUM + 3]
        P1 += W[i, W_MOMENTUM + 4]
        P2 += W[i, W_MOMENTUM + 5]
        s0, s1, s2, s3, s4, s5 = _row6(W, i, W_AXIS)
        d0, d1, d2, d3, d4, d5 = _row6(W, i, W_DAXIS)
        # dI^C/dt psi = [J w + gh x nu; -gh x w] and X psi, at psi = S and psi = dS.
        rate = (0.0, ghx, ghy, ghz, Jxx, Jxy, Jxz, Jyy, Jyz, Jzz)
        ts0, ts1, ts2, ts3, ts4, ts5 = _inertia_times(*rate, s0, s1, s2, s3, s4, s5)
        xs0, xs1, xs2, xs3, xs4, xs5 = _momentum_cross(N0, N1, N2, P0, P1, P2, s0, s1, s2, s3, s4, s5)
        _put6(W, i, W_BETA, ts0 + xs0, ts1 + xs1, ts2 + xs2, ts3 + xs3, ts4 + xs4, ts5 + xs5)
        td0, td1, td2, td3, td4, td5 = _inertia_times(*rate, d0, d1, d2, d3, d4, d5)
        xd0, xd1, xd2, xd3, xd4, xd5 = _momentum_cross(N0, N1, N2, P0, P1, P2, d0, d1, d2, d3, d4, d5)
        _put6(W, i, W_BDS, td0 - xd0, td1 - xd1, td2 - xd2, td3 - xd3, td4 - xd4, td5 - xd5)
        ic0, ic1, ic2, ic3, ic4, ic5 = _inertia_times(*_row10(W, i, W_COMPOSITE), d0, d1, d2, d3, d4, d5)
        _put6(
            W, i, W_KQD,
            ts0 - xs0 + 2.0 * ic0, ts1 - xs1 + 2.0 * ic1, ts2 - xs2 + 2.0 * ic2,
            ts3 - xs3 + 2.0 * ic3, ts4 - xs4 + 2.0 * ic4, ts5 - xs5 + 2.0 * ic5,
        )  # fmt: skip
    # With a: ddS and the links' forces, then from the tip H = S x* F + I^C ddS + B^C dS, with
    # S x* F = [z x F_n + m x F_f; z x F_f] for S = [z; m].
    _link_forces(K, n, qd, a, W)
    F0 = F1 = F2 = F3 = F4 = F5 = 0.0
    for i in range(n - 1, -1, -1):
        f0, f1, f2, f3, f4, f5 = _row6(W, i, W_FORCE)
        F0 += f0
        F1 += f1
        F2 += f2
        F3 += f3
        F4 += f4
        F5 += f5
        s0, s1, s2, s3, s4, s5 = _row6(W, i, W_AXIS)
        ia0, ia1, ia2, ia3, ia4, ia5 = _inertia_times(*_row10(W, i, W_COMPOSITE), *_row6(W, i, W_DDAXIS))
        b0, b1, b2, b3, b4, b5 = _row6(W, i, W_BDS)
        x0, x1, x2 = _cross(s0, s1, s2, F0, F1, F2)
        y0, y1, y2 = _cross(s3, s4, s5, F3, F4, F5)
        t0, t1, t2 = _cross(s0, s1, s2, F3, F4, F5)
        H0, H1, H2 = x0 + y0 + ia0 + b0, x1 + y1 + ia1 + b1, x2 + y2 + ia2 + b2
        _put6(W, i, W_HQ, H0, H1, H2, t0 + ia3 + b3, t1 + ia4 + b4, t2 + ia5 + b5)
    # The pairs: for k <= i, dtau_i/dq_k = alpha_i' ddS_k + beta_i' dS_k and
    # dtau_i/dqd_k = beta_i' S_k + 2 alpha_i' dS_k; for k > i, S_i' H_k and S_i' Kd_k.
    for i in range(n):
        al0, al1, al2, al3, al4, al5 = _row6(W, i, W_ALPHA)
        be0, be1, be2, be3, be4, be5 = _row6(W, i, W_BETA)
        for k in range(i + 1):
            d0, d1, d2, d3, d4, d5 = _row6(W, k, W_DAXIS)
            dq[i, k] = _dot6(al0, al1, al2, al3, al4, al5, *_row6(W, k, W_DDAXIS)) + _dot6(
                be0, be1, be2, be3, be4, be5, d0, d1, d2, d3, d4, d5
            )
            dv[i, k] = _dot6(be0, be1, be2, be3, be4, be5, *_row6(W, k, W_AXIS)) + 2.0 * _dot6(
                al0, al1, al2, al3, al4, al5, d0, d1, d2, d3, d4, d5
            )
        s0, s1, s2, s3, s4, s5 = _row6(W, i, W_AXIS)
        for k in range(i + 1, n):
            dq[i, k] = _dot6(s0, s1, s2, s3, s4, s5, *_row6(W, k, W_HQ))
            dv[i, k] = _dot6(s0, s1, s2, s3, s4, s5, *_row6(W, k, W_KQD))


@njit
def _accel_derivatives(K, n, q, qd, u, W, M, L, a, da_dq, da_dqd, Minv):  # noqa: ANN001, ANN201
    """PinocchioModel.accel_derivatives: a, da/dq, da/dqd (viscous friction in), M^-1 into the outputs."""
    tau = np.empty(n)
    for j in range(n):
        tau[j] = u[j] - K[STRIDE * j + K_FV] * qd[j]
    derivatives(K, n, q, qd, tau, W, M, L, a, da_dq, da_dqd)
    for i in range(n):
        da_dqd[i, i] += K[STRIDE * i + K_FV]
        for j in range(n):
            Minv[i, j] = 1.0 if i == j else 0.0
            da_dq[i, j] = -da_dq[i, j]
            da_dqd[i, j] = -da_dqd[i, j]
    _solve_rows(L, n, da_dq, n)
    _solve_rows(L, n, da_dqd, n)
    _solve_rows(L, n, Minv, n)


@njit
def accel_derivatives(K, n, q, qd, u, a, da_dq, da_dqd, Minv):  # noqa: ANN001, ANN201
    """``(a, da/dq, da/dqd, M^-1)`` of ``a = M^-1 (u - C qd - fv qd - g)`` into the outputs (n,), (n, n) x 3.

    ``da/dqd`` includes the viscous term ``-M^-1 diag(fv)``, as
    :meth:`models.pinocchio_model.PinocchioModel.accel_derivatives` returns it.
    """
    W = np.empty((n, WIDTH))
    M = np.empty((n, n))
    L = np.empty((n, n))
    _accel_derivatives(K, n, q, qd, u, W, M, L, a, da_dq, da_dqd, Minv)


@njit
def jacobians(K, n, T, x, u, A, B):  # noqa: ANN001, ANN201
    """EulerModel.jacobians: ``A = I + T [[0, I], [da/dq, da/dqd]]`` (2n, 2n), ``B = [0; T M^-1]`` (2n, n)."""
    W = np.empty((n, WIDTH))
    M = np.empty((n, n))
    L = np.empty((n, n))
    a = np.empty(n)
    dq = np.empty((n, n))
    dv = np.empty((n, n))
    Minv = np.empty((n, n))
    _accel_derivatives(K, n, x[:n], x[n:], u, W, M, L, a, dq, dv, Minv)
    for i in range(n):
        for j in range(n):
            A[i, j] = 1.0 if i == j else 0.0
            A[i, n + j] = T if i == j else 0.0
            A[n + i, j] = T * dq[i, j]
            A[n + i, n + j] = (1.0 if i == j else 0.0) + T * dv[i, j]
            B[i, j] = 0.0
            B[n + i, j] = T * Minv[i, j]


@njit
def rollout_sens(K, n, T, x, us, v, d, Nu, Y, J):  # noqa: ANN001, ANN201
    """EulerModel.rollout_sens: outputs ``Y`` (N n,) and ``J = dY/dz`` (N n, n Nu) along (11), in place.

    ``us`` (N, n) are the torques over [k+p, k+p+1); the sensitivity ``S = dx/dz`` = [Sq; Sv]
    (2n, n Nu) is zero until sample d, then ``Sq <- Sq + T Sv`` (J's rows) and
    ``Sv <- Sv + T M^-1 (E_p - dtau/dq Sq - (dtau/dqd + diag fv) Sv)``, where E_p has an identity
    in each of the first ``min(p - d, Nu - 1) + 1`` column blocks (the increments acting at
    sample p); ``x <- f(x, u_p) + v``. The derivatives are not evaluated where nothing uses them
    (before d, and at the last sample), :func:`models.fast.chain.aba` gives ``a`` there.
    """
    N = us.shape[0]
    nc = n * Nu
    ncp = (nc + 7) // 8 * 8  # S and R padded with zero columns: whole SIMD vectors in the row loops
    W = np.empty((n, WIDTH))
    M = np.empty((n, n))
    L = np.empty((n, n))
    dq = np.empty((n, n))
    dv = np.empty((n, n))
    R = np.zeros((n, ncp))
    Sq = np.zeros((n, ncp))
    Sv = np.zeros((n, ncp))
    q = x[:n].copy()
    qd = x[n:].copy()
    tau = np.empty(n)
    a = np.empty(n)
    for p in range(N):
        for j in range(n):
            tau[j] = us[p, j] - K[STRIDE * j + K_FV] * qd[j]
        row = p * n
        if p < d or p == N - 1:
            aba(K, n, q, qd, tau, a, W)
        else:
            derivatives(K, n, q, qd, tau, W, M, L, a, dq, dv)
            n_act = n * (min(p - d, Nu - 1) + 1)
            for i in range(n):
                dv[i, i] += K[STRIDE * i + K_FV]
            for i in range(n):
                for c in range(ncp):
                    R[i, c] = 0.0
                for c in range(i, n_act, n):
                    R[i, c] = 1.0
                for k in range(n):
                    dqk = dq[i, k]
                    dvk = dv[i, k]
                    for c in range(ncp):
                        R[i, c] -= dqk * Sq[k, c] + dvk * Sv[k, c]
            _solve_rows(L, n, R, ncp)
        if p >= d:
            for i in range(n):
                for c in range(ncp):
                    Sq[i, c] += T * Sv[i, c]
                for c in range(nc):
                    J[row + i, c] = Sq[i, c]
                if p < N - 1:
                    for c in range(ncp):
                        Sv[i, c] += T * R[i, c]
        else:
            for i in range(n):
                for c in range(nc):
                    J[row + i, c] = 0.0
        for j in range(n):
            q[j] = q[j] + T * qd[j] + v[j]
            qd[j] = qd[j] + T * a[j] + v[n + j]
            Y[row + j] = q[j]


def warm_up() -> None:
    """Compile (or load) this module's kernels for float64 arrays (a one-joint chain)."""
    from models.fast.chain import unit_chain

    K = unit_chain()
    x, u, v = np.zeros(2), np.zeros(1), np.zeros(2)
    m1 = np.empty((1, 1))
    accel_derivatives(K, 1, x[:1], x[1:], u, np.empty(1), m1, m1.copy(), m1.copy())
    jacobians(K, 1, 0.001, x, u, np.empty((2, 2)), np.empty((2, 1)))
    rollout_sens(K, 1, 0.001, x, np.zeros((3, 1)), v, 0, 2, np.empty(3), np.empty((3, 2)))
