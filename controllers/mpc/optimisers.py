"""The MPC optimisers as kernels: MPC-NPLa (24)/(31) with trimming (Fig. 1), MPC-NPLn's QP (23) and
MPC-NO's Gauss-Newton SQP for (7), on a controller's workspace (:mod:`controllers.mpc.workspace`).

Each returns 0 with the torque in ``u``, the plan, the prediction and the cost set, a failure code
(:data:`~controllers.mpc.workspace.FAIL_QP` ...), or :data:`~controllers.mpc.workspace.QP_READY`
when the QP is assembled for a Python backend (``I[I_EXT]``): MPC-NPLn then goes on in
:func:`npln_result`, MPC-NO in :func:`no_run` with ``resumed`` true, once the answer is in ``qx``.
The QPs are solved in the kernel by the Goldfarb-Idnani solver otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.mpc.cost import active, cost, gradient, hessian, merit, predicted
from controllers.mpc.prediction import outputs, outputs_sens
from controllers.mpc.workspace import (
    F_BVEC,
    F_CHK,
    F_CHOL,
    F_CQP,
    F_CTOL,
    F_DD,
    F_DIRN,
    F_DU,
    F_E,
    F_G,
    F_GNEG,
    F_GQP,
    F_HCH,
    F_HIST,
    F_HQP,
    F_J,
    F_K1,
    F_LAM,
    F_LB,
    F_LBT,
    F_LQP,
    F_M,
    F_PLAN,
    F_PRED,
    F_PSI,
    F_QX,
    F_SCAL,
    F_U,
    F_UB,
    F_UBT,
    F_UMAX,
    F_UQP,
    F_Y,
    F_Y0,
    F_YLIN,
    F_YMAX,
    F_YMIN,
    F_YREF,
    F_YT,
    F_Z,
    F_ZQ,
    F_ZT,
    FAIL_CHECK,
    FAIL_NONFINITE,
    FAIL_QP,
    I_ACT,
    I_D,
    I_EXT,
    I_HAS_DU,
    I_HAS_PLAN,
    I_INTERIOR,
    I_ITERS,
    I_K1,
    I_MAX_ITER,
    I_N,
    I_NACT,
    I_NIN,
    I_NJ,
    I_NPLAN,
    I_NQ,
    I_NU,
    I_ROWS_MAX,
    I_ROWS_MIN,
    I_STATUS,
    I_WARM,
    QP_READY,
    SCAL_COST,
    SCAL_LAST,
    SCAL_MARGIN,
    SCAL_PHI,
    SCAL_RHO,
    SCAL_TOL,
    ST_LINESEARCH,
    ST_MAX_ITER,
    ST_OK,
    ST_TRIMMED,
    ST_UNCONSTRAINED,
    field,
)  # fmt: skip
from controllers.qp.kernels import check_answer, gi_solve, strictly_inside
from models.fast import njit
from models.fast.linalg import chol_solve_vec, cholesky

CONTINUE = -1
"""no_step: the SQP goes on with another iteration."""


# -- the QP (23) ---------------------------------------------------------------------------------------
@njit
def qp_data(Gm, bvec, up, umax, Mm, Y0, ymax, ymin, rmax, rmin, H, g, C, lo, hi):  # noqa: ANN001, ANN201
    """The QP's data around Y0: ``H[:nv, :nv] = G``, ``g[:nv] = -b``, the torque rows' bounds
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
def qp_views(F, I):  # noqa: ANN001, ANN201
    """The QP's arrays (H, g, C, lo, hi, lb, ub) as views of F."""
    nq, n_in = I[I_NQ], I[I_NIN]
    return (
        field(F, I, F_HQP).reshape((nq, nq)), field(F, I, F_GQP), field(F, I, F_CQP).reshape((n_in, nq)),
        field(F, I, F_LQP), field(F, I, F_UQP), field(F, I, F_LB), field(F, I, F_UB),
    )  # fmt: skip


