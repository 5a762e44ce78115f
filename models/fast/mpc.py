"""Compiled kernels of the MPC (§2): dynamic matrix (21)-(22)/(29), condensed QP (23), fused per-sample steps.

Two levels, each equal to the readable reference of :mod:`controllers.mpc`:

- building blocks on explicit arrays: :func:`condense` (the augmented step response (29) with
  the delay (32), ``M``, ``G = M' Psi M + Lam``, ``M' Psi``, ``K1`` of (30)), used for any arm;
- :func:`mpc_step`, one call per sample for any arm (:mod:`models.fast.model`): v(k) of (9), the reference (or the
  internal reference (39)), the free trajectory (13)-(14), the linearisation when due, and
  (by ``mode``) MPC-NPLa (24)/(31) with trimming, MPC-NPLn's QP (23) or MPC-NO's Gauss-Newton
  SQP, both with the compiled Goldfarb-Idnani solver, then the torque history. The phases are
  timed inside (CLOCK_MONOTONIC). A failed optimiser returns a failure code before touching the
  history, and :mod:`controllers.mpc.compiled` runs the rest of the fallback chain in Python.

The fused kernel's data travel in two packed arrays, a float64 workspace ``F`` (the model's
parameters and period too) and an int64 array ``I`` (sizes, flags, state, outputs, and the offsets
of every field of ``F``), built by :class:`FusedLayout`: a call of :func:`mpc_step` takes the model's constants, them,
the state, the reference window and the array it fills with the torque and the prediction (each
array argument costs numba about 0.05 us to unbox, more on a busy core), and returns the rest of
the step's record by value. Field names follow :mod:`controllers.mpc.problem` and
:mod:`controllers.mpc.prediction`.
"""

from __future__ import annotations

import math

import numpy as np

from models.fast import njit, now_ns
from models.fast.linalg import chol_solve_vec, cholesky
from models.fast.model import f_into, free_into, jacobians_into, predict_into, sens_into
from models.fast.qp import check_answer, gi_solve, strictly_inside

# -- modes, statuses, failure codes -------------------------------------------------------------------
MODE_PREPARE = 0
"""v(k), the reference, and (for NPL controllers) the free trajectory and the linearisation; no optimiser."""
MODE_NPLA = 1
MODE_NPLN = 2
MODE_NO = 3
MODE_NPLN_EXT = 4
"""MPC-NPLn with a Python QP backend (proxsuite, daqp, qpsolvers'): the kernel stops with the QP (23)
assembled in place (code QP_READY), the backend solves it, :func:`npln_finish` goes on from its answer."""
QP_READY = 1
STATUSES = ("unconstrained", "trimmed", "ok", "max_iter", "linesearch")
"""Optimiser status names by code (those of :mod:`controllers.mpc.npl` and :mod:`controllers.mpc.no`)."""
ST_UNCONSTRAINED, ST_TRIMMED, ST_OK, ST_MAX_ITER, ST_LINESEARCH = range(5)
FAIL_NONE = 0
FAIL_QP = 10
"""10 + gi_solve status: the solver failed."""
FAIL_CHECK = 20
"""20 + check_answer code: the answer failed Layout.check_answer's test."""
FAIL_NONFINITE = 30
"""The optimiser's torque is not finite."""
FAIL_EXT = 40
"""The Python QP backend of MODE_NPLN_EXT raised (its message goes with it)."""
ACTIVE_KINDS = ("u_max", "u_min", "du", "y_max", "y_min")
"""Active-constraint codes are kind * n + joint, in the order Layout.active / solve_npla name them."""

# -- I: sizes and flags (set once), state, outputs, then field offsets ----------------------------------
I_N, I_NU, I_NJ, I_D, I_NRLIN, I_K1, I_DIST, I_TREF, I_MODE, I_USES_NPL = range(10)
I_ROWS_MAX, I_ROWS_MIN, I_HAS_DU, I_NQ, I_NIN, I_MAX_ITER, I_WARM, I_SMOOTH = range(10, 18)
I_HAS_PREV, I_K, I_LIN_K, I_HAS_PLAN = range(18, 22)
I_STATUS, I_ITERS, I_NACT, I_T_FREE, I_T_LIN, I_T_OPT, I_FAIL, I_NPLAN, I_LIN_DONE = range(22, 31)
I_ACT_KEY = 31
"""The active set as bits (one per code; the order of the names follows the optimiser, fixed per mode)."""
I_CLOCK = 32  # two int64 of clock scratch
I_INTERIOR = 34
"""MODE_NPLN_EXT: 1 to try the unconstrained minimiser before handing the QP to Python (the compiled
proxsuite backend's interior answer, :meth:`controllers.qp.ProxsuiteDense._interior`)."""
I_QP_DONE = 35
"""MODE_NPLN_EXT: 1 when this sample's QP was answered here (interior), 0 when it waits for Python."""
I_WIDTH = 36
"""Columns of the step response's scratch (``baug``, ``pc``, ``pn``): n, or n padded to whole 4-wide
vectors for n > 4 (the padding columns stay zero; each column is computed on its own)."""
I_ACT = 40  # active-constraint codes, up to 5 n of them
FIELDS = (
    # constants
    "psi",
    "lam",
    "umax",
    "du",
    "tpow",
    "ymax",
    "ymin",
    "scal",
    # state
    "xprev",
    "vf",
    "hist",
    "histp",
    # this sample
    "x",
    "v",
    "yref",
    "y0",
    "e",
    # linearisation
    "M",
    "G",
    "mtpsi",
    "K1",
    # outputs
    "u",
    "plan",
    "pred",
    # scratch: step response, solves
    "aaug",
    "baug",
    "pc",
    "pn",
    "flat",
    "chol",
    "bvec",
    "dd",
    # QP (23), built once (Layout's arrays), only its vectors refreshed
    "hqp",
    "gqp",
    "cqp",
    "lqp",
    "uqp",
    "lb",
    "ub",
    "lbt",
    "ubt",
    "ctol",
    "qx",
    "chk",
    # SQP
    "Y",
    "J",
    "z",
    "ylin",
    "zq",
    "dirn",
    "zt",
    "yt",
    "r",
    "S",
    "us",
    # interior QP answers (MODE_NPLN_EXT)
    "hch",
    "gneg",
)
SCAL_SMOOTH, SCAL_RHO, SCAL_TOL, SCAL_COST, SCAL_T, SCAL_MARGIN = range(6)
"""Slots of the field ``scal``: v(k)'s smoothing, the slack penalty, the SQP tolerance, the last cost, the
period Tc [s] of the Euler model, the interior answer's margin (controllers.qp.INTERIOR_MARGIN)."""
I_OFF = 40 + 5 * 64
"""Offsets of FIELDS in F start here (I[I_OFF + i] .. I[I_OFF + i + 1])."""
(
    F_PSI,
    F_LAM,
    F_UMAX,
    F_DU,
    F_TPOW,
    F_YMAX,
    F_YMIN,
    F_SCAL,
    F_XPREV,
    F_VF,
    F_HIST,
    F_HISTP,
    F_X,
    F_V,
    F_YREF,
    F_Y0,
    F_E,
    F_M,
    F_G,
    F_MTPSI,
    F_K1,
    F_U,
    F_PLAN,
    F_PRED,
    F_AAUG,
    F_BAUG,
    F_PC,
    F_PN,
    F_FLAT,
    F_CHOL,
    F_BVEC,
    F_DD,
    F_HQP,
    F_GQP,
    F_CQP,
    F_LQP,
    F_UQP,
    F_LB,
    F_UB,
    F_LBT,
    F_UBT,
    F_CTOL,
    F_QX,
    F_CHK,
    F_Y,
    F_J,
    F_Z,
    F_YLIN,
    F_ZQ,
    F_DIRN,
    F_ZT,
    F_YT,
    F_R,
    F_S,
    F_US,
    F_HCH,
    F_GNEG,
) = range(len(FIELDS))


