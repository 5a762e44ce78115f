"""The MPC's prediction kernels: v(k) (9), the reference (39), the free trajectory (13)-(14), the
linearisation (19)-(20) with the delay (32), the dynamic matrix (21)-(22) by (29), and the nonlinear
rollouts of MPC-NO (11)-(12).

Every kernel works on a controller's :class:`controllers.mpc.workspace.Workspace` arrays ``F``, ``I``
and the model's constants ``P`` (:mod:`models.fast.model`: the EDDM or a serial chain). With a
computational delay of ``d`` samples the torques acting over ``[k+p, k+p+1)`` for ``p < d`` are those
already committed (the torque history, ASSUMPTIONS.md §4).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.mpc.workspace import (
    F_AAUG,
    F_BAUG,
    F_CHOL,
    F_E,
    F_FLAT,
    F_G,
    F_HIST,
    F_K1,
    F_LAM,
    F_M,
    F_MTPSI,
    F_PC,
    F_PN,
    F_PSI,
    F_S,
    F_SCAL,
    F_TPOW,
    F_US,
    F_V,
    F_VF,
    F_X,
    F_XPREV,
    F_Y0,
    F_YREF,
    I_D,
    I_DIST,
    I_HAS_PREV,
    I_K,
    I_K1,
    I_LIN_DONE,
    I_LIN_K,
    I_N,
    I_NJ,
    I_NU,
    I_SMOOTH,
    I_TREF,
    I_WIDTH,
    SCAL_SMOOTH,
    field,
)  # fmt: skip
from controllers.mpc.cost import hessian
from models.fast import njit
from models.fast.linalg import chol_solve_vec, cholesky
from models.fast.model import f_into, free_into, jacobians_into, predict_into, sens_into


@njit
def inputs(hist, d, N, Nu, z, us):  # noqa: ANN001, ANN201
    """The torques over [k+p, k+p+1), p = 0..N-1, for the increments z (n Nu,) into ``us`` (N, n):
    the committed ones (``hist`` (d + 1, n): acted, committed..., u(k-1)), then
    ``u(k+i|k) = u(k-1) + sum_{j<=i} z_j``, held after Nu."""
    n = hist.shape[1]
    c = np.empty(n)
    for j in range(n):
        c[j] = hist[d, j]
    for p in range(N):
        if p < d:
            for j in range(n):
                us[p, j] = hist[p + 1, j]
        else:
            i = p - d
            if i < Nu:
                for j in range(n):
                    c[j] += z[n * i + j]
            for j in range(n):
                us[p, j] = c[j]


@njit
def prepare(P, T, F, I, x_in, refq):  # noqa: ANN001, ANN201
    """x(k), v(k) of (9) (optionally smoothed, zero at the first sample) and the reference window
    ``refq`` (N + 1, n) as Yref (25), or the internal reference (39) when T_ref is set."""
    n, N, d = I[I_NJ], I[I_N], I[I_D]
    nx = 2 * n
    x = field(F, I, F_X)
    v = field(F, I, F_V)
    xprev = field(F, I, F_XPREV)
    vf = field(F, I, F_VF)
    hist = field(F, I, F_HIST).reshape((d + 1, n))
    for i in range(nx):
        x[i] = x_in[i]
    if I[I_HAS_PREV] and I[I_DIST]:
        fx = np.empty(nx)
        f_into(P, n, T, xprev, hist[0], fx)
        for i in range(nx):
            v[i] = x[i] - fx[i]
        if I[I_SMOOTH]:
            s = field(F, I, F_SCAL)[SCAL_SMOOTH]
            for i in range(nx):
                v[i] = s * vf[i] + (1.0 - s) * v[i]
                vf[i] = v[i]
    else:
        for i in range(nx):
            v[i] = 0.0
    for i in range(nx):
        xprev[i] = x[i]
    I[I_HAS_PREV] = 1
    Yref = field(F, I, F_YREF)
    if I[I_TREF]:
        tpow = field(F, I, F_TPOW)
        for p in range(N):
            for j in range(n):
                r0 = refq[0, j]
                Yref[p * n + j] = r0 + tpow[p] * (x[j] - r0)
    else:
        for p in range(N):
            for j in range(n):
                Yref[p * n + j] = refq[p + 1, j]


@njit
def free(P, T, F, I):  # noqa: ANN001, ANN201
    """The free trajectory Y0 (13)-(14) from U0 = (the committed torques, then u(k-1) held), and
    e = Yref - Y0."""
    n, N, d = I[I_NJ], I[I_N], I[I_D]
    nx = 2 * n
    x = field(F, I, F_X)
    v = field(F, I, F_V)
    hist = field(F, I, F_HIST).reshape((d + 1, n))
    Y0 = field(F, I, F_Y0)
    if d <= 1:  # for d = 1 the one committed torque is u(k-1) itself
        free_into(P, n, T, x, hist[d], v, N, Y0, 0)
    else:
        xs = x.copy()
        fx = np.empty(nx)
        for p in range(d - 1):
            f_into(P, n, T, xs, hist[p + 1], fx)
            for i in range(nx):
                xs[i] = fx[i] + v[i]
            for j in range(n):
                Y0[n * p + j] = xs[j]
        free_into(P, n, T, xs, hist[d], v, N - d + 1, Y0, n * (d - 1))
    Yref = field(F, I, F_YREF)
    e = field(F, I, F_E)
    for i in range(n * N):
        e[i] = Yref[i] - Y0[i]


# -- the linearisation and the dynamic matrix -------------------------------------------------------------
@njit
def step_response(A, B, nxa, n, N, Pc, Pn, flat):  # noqa: ANN001, ANN201
    """(29): ``P_1 = B``, ``P_i = B + A P_(i-1)``; ``flat[(i-1) n + r, c] = P_i[r, c]`` for the first n rows.

    When the first n rows of A are the Euler model's ``[I, T I, 0]`` (exactly), their products are
    formed from those two entries only: the same sums, term for term, as the dense loop (the skipped
    terms are exact zeros), in half the work. ``B``, ``Pc`` and ``Pn`` may have ``w >= n`` columns,
    the ones past n zero (whole SIMD vectors for 7 joints); each column is computed on its own.
    """
    w = Pc.shape[1]
    euler = nxa >= 2 * n
    for r in range(n):
        for k in range(nxa):
            want = 1.0 if k == r else (A[r, n + r] if k == n + r else 0.0)
            if A[r, k] != want:
                euler = False
    for r in range(nxa):
        for c in range(w):
            Pc[r, c] = B[r, c]
    for i in range(N):
        if i > 0:
            r0 = 0
            if euler:
                for r in range(n):
                    t = A[r, n + r]
                    for c in range(w):
                        Pn[r, c] = B[r, c] + Pc[r, c] + t * Pc[n + r, c]
                r0 = n
            for r in range(r0, nxa):  # each entry summed over k in order; the c loop vectorises
                for c in range(w):
                    Pn[r, c] = B[r, c]
                for k in range(nxa):
                    ark = A[r, k]
                    for c in range(w):
                        Pn[r, c] += ark * Pc[k, c]
            for r in range(nxa):
                for c in range(w):
                    Pc[r, c] = Pn[r, c]
        for r in range(n):
            for c in range(n):
                flat[i * n + r, c] = Pc[r, c]


@njit
def augment(A, B, nx, n, d, Aa, Ba):  # noqa: ANN001, ANN201
    """The delay-augmented model (32): ``Aa`` (nx + n d square) and ``Ba`` (nx + n d, >= n columns;
    the ones past n are left as they are)."""
    nxa = nx + n * d
    for r in range(nxa):
        for c in range(nxa):
            Aa[r, c] = 0.0
        for c in range(n):
            Ba[r, c] = 0.0
    for r in range(nx):
        for c in range(nx):
            Aa[r, c] = A[r, c]
    if d == 0:
        for r in range(nx):
            for c in range(n):
                Ba[r, c] = B[r, c]
        return
    for r in range(nx):
        for c in range(n):
            Aa[r, nx + c] = B[r, c]
    for i in range(d - 1):
        r0 = nx + n * i
        for c in range(n):
            Aa[r0 + c, r0 + n + c] = 1.0
    for c in range(n):
        Ba[nxa - n + c, c] = 1.0


@njit
def condense(flat, n, N, Nu, psi, lam, k1, M, G, MtPsi, K1, Lc):  # noqa: ANN001, ANN201
    """M (21) from the step-response blocks, ``MtPsi = (M Psi)'``, ``G = M' Psi M + Lam`` and (k1) the
    first n rows K1 of (30)."""
    nN = n * N
    nv = n * Nu
    for r in range(nN):
        for c in range(nv):
            M[r, c] = 0.0
    for j in range(Nu):
        for r in range(n * j, nN):
            for c in range(n):
                M[r, n * j + c] = flat[r - n * j, c]
    for c in range(nv):
        for r in range(nN):
            MtPsi[c, r] = M[r, c] * psi[r]
    hessian(M, n, psi, lam, G)
    if k1:
        if not cholesky(G, nv, Lc):
            for r in range(n):
                for c in range(nN):
                    K1[r, c] = math.nan
            return
        # K1 = first n rows of G^-1 M' Psi, one column of M' Psi at a time.
        col = np.empty(nv)
        sol = np.empty(nv)
        for c in range(nN):
            for a in range(nv):
                col[a] = MtPsi[a, c]
            chol_solve_vec(Lc, nv, col, sol)
            for r in range(n):
                K1[r, c] = sol[r]


@njit
def linearise(P, T, F, I):  # noqa: ANN001, ANN201
    """A, B (19)-(20) at (x(k), the torque acting now), augmented by the delay (32), then M (21), G, M' Psi
    and K1 (when the controller uses it) into F."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nx = 2 * n
    nxa = nx + n * d
    x = field(F, I, F_X)
    hist = field(F, I, F_HIST).reshape((d + 1, n))
    w = I[I_WIDTH]
    Aa = field(F, I, F_AAUG).reshape((nxa, nxa))
    Ba = field(F, I, F_BAUG).reshape((nxa, w))
    A = np.empty((nx, nx))
    B = np.empty((nx, n))
    jacobians_into(P, n, T, x, hist[1 if d else 0], A, B)
    augment(A, B, nx, n, d, Aa, Ba)
    flat = field(F, I, F_FLAT).reshape((n * N, n))
    step_response(
        Aa, Ba, nxa, n, N, field(F, I, F_PC).reshape((nxa, w)), field(F, I, F_PN).reshape((nxa, w)), flat
    )
    nv = n * Nu
    condense(
        flat, n, N, Nu, field(F, I, F_PSI), field(F, I, F_LAM), I[I_K1],
        field(F, I, F_M).reshape((n * N, nv)), field(F, I, F_G).reshape((nv, nv)),
        field(F, I, F_MTPSI).reshape((nv, n * N)), field(F, I, F_K1).reshape((n, n * N)),
        field(F, I, F_CHOL).reshape((nv, nv)),
    )  # fmt: skip
    I[I_LIN_K] = I[I_K]
    I[I_LIN_DONE] = 1


# -- the nonlinear rollouts of MPC-NO ----------------------------------------------------------------------
@njit
def outputs(P, T, F, I, z, Y):  # noqa: ANN001, ANN201
    """The nonlinear prediction (11)-(12) at the increments z: Y (nN,)."""
    N, n, d, Nu = I[I_N], I[I_NJ], I[I_D], I[I_NU]
    us = field(F, I, F_US).reshape((N, n))
    inputs(field(F, I, F_HIST).reshape((d + 1, n)), d, N, Nu, z, us)
    predict_into(P, n, T, field(F, I, F_X), us, field(F, I, F_V), min(N, d + Nu - 1), Y)


@njit
def outputs_sens(P, T, F, I, z, Y, J):  # noqa: ANN001, ANN201
    """Y (nN,) and its exact sensitivity J = dY/dz (nN, n Nu) along the predicted trajectory (11)."""
    N, n, d, Nu = I[I_N], I[I_NJ], I[I_D], I[I_NU]
    us = field(F, I, F_US).reshape((N, n))
    inputs(field(F, I, F_HIST).reshape((d + 1, n)), d, N, Nu, z, us)
    sens_into(P, n, T, field(F, I, F_X), us, field(F, I, F_V), d, Nu, Y, J, field(F, I, F_S))