@njit
def qp_check(F, I):  # noqa: ANN001, ANN201
    """The answer in qx checked (finite, within its bounds and constraints, no worse than holding
    u(k-1)): 0 or FAIL_CHECK + the check's code (its numbers in chk)."""
    n, N, nv = I[I_NJ], I[I_N], I[I_NJ] * I[I_NU]
    H, g, C, lo, hi, lb, ub = qp_views(F, I)
    code = check_answer(
        field(F, I, F_QX), H, g, C, lo, hi, lb, ub, field(F, I, F_LBT), field(F, I, F_UBT),
        field(F, I, F_CTOL), I[I_ROWS_MAX], I[I_ROWS_MIN], nv, N, n, field(F, I, F_CHK),
    )  # fmt: skip
    return FAIL_CHECK + code if code != 0 else 0


@njit
def _interior(F, I, H, g, C, lo, hi, lb, ub):  # noqa: ANN001, ANN201
    """The unconstrained minimiser ``-H^-1 g`` into qx (by Cholesky); whether it misses every finite bound
    b by more than ``scal[SCAL_MARGIN] (1 + |b|)`` (then it is the QP's only solution)."""
    nq = I[I_NQ]
    L = field(F, I, F_HCH).reshape((nq, nq))
    if not cholesky(H, nq, L):
        return False
    rhs = field(F, I, F_GNEG)
    for i in range(nq):
        rhs[i] = -g[i]
    x = field(F, I, F_QX)
    chol_solve_vec(L, nq, rhs, x)
    return strictly_inside(C, lo, hi, lb, ub, x, field(F, I, F_SCAL)[SCAL_MARGIN])


@njit
def solve_qp(F, I, Gm, bvec, Mm, Y0, interior):  # noqa: ANN001, ANN201
    """The QP (23) with ``G``, ``b`` around ``Y0`` (``Mm`` its output rows): answered here (the compiled
    solver, or, when ``interior``, a strictly feasible unconstrained minimiser) and checked, 0 or a
    failure code; QP_READY when it is for the Python backend."""
    n, d = I[I_NJ], I[I_D]
    H, g, C, lo, hi, lb, ub = qp_views(F, I)
    up = field(F, I, F_HIST)[n * d : n * d + n]
    qp_data(
        Gm, bvec, up, field(F, I, F_UMAX), Mm, Y0, field(F, I, F_YMAX), field(F, I, F_YMIN),
        I[I_ROWS_MAX], I[I_ROWS_MIN], H, g, C, lo, hi,
    )  # fmt: skip
    if I[I_EXT]:
        if interior and _interior(F, I, H, g, C, lo, hi, lb, ub):
            return qp_check(F, I)
        return QP_READY
    status, iters = gi_solve(H, g, C, lo, hi, lb, ub, field(F, I, F_QX))
    I[I_ITERS] += iters
    if status != 0:
        return FAIL_QP + status
    return qp_check(F, I)