@njit
def _f(F, I, field):  # noqa: ANN001, ANN201
    """The 1-D view of one field of F."""
    return F[I[I_OFF + field] : I[I_OFF + field + 1]]


# -- building blocks ----------------------------------------------------------------------------------
@njit
def _step_response(A, B, nxa, n, N, Pc, Pn, flat):  # noqa: ANN001, ANN201
    """(29): ``P_1 = B``, ``P_i = B + A P_(i-1)``; ``flat[(i-1) n + r, c] = P_i[r, c]`` for the first n rows.

    When the first n rows of A are the Euler model's ``[I, T I, 0]`` (exactly), their products
    are formed from those two entries only: the same sums, term for term, as the dense loop
    (the skipped terms are exact zeros), in half the work. ``B``, ``Pc`` and ``Pn`` may have
    ``w >= n`` columns, the ones past n zero (``condense`` pads 7 joints to 8 so that the inner
    loops run on whole SIMD vectors); each column is computed on its own, so the padding does not
    change the others.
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
def _augment(A, B, nx, n, d, Aa, Ba):  # noqa: ANN001, ANN201
    """augment_delay (32) into ``Aa`` (nx + n d square) and ``Ba`` (nx + n d, n)."""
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
def _condense(flat, n, N, Nu, psi, lam, k1, M, G, MtPsi, K1, Lc):  # noqa: ANN001, ANN201
    """M (21) from the step-response blocks, ``MtPsi = (M Psi)'``, ``G = M' Psi M + Lam`` and (k1) ``K1``."""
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
    # G is symmetric: its lower triangle, each entry summed over the rows r in order (from column a's
    # first block on: the rows above are exact zeros), mirrored. The rows are the outer loop, so the
    # inner loop updates independent entries G[a, 0..a] instead of one running sum per entry (that
    # is latency-bound: half the speed for a 7-joint arm); the terms and their order are the same.
    for a in range(nv):
        for b in range(a + 1):
            G[a, b] = 0.0
    for r in range(nN):
        pr = psi[r]
        Mr = M[r]
        for a in range(min(nv, n * (r // n + 1))):
            ma = Mr[a]
            Ga = G[a]
            for b in range(a + 1):
                Ga[b] += ma * (Mr[b] * pr)
    for a in range(nv):
        for b in range(a):
            G[b, a] = G[a, b]
        G[a, a] += lam[a]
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
def condense(A, B, d, N, Nu, psi, lam, k1, M, G, MtPsi, K1):  # noqa: ANN001, ANN201
    """Prediction.linearise from A (nx, nx), B (nx, n) of any arm: M, G, MtPsi and (k1) K1 in place."""
    nx, n = B.shape
    nxa = nx + n * d
    w = n if n <= 4 else 4 * ((n + 3) // 4)  # columns padded to whole 4-wide vectors
    Pc = np.empty((nxa, w))
    Pn = np.empty((nxa, w))
    Bw = np.zeros((nxa, w))
    flat = np.empty((n * N, n))
    if d == 0:
        Bw[:, :n] = B
        _step_response(A, Bw, nxa, n, N, Pc, Pn, flat)
    else:
        Aa = np.empty((nxa, nxa))
        Ba = np.empty((nxa, n))
        _augment(A, B, nx, n, d, Aa, Ba)
        Bw[:, :n] = Ba
        _step_response(Aa, Bw, nxa, n, N, Pc, Pn, flat)
    Lc = np.zeros((n * Nu, n * Nu))
    _condense(flat, n, N, Nu, psi, lam, k1, M, G, MtPsi, K1, Lc)


# -- the fused EDDM step ------------------------------------------------------------------------------
@njit
def _inputs(hist, d, N, Nu, z, us):  # noqa: ANN001, ANN201
    """Prediction.inputs: torques over [k+p, k+p+1), p = 0..N-1, for increments z into ``us`` (N, n).

    ``hist`` (d + 1, n): the torque history (acted, committed..., u(k-1)).
    """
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
def merit_lim(psi, lam, ymax, ymin, has_max, has_min, rho, n, Yref, Y, z):  # noqa: ANN001, ANN201
    """Layout.merit: cost (7) plus the soft-limit penalty rho (sum(eps) + sum(eps^2)) of the output limits."""
    nN = Y.shape[0]
    N = nN // n
    s1 = 0.0
    for i in range(nN):
        r = Yref[i] - Y[i]
        s1 += r * (psi[i] * r)
    s2 = 0.0
    for i in range(z.shape[0]):
        s2 += z[i] * (lam[i] * z[i])
    phi = s1 + s2
    for which in range(2):
        if which == 0 and has_max:
            lim = ymax
            sign = 1.0
        elif which == 1 and has_min:
            lim = ymin
            sign = -1.0
        else:
            continue
        for j in range(n):
            mx = -math.inf
            for p in range(N):
                g = sign * (Y[p * n + j] - lim[j])
                if g > mx:
                    mx = g
            viol = mx if mx > 0.0 else 0.0
            phi += rho * (viol + viol * viol)
    return phi


@njit
def _merit(F, I, Yref, Y, z):  # noqa: ANN001, ANN201
    return merit_lim(
        _f(F, I, F_PSI),
        _f(F, I, F_LAM),
        _f(F, I, F_YMAX),
        _f(F, I, F_YMIN),
        I[I_ROWS_MAX] >= 0,
        I[I_ROWS_MIN] >= 0,
        _f(F, I, F_SCAL)[SCAL_RHO],
        I[I_NJ],
        Yref,
        Y,
        z,
    )


@njit
def active_lim(umax, du, has_du, ymax, ymin, has_max, has_min, Nu, up, dU, Y, out):  # noqa: ANN001, ANN201
    """Layout.active: the codes (kind * n + joint, ACTIVE_KINDS) of the active constraints into ``out``;
    their count."""
    n = umax.shape[0]
    N = Y.shape[0] // n
    na = 0
    for j in range(n):
        tol = 1e-7 * (1.0 + umax[j])
        hi = False
        lo = False
        cum = 0.0
        for i in range(Nu):
            cum += dU[n * i + j]
            c = up[j] + cum
            if c >= umax[j] - tol:
                hi = True
            if c <= -umax[j] + tol:
                lo = True
        if hi:
            out[na] = 0 * n + j
            na += 1
        if lo:
            out[na] = 1 * n + j
            na += 1
    if has_du:
        for j in range(n):
            tol = 1e-7 * (1.0 + du[j])
            for i in range(Nu):
                if abs(dU[n * i + j]) >= du[j] - tol:
                    out[na] = 2 * n + j
                    na += 1
                    break
    for which in range(2):
        if which == 0 and has_max:
            lim = ymax
            sign = 1.0
        elif which == 1 and has_min:
            lim = ymin
            sign = -1.0
        else:
            continue
        for j in range(n):
            tol = 1e-7 * (1.0 + abs(lim[j]))
            for p in range(N):
                if sign * (Y[p * n + j] - lim[j]) >= -tol:
                    out[na] = (3 + which) * n + j
                    na += 1
                    break
    return na


@njit
def _active(F, I, up, dU, Y):  # noqa: ANN001, ANN201
    I[I_NACT] = active_lim(
        _f(F, I, F_UMAX),
        _f(F, I, F_DU),
        I[I_HAS_DU],
        _f(F, I, F_YMAX),
        _f(F, I, F_YMIN),
        I[I_ROWS_MAX] >= 0,
        I[I_ROWS_MIN] >= 0,
        I[I_NU],
        up,
        dU,
        Y,
        I[I_ACT:],
    )


@njit
def npl_gradient(MtPsi, e, b):  # noqa: ANN001, ANN201
    """``b = M' Psi e`` of the QP (23), each entry summed over the rows in order."""
    nv, nN = MtPsi.shape
    for a in range(nv):
        s = 0.0
        for r in range(nN):
            s += MtPsi[a, r] * e[r]
        b[a] = s