# -- MPC-NPLa --------------------------------------------------------------------------------------------
@njit
def npla(F, I):  # noqa: ANN001, ANN201
    """du(k) by K1 (31) or the solve of (24), trimmed to the rate then the torque limits (Fig. 1); the cost
    is that of the applied move held over the horizon, on the linearised prediction."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    e = field(F, I, F_E)
    du = field(F, I, F_DD)
    if I[I_K1]:
        K1 = field(F, I, F_K1).reshape((n, nN))
        for j in range(n):
            s = 0.0
            for r in range(nN):
                s += K1[j, r] * e[r]
            du[j] = s
    else:
        M = field(F, I, F_M).reshape((nN, nv))
        b = field(F, I, F_BVEC)
        gradient(M, field(F, I, F_PSI), e, b)
        Lc = field(F, I, F_CHOL).reshape((nv, nv))
        sol = np.empty(nv)
        if not cholesky(field(F, I, F_G).reshape((nv, nv)), nv, Lc):
            return FAIL_NONFINITE
        chol_solve_vec(Lc, nv, b, sol)
        for j in range(n):
            du[j] = sol[j]
    dm = field(F, I, F_DU)
    umax = field(F, I, F_UMAX)
    up = field(F, I, F_HIST)[n * d : n * d + n]
    u = field(F, I, F_U)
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
    plan = field(F, I, F_PLAN)
    for j in range(n):
        du[j] = u[j] - up[j]
        plan[j] = du[j]
    I[I_NPLAN] = n
    pred = field(F, I, F_PRED)
    predicted(field(F, I, F_M).reshape((nN, nv))[:, :n], du, field(F, I, F_Y0), pred)
    r = np.empty(nN)
    Yref = field(F, I, F_YREF)
    for i in range(nN):
        r[i] = Yref[i] - pred[i]
    field(F, I, F_SCAL)[SCAL_COST] = cost(field(F, I, F_PSI), field(F, I, F_LAM)[:n], r, du)
    I[I_STATUS] = ST_TRIMMED if na else ST_UNCONSTRAINED
    for j in range(n):
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    return 0


# -- MPC-NPLn --------------------------------------------------------------------------------------------
@njit
def npln(F, I):  # noqa: ANN001, ANN201
    """The QP (23) with the linearised model (15) around Y0: hard torque and rate limits, soft output
    limits."""
    n, N, Nu = I[I_NJ], I[I_N], I[I_NU]
    nN = n * N
    nv = n * Nu
    M = field(F, I, F_M).reshape((nN, nv))
    b = field(F, I, F_BVEC)
    gradient(M, field(F, I, F_PSI), field(F, I, F_E), b)
    code = solve_qp(F, I, field(F, I, F_G).reshape((nv, nv)), b, M, field(F, I, F_Y0), I[I_INTERIOR] != 0)
    if code != 0:
        return code
    return npln_result(F, I)


@njit
def npln_result(F, I):  # noqa: ANN001, ANN201
    """MPC-NPLn once the QP's checked answer is in qx: u, plan, prediction, cost, active set."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    x = field(F, I, F_QX)
    pred = field(F, I, F_PRED)
    predicted(field(F, I, F_M).reshape((nN, nv)), x, field(F, I, F_Y0), pred)
    r = np.empty(nN)
    Yref = field(F, I, F_YREF)
    for i in range(nN):
        r[i] = Yref[i] - pred[i]
    c = cost(field(F, I, F_PSI), field(F, I, F_LAM), r, x[:nv])
    if I[I_NQ] > nv:
        se = 0.0
        ee = 0.0
        for k in range(nv, I[I_NQ]):
            se += x[k]
            ee += x[k] * x[k]
        c += field(F, I, F_SCAL)[SCAL_RHO] * (se + ee)
    field(F, I, F_SCAL)[SCAL_COST] = c
    up = field(F, I, F_HIST)[n * d : n * d + n]
    u = field(F, I, F_U)
    plan = field(F, I, F_PLAN)
    for k in range(nv):
        plan[k] = x[k]
    I[I_NPLAN] = nv
    for j in range(n):
        u[j] = up[j] + x[j]
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    _active(F, I, up, plan, pred)
    I[I_STATUS] = ST_OK
    return 0


@njit
def _active(F, I, up, dU, Y):  # noqa: ANN001, ANN201
    I[I_NACT] = active(
        field(F, I, F_UMAX), field(F, I, F_DU), I[I_HAS_DU], field(F, I, F_YMAX), field(F, I, F_YMIN),
        I[I_ROWS_MAX] >= 0, I[I_ROWS_MIN] >= 0, I[I_NU], up, dU, Y, I[I_ACT:],
    )  # fmt: skip


# -- MPC-NO ----------------------------------------------------------------------------------------------
@njit
def _merit(F, I, Y, z, r):  # noqa: ANN001, ANN201
    return merit(
        field(F, I, F_PSI), field(F, I, F_LAM), field(F, I, F_YMAX), field(F, I, F_YMIN),
        I[I_ROWS_MAX] >= 0, I[I_ROWS_MIN] >= 0, field(F, I, F_SCAL)[SCAL_RHO], I[I_NJ],
        field(F, I, F_YREF), Y, z, r,
    )  # fmt: skip


@njit
def no_start(P, T, F, I):  # noqa: ANN001, ANN201
    """The SQP's start: z = 0 (or the shifted previous optimum with ``warm_start``, if it meets the hard
    limits), its prediction and sensitivity, its merit."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    umax = field(F, I, F_UMAX)
    dmax = field(F, I, F_DU)
    up = field(F, I, F_HIST)[n * d : n * d + n]
    z = field(F, I, F_Z)
    for c in range(nv):
        z[c] = 0.0
    if I[I_WARM] and I[I_HAS_PLAN]:
        plan = field(F, I, F_PLAN)
        zs = field(F, I, F_ZT)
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
    Y = field(F, I, F_Y)
    outputs_sens(P, T, F, I, z, Y, field(F, I, F_J).reshape((nN, nv)))
    scal = field(F, I, F_SCAL)
    scal[SCAL_PHI] = _merit(F, I, Y, z, np.empty(nN))
    scal[SCAL_LAST] = 0.0
    I[I_STATUS] = ST_MAX_ITER
    I[I_ITERS] = 0


@njit
def no_run(P, T, F, I, resumed):  # noqa: ANN001, ANN201
    """The SQP's iterations from where they stand: each linearises the prediction exactly along the
    current trajectory, solves the QP (23) for the new increments and takes an Armijo backtracking
    step on the merit (cost + soft-limit penalty). ``resumed``: this iteration's QP answer is in qx,
    checked. Converged ('ok') when the full QP step just taken, or the estimated remaining distance
    ``theta / (1 - theta) max|d_k|`` with the observed contraction ``theta = max|d_k| / max|d_(k-1)|
    < 1/2``, is at most ``tol (1 + max u_max)`` [N m] (a Gauss-Newton step vanishes exactly at KKT
    points); 'max_iter' or 'linesearch' otherwise, with the best iterate returned. ``I[I_ITERS]``
    counts QP subproblems."""
    n, N, Nu = I[I_NJ], I[I_N], I[I_NU]
    nN = n * N
    nv = n * Nu
    J = field(F, I, F_J).reshape((nN, nv))
    Y = field(F, I, F_Y)
    z = field(F, I, F_Z)
    Ylin = field(F, I, F_YLIN)
    Gm = field(F, I, F_G).reshape((nv, nv))
    bvec = field(F, I, F_BVEC)
    psi = field(F, I, F_PSI)
    Yref = field(F, I, F_YREF)
    r = np.empty(nN)
    while True:
        if not resumed:
            if I[I_ITERS] >= I[I_MAX_ITER]:
                break  # status stays max_iter
            I[I_ITERS] += 1
            for i in range(nN):
                s = 0.0
                for c in range(nv):
                    s += J[i, c] * z[c]
                Ylin[i] = Y[i] - s
                r[i] = Yref[i] - Ylin[i]
            hessian(J, n, psi, field(F, I, F_LAM), Gm)
            gradient(J, psi, r, bvec)
            iters = I[I_ITERS]
            code = solve_qp(F, I, Gm, bvec, J, Ylin, False)
            I[I_ITERS] = iters  # QP subproblems, not the solver's own iterations
            if code != 0:
                return code
        resumed = False
        if no_step(P, T, F, I) != CONTINUE:
            break
    return no_result(F, I)


@njit
def no_step(P, T, F, I):  # noqa: ANN001, ANN201
    """One SQP iteration after its QP: the step to the QP's answer (or a backtracking part of it);
    CONTINUE, or the iteration's status code when the SQP stops."""
    n, N, Nu = I[I_NJ], I[I_N], I[I_NU]
    nN = n * N
    nv = n * Nu
    J = field(F, I, F_J).reshape((nN, nv))
    Y = field(F, I, F_Y)
    z = field(F, I, F_Z)
    Ylin = field(F, I, F_YLIN)
    zq = field(F, I, F_ZQ)
    dirn = field(F, I, F_DIRN)
    zt = field(F, I, F_ZT)
    Yt = field(F, I, F_YT)
    x = field(F, I, F_QX)
    psi = field(F, I, F_PSI)
    lam = field(F, I, F_LAM)
    Yref = field(F, I, F_YREF)
    scal = field(F, I, F_SCAL)
    umax = field(F, I, F_UMAX)
    phi = scal[SCAL_PHI]
    last_size = scal[SCAL_LAST]
    umx = umax[0]
    for j in range(n):
        if umax[j] > umx:
            umx = umax[j]
    tol_u = scal[SCAL_TOL] * (1.0 + umx)
    size = 0.0
    for c in range(nv):
        zq[c] = x[c]
        dirn[c] = zq[c] - z[c]
        if abs(dirn[c]) > size:
            size = abs(dirn[c])
    theta = size / last_size if last_size > 0.0 else 1.0
    small = size <= tol_u or (theta < 0.5 and size * theta / (1.0 - theta) <= tol_u)
    scal[SCAL_LAST] = size
    r = np.empty(nN)
    for i in range(nN):
        s = 0.0
        for c in range(nv):
            s += J[i, c] * zq[c]
        r[i] = Yref[i] - Ylin[i] - s
    model_val = cost(psi, lam, r, zq)
    nq = I[I_NQ]
    if nq > nv:
        se = 0.0
        ee = 0.0
        for c in range(nv, nq):
            se += x[c]
            ee += x[c] * x[c]
        model_val += scal[SCAL_RHO] * (se + ee)
    decrease = phi - model_val
    # The full step's prediction: with its sensitivity unless the step is small (then the SQP stops
    # whether or not it is accepted, and nothing needs J): an accepted step, the common case, then
    # costs one rollout instead of two. J is only read again after the next outputs_sens.
    if small:
        outputs(P, T, F, I, zq, Yt)
    else:
        outputs_sens(P, T, F, I, zq, Yt, J)
    phit = _merit(F, I, Yt, zq, r)
    if phit <= phi - 1e-4 * decrease:
        for c in range(nv):
            z[c] = zq[c]
        for i in range(nN):
            Y[i] = Yt[i]
        scal[SCAL_PHI] = phit
        if small:
            I[I_STATUS] = ST_OK
            return ST_OK
        return CONTINUE
    if small:  # at a stationary point up to round-off
        I[I_STATUS] = ST_OK
        return ST_OK
    alpha = 0.5
    accepted = False
    while alpha > 1e-6:
        for c in range(nv):
            zt[c] = z[c] + alpha * dirn[c]
        outputs(P, T, F, I, zt, Yt)
        phit = _merit(F, I, Yt, zt, r)
        if phit <= phi - 1e-4 * alpha * decrease:
            accepted = True
            break
        alpha *= 0.5
    if not accepted:
        I[I_STATUS] = ST_OK if decrease <= 1e-12 * (1.0 + phi) else ST_LINESEARCH
        return I[I_STATUS]
    for c in range(nv):
        z[c] = zt[c]
    outputs_sens(P, T, F, I, z, Y, J)
    scal[SCAL_PHI] = phit
    return CONTINUE


@njit
def no_result(F, I):  # noqa: ANN001, ANN201
    """The SQP's plan z as the result: u, plan, prediction, cost (its merit), active set."""
    n, N, Nu, d = I[I_NJ], I[I_N], I[I_NU], I[I_D]
    nN = n * N
    nv = n * Nu
    z = field(F, I, F_Z)
    Y = field(F, I, F_Y)
    up = field(F, I, F_HIST)[n * d : n * d + n]
    u = field(F, I, F_U)
    plan = field(F, I, F_PLAN)
    pred = field(F, I, F_PRED)
    for c in range(nv):
        plan[c] = z[c]
    for i in range(nN):
        pred[i] = Y[i]
    I[I_NPLAN] = nv
    for j in range(n):
        u[j] = up[j] + z[j]
        if not math.isfinite(u[j]):
            return FAIL_NONFINITE
    field(F, I, F_SCAL)[SCAL_COST] = field(F, I, F_SCAL)[SCAL_PHI]
    _active(F, I, up, plan, pred)
    return 0