@njit
def qp_data(Gm, bvec, up, umax, Mm, Y0, ymax, ymin, rmax, rmin, H, g, C, lo, hi):  # noqa: ANN001, ANN201
    """Layout.qp_solve's data around Y0: ``H[:nv, :nv] = G``, ``g[:nv] = -b``, the torque rows' bounds
    ``-u_max - u(k-1) <= L dU <= u_max - u(k-1)`` and, from row ``rmax`` (``rmin``; -1: none), the
    soft output rows ``M dU - eps <= y_max - Y0`` (``M dU + eps >= y_min - Y0``); ``up``, ``umax``,
    ``ymax`` and ``ymin`` per joint."""
    n = up.shape[0]
    nv = Gm.shape[0]
    nN = Mm.shape[0]
    for a in range(nv):
        for b in range(nv):
            H[a, b] = Gm[a, b]
        g[a] = -bvec[a]
    for i in range(nv // n):
        for j in range(n):
            lo[n * i + j] = -umax[j] - up[j]
            hi[n * i + j] = umax[j] - up[j]
    if rmax >= 0:
        for r in range(nN):
            for c in range(nv):
                C[rmax + r, c] = Mm[r, c]
            hi[rmax + r] = ymax[r % n] - Y0[r]
    if rmin >= 0:
        for r in range(nN):
            for c in range(nv):
                C[rmin + r, c] = Mm[r, c]
            lo[rmin + r] = ymin[r % n] - Y0[r]


@njit
def npl_outputs(Mm, x, Y0, Yref, psi, lam, pred):  # noqa: ANN001, ANN201
    """``pred = Y0 + M dU`` for the first ``nv`` entries of ``x`` (dU), and the cost (7)
    ``r' Psi r + dU' Lam dU`` of ``r = Yref - pred`` (the slack penalty is the caller's)."""
    nN, nv = Mm.shape
    s1 = 0.0
    for r in range(nN):
        s = 0.0
        for c in range(nv):
            s += Mm[r, c] * x[c]
        pred[r] = Y0[r] + s
        rr = Yref[r] - pred[r]
        s1 += rr * (psi[r] * rr)
    s2 = 0.0
    for c in range(nv):
        s2 += x[c] * (lam[c] * x[c])
    return s1 + s2


@njit
def _qp(F, I, Gm, bvec, Mm, Y0):  # noqa: ANN001, ANN201
    """Layout.qp_solve with gi_solve: the QP answer into F's qx; returns 0 or a failure code."""
    n, d = I[I_NJ], I[I_D]
    nq, n_in = I[I_NQ], I[I_NIN]
    H = _f(F, I, F_HQP).reshape((nq, nq))
    g = _f(F, I, F_GQP)
    C = _f(F, I, F_CQP).reshape((n_in, nq))
    lo = _f(F, I, F_LQP)
    hi = _f(F, I, F_UQP)
    up = _f(F, I, F_HIST)[n * d : n * d + n]
    qp_data(
        Gm, bvec, up, _f(F, I, F_UMAX), Mm, Y0, _f(F, I, F_YMAX), _f(F, I, F_YMIN),
        I[I_ROWS_MAX], I[I_ROWS_MIN], H, g, C, lo, hi,
    )  # fmt: skip
    if I[I_MODE] == MODE_NPLN_EXT:  # the QP is assembled; a Python backend solves it, unless
        I[I_QP_DONE] = 0  # its unconstrained minimiser is strictly feasible (then that is the answer)
        if I[I_INTERIOR] != 0 and _interior(F, I, H, g, C, lo, hi):
            I[I_QP_DONE] = 1
            I[I_ITERS] = 0
            return _qp_check(F, I)
        return 0
    x = _f(F, I, F_QX)
    status, iters = gi_solve(H, g, C, lo, hi, _f(F, I, F_LB), _f(F, I, F_UB), x)
    I[I_ITERS] = iters
    if status != 0:
        return FAIL_QP + status
    return _qp_check(F, I)


@njit
def _interior(F, I, H, g, C, lo, hi):  # noqa: ANN001, ANN201
    """The unconstrained minimiser ``-H^-1 g`` into qx (by Cholesky); whether it misses every finite bound
    b by more than ``scal[SCAL_MARGIN] (1 + |b|)`` (then it is the QP's solution).

    :meth:`controllers.qp.ProxsuiteDense._interior` in the QP's own units, by another factorisation:
    the same point up to rounding, the same test up to the scaling of the margin.
    """
    nq = I[I_NQ]
    L = _f(F, I, F_HCH).reshape((nq, nq))
    if not cholesky(H, nq, L):
        return False
    rhs = _f(F, I, F_GNEG)
    for i in range(nq):
        rhs[i] = -g[i]
    x = _f(F, I, F_QX)
    chol_solve_vec(L, nq, rhs, x)
    margin = _f(F, I, F_SCAL)[SCAL_MARGIN]
    return strictly_inside(C, lo, hi, _f(F, I, F_LB), _f(F, I, F_UB), x, margin)


@njit
def _qp_check(F, I):  # noqa: ANN001, ANN201
    """Layout.check_answer on F's QP and its answer qx: 0 or FAIL_CHECK + code."""
    n, N, nv = I[I_NJ], I[I_N], I[I_NJ] * I[I_NU]
    nq, n_in = I[I_NQ], I[I_NIN]
    code = check_answer(
        _f(F, I, F_QX),
        _f(F, I, F_HQP).reshape((nq, nq)),
        _f(F, I, F_GQP),
        _f(F, I, F_CQP).reshape((n_in, nq)),
        _f(F, I, F_LQP),
        _f(F, I, F_UQP),
        _f(F, I, F_LB),
        _f(F, I, F_UB),
        _f(F, I, F_LBT),
        _f(F, I, F_UBT),
        _f(F, I, F_CTOL),
        I[I_ROWS_MAX],
        I[I_ROWS_MIN],
        nv,
        N,
        n,
        _f(F, I, F_CHK),
    )
    if code != 0:
        return FAIL_CHECK + code
    return 0


@njit
def _linearise(P, T, F, I):  # noqa: ANN001, ANN201
    """Prediction.linearise at (x(k), torque acting now): M, G, MtPsi, K1 into F."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nx = 2 * n
    nxa = nx + n * d
    x = _f(F, I, F_X)
    hist = _f(F, I, F_HIST).reshape((d + 1, n))
    row = 1 if d else 0
    w = I[I_WIDTH]
    Aa = _f(F, I, F_AAUG).reshape((nxa, nxa))
    Ba = _f(F, I, F_BAUG).reshape((nxa, w))
    A = np.empty((nx, nx))
    B = np.empty((nx, n))
    jacobians_into(P, n, T, x, hist[row], A, B)
    _augment(A, B, nx, n, d, Aa, Ba)
    flat = _f(F, I, F_FLAT).reshape((n * N, n))
    _step_response(
        Aa, Ba, nxa, n, N, _f(F, I, F_PC).reshape((nxa, w)), _f(F, I, F_PN).reshape((nxa, w)), flat
    )
    nv = n * Nu
    _condense(
        flat,
        n,
        N,
        Nu,
        _f(F, I, F_PSI),
        _f(F, I, F_LAM),
        I[I_K1],
        _f(F, I, F_M).reshape((n * N, nv)),
        _f(F, I, F_G).reshape((nv, nv)),
        _f(F, I, F_MTPSI).reshape((nv, n * N)),
        _f(F, I, F_K1).reshape((n, n * N)),
        _f(F, I, F_CHOL).reshape((nv, nv)),
    )
    I[I_LIN_K] = I[I_K]
    I[I_LIN_DONE] = 1


@njit
def _npla(F, I):  # noqa: ANN001, ANN201
    """solve_npla: du(k) by K1 (31) or the solve of (24), trimmed as in Fig. 1; u, plan, pred, cost."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    e = _f(F, I, F_E)
    du = _f(F, I, F_DD)
    if I[I_K1]:
        K1 = _f(F, I, F_K1).reshape((n, nN))
        for j in range(n):
            s = 0.0
            for r in range(nN):
                s += K1[j, r] * e[r]
            du[j] = s
    else:
        Gm = _f(F, I, F_G).reshape((nv, nv))
        MtPsi = _f(F, I, F_MTPSI).reshape((nv, nN))
        b = _f(F, I, F_BVEC)
        for a in range(nv):
            s = 0.0
            for r in range(nN):
                s += MtPsi[a, r] * e[r]
            b[a] = s
        Lc = _f(F, I, F_CHOL).reshape((nv, nv))
        sol = np.empty(nv)
        if not cholesky(Gm, nv, Lc):
            return FAIL_NONFINITE
        chol_solve_vec(Lc, nv, b, sol)
        for j in range(n):
            du[j] = sol[j]
    dm = _f(F, I, F_DU)
    umax = _f(F, I, F_UMAX)
    up = _f(F, I, F_HIST)[n * d : n * d + n]
    u = _f(F, I, F_U)
    na = 0
    if I[I_HAS_DU]:
        for j in range(n):
            if du[j] > dm[j] or du[j] < -dm[j]:
                du[j] = dm[j] if du[j] > 0 else -dm[j]
                I[I_ACT + na] = 2 * n + j
                na += 1
    for j in range(n):
        uj = up[j] + du[j]
        lim = umax[j]
        if uj > lim:
            uj = lim
            I[I_ACT + na] = 0 * n + j
            na += 1
        elif uj < -lim:
            uj = -lim
            I[I_ACT + na] = 1 * n + j
            na += 1
        u[j] = uj
    I[I_NACT] = na
    plan = _f(F, I, F_PLAN)
    for j in range(n):
        du[j] = u[j] - up[j]
        plan[j] = du[j]
    I[I_NPLAN] = n
    M = _f(F, I, F_M).reshape((nN, nv))
    Y0 = _f(F, I, F_Y0)
    Yref = _f(F, I, F_YREF)
    pred = _f(F, I, F_PRED)
    psi = _f(F, I, F_PSI)
    lam = _f(F, I, F_LAM)
    cost = 0.0
    for r in range(nN):
        s = 0.0
        for j in range(n):
            s += M[r, j] * du[j]
        pred[r] = s + Y0[r]
        rr = Yref[r] - pred[r]
        cost += rr * rr * psi[r]
    for j in range(n):
        cost += lam[j] * du[j] * du[j]
    _f(F, I, F_SCAL)[SCAL_COST] = cost
    I[I_STATUS] = ST_TRIMMED if na else ST_UNCONSTRAINED
    I[I_ITERS] = 0
    for j in range(n):
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    return 0


@njit
def _npln(F, I):  # noqa: ANN001, ANN201
    """solve_npln with gi_solve: the QP (23) around Y0; u, plan, pred, cost, active."""
    n, N, Nu = I[I_NJ], I[I_N], I[I_NU]
    nN = n * N
    nv = n * Nu
    e = _f(F, I, F_E)
    Gm = _f(F, I, F_G).reshape((nv, nv))
    MtPsi = _f(F, I, F_MTPSI).reshape((nv, nN))
    M = _f(F, I, F_M).reshape((nN, nv))
    b = _f(F, I, F_BVEC)
    npl_gradient(MtPsi, e, b)
    code = _qp(F, I, Gm, b, M, _f(F, I, F_Y0))
    if code != 0 or (I[I_MODE] == MODE_NPLN_EXT and I[I_QP_DONE] == 0):
        return code
    return _npln_result(F, I)


@njit
def _npln_result(F, I):  # noqa: ANN001, ANN201
    """The rest of solve_npln once the QP's answer is in qx: u, plan, pred, cost, active."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    M = _f(F, I, F_M).reshape((nN, nv))
    x = _f(F, I, F_QX)
    pred = _f(F, I, F_PRED)
    cost = npl_outputs(M, x, _f(F, I, F_Y0), _f(F, I, F_YREF), _f(F, I, F_PSI), _f(F, I, F_LAM), pred)
    nq = I[I_NQ]
    if nq > nv:
        se = 0.0
        ee = 0.0
        for c in range(nv, nq):
            se += x[c]
            ee += x[c] * x[c]
        cost += _f(F, I, F_SCAL)[SCAL_RHO] * (se + ee)
    _f(F, I, F_SCAL)[SCAL_COST] = cost
    up = _f(F, I, F_HIST)[n * d : n * d + n]
    u = _f(F, I, F_U)
    plan = _f(F, I, F_PLAN)
    for c in range(nv):
        plan[c] = x[c]
    I[I_NPLAN] = nv
    for j in range(n):
        u[j] = up[j] + x[j]
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    _active(F, I, up, plan, pred)
    I[I_STATUS] = ST_OK
    return 0


@njit
def outputs_sens(P, T, x, v, hist, z, N, Nu, us, Y, J, S):  # noqa: ANN001, ANN201
    """Prediction.outputs_sens: Y and J = dY/dz at increments z (``us``, ``S``: scratch)."""
    d = hist.shape[0] - 1
    _inputs(hist, d, N, Nu, z, us)
    sens_into(P, hist.shape[1], T, x, us, v, d, Nu, Y, J, S)


@njit
def outputs(P, T, x, v, hist, z, N, Nu, us, Y):  # noqa: ANN001, ANN201
    """Prediction.outputs: the nonlinear prediction (11)-(12) at increments z (``us``: scratch)."""
    d = hist.shape[0] - 1
    _inputs(hist, d, N, Nu, z, us)
    predict_into(P, hist.shape[1], T, x, us, v, min(N, d + Nu - 1), Y)


@njit
def _sens(P, T, F, I, z, Y, J):  # noqa: ANN001, ANN201
    N, n, d = I[I_N], I[I_NJ], I[I_D]
    outputs_sens(
        P,
        T,
        _f(F, I, F_X),
        _f(F, I, F_V),
        _f(F, I, F_HIST).reshape((d + 1, n)),
        z,
        N,
        I[I_NU],
        _f(F, I, F_US).reshape((N, n)),
        Y,
        J,
        _f(F, I, F_S),
    )


@njit
def _outputs(P, T, F, I, z, Y):  # noqa: ANN001, ANN201
    N, n, d = I[I_N], I[I_NJ], I[I_D]
    outputs(
        P,
        T,
        _f(F, I, F_X),
        _f(F, I, F_V),
        _f(F, I, F_HIST).reshape((d + 1, n)),
        z,
        N,
        I[I_NU],
        _f(F, I, F_US).reshape((N, n)),
        Y,
    )


@njit
def _gauss_newton(J, psi, lam, Yref, Ylin, G, b):  # noqa: ANN001, ANN201
    """The SQP's QP data: ``G = J' Psi J + Lam`` and ``b = J' Psi (Yref - Ylin)``.

    Each entry is summed over the rows i in order from 0.0, ``G[a, c] += J[i, a] (J[i, c] psi_i)``,
    with the rows as the outer loop: the inner loop then updates independent entries (it vectorises)
    instead of one running sum per entry (latency-bound), with the same terms in the same order.
    """
    nN, nv = J.shape
    for a in range(nv):
        b[a] = 0.0
        for c in range(nv):
            G[a, c] = 0.0
    for i in range(nN):
        p = psi[i]
        ri = Yref[i] - Ylin[i]
        Ji = J[i]
        for a in range(nv):
            ja = Ji[a]
            Ga = G[a]
            for c in range(nv):
                Ga[c] += ja * (Ji[c] * p)
            b[a] += (ja * p) * ri
    for a in range(nv):
        G[a, a] += lam[a]


@njit
def _no(P, T, F, I):  # noqa: ANN001, ANN201
    """solve_no with gi_solve: Gauss-Newton SQP with Armijo backtracking on the merit (see
    controllers.mpc.no)."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    psi = _f(F, I, F_PSI)
    lam = _f(F, I, F_LAM)
    umax = _f(F, I, F_UMAX)
    dmax = _f(F, I, F_DU)
    Yref = _f(F, I, F_YREF)
    up = _f(F, I, F_HIST)[n * d : n * d + n]
    z = _f(F, I, F_Z)
    for c in range(nv):
        z[c] = 0.0
    if I[I_WARM] and I[I_HAS_PLAN]:
        plan = _f(F, I, F_PLAN)
        zs = _f(F, I, F_ZT)
        for c in range(nv):
            zs[c] = plan[c + n] if c + n < nv else 0.0
        ok = True
        for j in range(n):
            cum = 0.0
            for i in range(Nu):
                cum += zs[n * i + j]
                if abs(up[j] + cum) > umax[j] + 1e-9:
                    ok = False
                if abs(zs[n * i + j]) > dmax[j] + 1e-9:
                    ok = False
        if ok:
            for c in range(nv):
                z[c] = zs[c]
    Y = _f(F, I, F_Y)
    J = _f(F, I, F_J).reshape((nN, nv))
    _sens(P, T, F, I, z, Y, J)
    phi = _merit(F, I, Yref, Y, z)
    Gm = _f(F, I, F_G).reshape((nv, nv))
    bvec = _f(F, I, F_BVEC)
    Ylin = _f(F, I, F_YLIN)
    zq = _f(F, I, F_ZQ)
    dirn = _f(F, I, F_DIRN)
    zt = _f(F, I, F_ZT)
    Yt = _f(F, I, F_YT)
    x = _f(F, I, F_QX)
    rho = _f(F, I, F_SCAL)[SCAL_RHO]
    tol = _f(F, I, F_SCAL)[SCAL_TOL]
    nq = I[I_NQ]
    status = ST_MAX_ITER
    it = 0
    umx = umax[0]
    for j in range(n):
        if umax[j] > umx:
            umx = umax[j]
    tol_u = tol * (1.0 + umx)
    last_size = 0.0
    max_iter = I[I_MAX_ITER]
    while it < max_iter:
        it += 1
        for i in range(nN):
            s = 0.0
            for c in range(nv):
                s += J[i, c] * z[c]
            Ylin[i] = Y[i] - s
        _gauss_newton(J, psi, lam, Yref, Ylin, Gm, bvec)
        code = _qp(F, I, Gm, bvec, J, Ylin)
        if code != 0:
            I[I_ITERS] = it
            return code
        size = 0.0
        for c in range(nv):
            zq[c] = x[c]
            dirn[c] = zq[c] - z[c]
            if abs(dirn[c]) > size:
                size = abs(dirn[c])
        theta = size / last_size if last_size > 0.0 else 1.0
        small = size <= tol_u or (theta < 0.5 and size * theta / (1.0 - theta) <= tol_u)
        last_size = size
        s1 = 0.0
        for i in range(nN):
            s = 0.0
            for c in range(nv):
                s += J[i, c] * zq[c]
            ri = Yref[i] - Ylin[i] - s
            s1 += ri * (psi[i] * ri)
        s2 = 0.0
        for c in range(nv):
            s2 += zq[c] * (lam[c] * zq[c])
        model_val = s1 + s2
        if nq > nv:
            se = 0.0
            ee = 0.0
            for c in range(nv, nq):
                se += x[c]
                ee += x[c] * x[c]
            model_val += rho * (se + ee)
        decrease = phi - model_val
        _outputs(P, T, F, I, zq, Yt)
        phit = _merit(F, I, Yref, Yt, zq)
        if phit <= phi - 1e-4 * decrease:
            for c in range(nv):
                z[c] = zq[c]
            for i in range(nN):
                Y[i] = Yt[i]
            phi = phit
            if small:
                status = ST_OK
                break
            _sens(P, T, F, I, z, Y, J)
            continue
        if small:
            status = ST_OK
            break
        alpha = 0.5
        accepted = False
        while alpha > 1e-6:
            for c in range(nv):
                zt[c] = z[c] + alpha * dirn[c]
            _outputs(P, T, F, I, zt, Yt)
            phit = _merit(F, I, Yref, Yt, zt)
            if phit <= phi - 1e-4 * alpha * decrease:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            status = ST_OK if decrease <= 1e-12 * (1.0 + phi) else ST_LINESEARCH
            break
        for c in range(nv):
            z[c] = zt[c]
        _sens(P, T, F, I, z, Y, J)
        phi = phit
    u = _f(F, I, F_U)
    plan = _f(F, I, F_PLAN)
    pred = _f(F, I, F_PRED)
    for c in range(nv):
        plan[c] = z[c]
    for i in range(nN):
        pred[i] = Y[i]
    I[I_NPLAN] = nv
    for j in range(n):
        u[j] = up[j] + z[j]
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    _f(F, I, F_SCAL)[SCAL_COST] = phi
    _active(F, I, up, plan, pred)
    I[I_STATUS] = status
    I[I_ITERS] = it
    return 0


@njit
def _prepare(P, T, F, I, x_in, refq):  # noqa: ANN001, ANN201
    """v(k) (9), the reference window (or (39)), and for NPL controllers the free trajectory (13)-(14) and
    e."""
    n, N, d = I[I_NJ], I[I_N], I[I_D]
    nx = 2 * n
    x = _f(F, I, F_X)
    v = _f(F, I, F_V)
    xprev = _f(F, I, F_XPREV)
    vf = _f(F, I, F_VF)
    hist = _f(F, I, F_HIST).reshape((d + 1, n))
    for i in range(nx):
        x[i] = x_in[i]
    if I[I_HAS_PREV] and I[I_DIST]:
        fx = np.empty(nx)
        f_into(P, n, T, xprev, hist[0], fx)
        for i in range(nx):
            v[i] = x[i] - fx[i]
        if I[I_SMOOTH]:
            s = _f(F, I, F_SCAL)[SCAL_SMOOTH]
            for i in range(nx):
                v[i] = s * vf[i] + (1.0 - s) * v[i]
                vf[i] = v[i]
    else:
        for i in range(nx):
            v[i] = 0.0
    for i in range(nx):
        xprev[i] = x[i]
    I[I_HAS_PREV] = 1
    Yref = _f(F, I, F_YREF)
    if I[I_TREF]:
        tpow = _f(F, I, F_TPOW)
        for p in range(N):
            for j in range(n):
                r0 = refq[0, j]
                Yref[p * n + j] = r0 + tpow[p] * (x[j] - r0)
    else:
        for p in range(N):
            for j in range(n):
                Yref[p * n + j] = refq[p + 1, j]
    if not I[I_USES_NPL]:
        return
    Y0 = _f(F, I, F_Y0)
    if d <= 1:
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
    e = _f(F, I, F_E)
    for i in range(n * N):
        e[i] = Yref[i] - Y0[i]


@njit
def commit(F, I):  # noqa: ANN001, ANN201
    """The controller's epilogue: clip u(k) to the limits, push it into the torque history, k += 1."""
    n, d = I[I_NJ], I[I_D]
    u = _f(F, I, F_U)
    umax = _f(F, I, F_UMAX)
    hist = _f(F, I, F_HIST)
    histp = _f(F, I, F_HISTP)
    for i in range(n * (d + 1)):
        histp[i] = hist[i]
    for j in range(n):
        u[j] = min(max(u[j], -umax[j]), umax[j])
    for i in range(n * d):
        hist[i] = hist[i + n]
    for j in range(n):
        hist[n * d + j] = u[j]
    I[I_K] += 1


@njit(nogil=False)
def npln_finish(F, I, x, out):  # noqa: ANN001, ANN201
    """MODE_NPLN_EXT after the backend: its answer ``x`` checked (Layout.check_answer), the result, the
    epilogue.

    Returns :func:`_report`'s tuple: code 0, or a failure code (the history untouched). I[I_T_OPT]
    grows by this call's time.
    """
    clk = I[I_CLOCK : I_CLOCK + 2]
    t0 = now_ns(clk)
    qx = _f(F, I, F_QX)
    for i in range(qx.shape[0]):
        qx[i] = x[i]
    code = _qp_check(F, I)
    if code == 0:
        code = _npln_result(F, I)
    if code != 0:
        I[I_FAIL] = code
        I[I_HAS_PLAN] = 0
    else:
        commit(F, I)
        I[I_HAS_PLAN] = 1
        _results(F, I, out)
    I[I_T_OPT] += now_ns(clk) - t0
    return _report(F, I, code)


@njit(nogil=False)  # sweeps run in processes, not threads: releasing the GIL would only add to each call
def mpc_step(P, F, I, x_in, refq, out):  # noqa: ANN001, ANN201
    """One sample of an MPC controller (module docstring): the state ``x_in`` (2n,), the reference
    window ``refq`` (N + 1, n) -> :func:`_report`'s tuple, whose code is 0, QP_READY (MODE_NPLN_EXT) or
    the optimiser's failure code (history untouched). On success ``out`` (N + 1, n) holds the torque
    (row 0) and the prediction (rows 1..N). The model is ``P`` (:mod:`models.fast.model`: the EDDM's
    parameters, or a chain's constants) with the period ``scal[SCAL_T]``.

    Phase times [ns] go to I[I_T_FREE], I[I_T_LIN], I[I_T_OPT] (opt up to the end of the epilogue).
    """
    T = _f(F, I, F_SCAL)[SCAL_T]
    return _report(F, I, _mpc_step(P, T, F, I, x_in, refq, out))


@njit
def _report(F, I, code):  # noqa: ANN001, ANN201
    """What a step's record needs, returned by value: ``(code, status, iterations, active key, t_free_us,
    t_lin_us, t_opt_us, cost)`` (one returned tuple costs less than reading them from I and F in Python).

    The times are I's nanoseconds times 1e-3, as Python computes them; the key is I[I_ACT_KEY] (of this
    sample only when code is 0).
    """
    return (
        code,
        I[I_STATUS],
        I[I_ITERS],
        I[I_ACT_KEY],
        I[I_T_FREE] * 1e-3,
        I[I_T_LIN] * 1e-3,
        I[I_T_OPT] * 1e-3,
        _f(F, I, F_SCAL)[SCAL_COST],
    )


@njit
def _mpc_step(P, T, F, I, x_in, refq, out):  # noqa: ANN001, ANN201
    """mpc_step's work; returns its code."""
    clk = I[I_CLOCK : I_CLOCK + 2]
    t0 = now_ns(clk)
    I[I_LIN_DONE] = 0
    I[I_FAIL] = 0
    I[I_NACT] = 0
    _prepare(P, T, F, I, x_in, refq)
    t1 = now_ns(clk)
    if I[I_USES_NPL]:
        if I[I_LIN_K] < 0 or I[I_K] - I[I_LIN_K] >= I[I_NRLIN]:
            _linearise(P, T, F, I)
        t2 = now_ns(clk)
        I[I_T_FREE] = t1 - t0
        I[I_T_LIN] = t2 - t1
    else:
        t2 = t1
        I[I_T_FREE] = t1 - t0
        I[I_T_LIN] = 0
    mode = I[I_MODE]
    if mode == MODE_PREPARE:
        I[I_T_OPT] = 0
        return 0
    if mode == MODE_NPLA:
        code = _npla(F, I)
    elif mode == MODE_NPLN or mode == MODE_NPLN_EXT:
        code = _npln(F, I)
        if mode == MODE_NPLN_EXT and code == 0 and I[I_QP_DONE] == 0:
            I[I_T_OPT] = now_ns(clk) - t2
            return QP_READY
    else:
        code = _no(P, T, F, I)
    if code != 0:
        I[I_FAIL] = code
        I[I_HAS_PLAN] = 0
        I[I_T_OPT] = now_ns(clk) - t2
        return code
    commit(F, I)
    I[I_HAS_PLAN] = 1
    _results(F, I, out)
    I[I_T_OPT] = now_ns(clk) - t2
    return 0


@njit
def _results(F, I, out):  # noqa: ANN001, ANN201
    """The step's torque (row 0) and prediction (rows 1..N) into a fresh array ``out`` (N + 1, n), the
    result's record; I[I_ACT_KEY] gets a key of the active set (its codes as bits)."""
    n, N = I[I_NJ], I[I_N]
    u = _f(F, I, F_U)
    pred = _f(F, I, F_PRED)
    for j in range(n):
        out[0, j] = u[j]
    for p in range(N):
        for j in range(n):
            out[1 + p, j] = pred[p * n + j]
    key = 0
    for i in range(I[I_NACT]):
        key |= 1 << I[I_ACT + i]
    I[I_ACT_KEY] = key


class FusedLayout:
    """The packed arrays ``F`` and ``I`` of one MPC controller (see the module docstring).

    Parameters
    ----------
    n, N, Nu, d : joints, horizons, delay [samples].
    n_in, nq : rows of C and variables of the QP (23) (Layout.qp_n_in, Layout.qp_n).
    """

    def __init__(self, n: int, N: int, Nu: int, d: int, nq: int, n_in: int) -> None:
        nN, nv, nx = n * N, n * Nu, 2 * n
        nxa = nx + n * d
        if n > 64:
            raise ValueError("FusedLayout: at most 64 joints")
        w = n if n <= 4 else 4 * ((n + 3) // 4)
        sizes = {
            "psi": nN,
            "lam": nv,
            "umax": n,
            "du": n,
            "tpow": N,
            "ymax": n,
            "ymin": n,
            "scal": 8,
            "xprev": nx,
            "vf": nx,
            "hist": n * (d + 1),
            "histp": n * (d + 1),
            "x": nx,
            "v": nx,
            "yref": nN,
            "y0": nN,
            "e": nN,
            "M": nN * nv,
            "G": nv * nv,
            "mtpsi": nv * nN,
            "K1": n * nN,
            "u": n,
            "plan": nv,
            "pred": nN,
            "aaug": nxa * nxa,
            "baug": nxa * w,
            "pc": nxa * w,
            "pn": nxa * w,
            "flat": nN * n,
            "chol": nv * nv,
            "bvec": nv,
            "dd": n,
            "hqp": nq * nq,
            "gqp": nq,
            "cqp": n_in * nq,
            "lqp": n_in,
            "uqp": n_in,
            "lb": nq,
            "ub": nq,
            "lbt": nq,
            "ubt": nq,
            "ctol": n_in,
            "qx": nq,
            "chk": 2,
            "Y": nN,
            "J": nN * nv,
            "z": nv,
            "ylin": nN,
            "zq": nv,
            "dirn": nv,
            "zt": nv,
            "yt": nN,
            "r": nN,
            "S": 2 * nx * nv,
            "us": N * n,
            "hch": nq * nq,
            "gneg": nq,
        }
        offsets = [0]
        for name in FIELDS:
            offsets.append(offsets[-1] + sizes[name])
        self.F = np.zeros(offsets[-1])
        self.I = np.zeros(I_OFF + len(FIELDS) + 1, dtype=np.int64)
        self.I[I_OFF:] = offsets
        self._off = dict(zip(FIELDS, offsets, strict=False))
        self._size = sizes
        I = self.I
        I[I_N], I[I_NU], I[I_NJ], I[I_D] = N, Nu, n, d
        I[I_NQ], I[I_NIN] = nq, n_in
        I[I_WIDTH] = w
        I[I_LIN_K] = -1

    def view(self, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
        """A view of one field of F (shared memory), optionally reshaped."""
        o = self._off[name]
        v = self.F[o : o + self._size[name]]
        return v if shape is None else v.reshape(shape)


def warm_up(P: np.ndarray | None = None) -> None:
    """Compile (or load) this module's kernels for float64 arrays and the model ``P`` (default: the
    EDDM's; a chain's 2-D constants compile the per-sample kernel for chains)."""
    if P is None:
        from models.eddm.params import LumpedParams
        from models.fast.eddm import params_array

        P = params_array(LumpedParams())
    n = 2 if P.ndim == 1 else (P.shape[1] - 3) // 24  # models.fast.chain.STRIDE values per joint
    N, Nu = 3, 2
    nv = n * Nu
    lay = FusedLayout(n, N, Nu, 0, nv, nv)
    F, I = lay.F, lay.I
    lay.view("scal")[SCAL_T] = 0.005
    lay.view("psi")[:] = 1.0
    lay.view("lam")[:] = 1.0
    lay.view("umax")[:] = 10.0
    lay.view("du")[:] = np.inf
    lay.view("lb")[:] = -np.inf
    lay.view("ub")[:] = np.inf
    lay.view("lbt")[:] = -np.inf
    lay.view("ubt")[:] = np.inf
    lay.view("ctol")[:] = 1.0
    lay.view("cqp", (nv, nv))[:] = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
    I[I_NRLIN], I[I_USES_NPL], I[I_MAX_ITER], I[I_ROWS_MAX], I[I_ROWS_MIN] = 1, 1, 5, -1, -1
    refq = np.zeros((N + 1, n))
    for mode in (MODE_PREPARE, MODE_NPLA, MODE_NPLN, MODE_NO, MODE_NPLN_EXT):
        I[I_MODE] = mode
        mpc_step(P, F, I, np.zeros(2 * n), refq, np.empty((N + 1, n)))
    npln_finish(F, I, np.zeros(nv), np.empty((N + 1, n)))
    if P.ndim == 2:  # a chain: its per-sample kernel is warm; the rest does not depend on the model
        return
    Mw, y, b = np.ones((n * N, nv)), np.zeros(n * N), np.zeros(nv)
    npl_gradient(Mw.T.copy(), y, b)
    qp_data(np.eye(nv), b, b[:n], b[:n], Mw, y, b[:n], b[:n], -1, -1, np.empty((nv, nv)), b.copy(),
            np.empty((nv, nv)), b.copy(), b.copy())  # fmt: skip
    npl_outputs(Mw, b, y, y, y, b, np.empty(n * N))
    z = np.zeros(nv)
    hist = np.zeros((1, n))
    us = np.empty((N, n))
    outputs(P, 0.005, np.zeros(4), np.zeros(4), hist, z, N, Nu, us, np.empty(n * N))
    outputs(P, 0.005, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), hist, z, N, Nu, us, np.empty(n * N))
    outputs_sens(
        P,
        0.005,
        np.zeros(4),
        np.zeros(4),
        hist,
        z,
        N,
        Nu,
        us,
        np.empty(n * N),
        np.empty((n * N, nv)),
        np.empty(4 * nv),
    )
    outputs_sens(
        P,
        0.005,
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0),
        hist,
        z,
        N,
        Nu,
        us,
        np.empty(n * N),
        np.empty((n * N, nv)),
        np.empty(4 * nv),
    )
    inf = np.full(n, np.inf)
    merit_lim(
        np.ones(n * N), np.ones(nv), inf, -inf, False, False, 1.0, n, np.zeros(n * N), np.zeros(n * N), z
    )
    active_lim(
        np.ones(n),
        inf,
        False,
        inf,
        -inf,
        False,
        False,
        Nu,
        np.zeros(n),
        z,
        np.zeros(n * N),
        np.zeros(5 * n, dtype=np.int64),
    )
    condense(
        np.eye(4),
        np.ones((4, 2)),
        0,
        N,
        Nu,
        np.ones(n * N),
        np.ones(nv),
        True,
        np.empty((n * N, nv)),
        np.empty((nv, nv)),
        np.empty((nv, n * N)),
        np.empty((n, n * N)),
    )
    commit(F, I)
