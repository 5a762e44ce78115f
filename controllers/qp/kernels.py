"""Compiled QP pieces: Jacobi scaling, the active-set polish, the answer check, and a Goldfarb-Idnani solver.

Every QP of this project is

    min_x  1/2 x' H x + g' x   s.t.   l <= C x <= u,   lb <= x <= ub,

strictly convex (H > 0) and small. :func:`scale` is the Jacobi scaling of the proxsuite backend,
:func:`tight_multipliers` and :func:`polish_system` build the KKT system of its polish
(:func:`controllers.qp.backends.polish`), :func:`strictly_inside` tests a point against every bound with a
margin, :func:`check_answer` is the MPC's test of a QP answer (finite, feasible, no worse than holding
u(k-1)), and :func:`gi_solve` is a dual active-set solver (Goldfarb and Idnani, Math. Programming 27, 1983)
in the least-distance form that DAQP also uses (Arnstroem, Bemporad, Axehill, IEEE TAC 2022):
with ``H = L L'`` and ``v = L'(x - x0)``, ``x0 = -H^-1 g``, the problem is the projection of the
origin onto ``{v : m_i' v <= d_i}`` with ``m_i = L^-1 n_i``. Starting from the unconstrained
minimum it adds the most violated constraint, takes dual (partial) steps that drop constraints
whose multiplier reaches zero, and ends on the exact equality-constrained solution of its final
active set (its KKT system solved from scratch by LU, so the answer depends only on that set, as
the polish makes proxsuite's). Strictly convex QPs have one solution: any exact method returns the same point.
"""

from __future__ import annotations

import math

import numpy as np

from models.fast import njit
from models.fast.linalg import chol_solve_vec, cholesky, lu_solve

GI_OK = 0
GI_INFEASIBLE = 1
GI_MAX_ITER = 2
GI_BAD_DATA = 3
GI_STATUS = ("solved", "infeasible", "max_iter", "bad data (non-finite, or H not positive definite)")
"""Status names of :func:`gi_solve`, by code."""
GI_TOL = 1e-11
"""A constraint counts as violated when it exceeds its bound by more than GI_TOL (1 + |bound|), in the
problem's own units (rows of C; the box in x)."""
_DEPENDENT = 1e-12
"""A new constraint normal whose part outside the active normals' span is below this (relative to its
squared norm) is taken as linearly dependent: only a dual step is possible."""


@njit
def scale(H, g, C, lb, ub, d, Hs, gs, Cs, lbs, ubs):  # noqa: ANN001, ANN201
    """Jacobi scaling ``x = D xs``, ``D = diag(H)^-1/2`` (ProxsuiteDense.solve): fills d, Hs, gs, Cs, lbs,
    ubs."""
    n = H.shape[0]
    for i in range(n):
        d[i] = 1.0 / np.sqrt(H[i, i])
    for i in range(n):
        for j in range(n):
            Hs[i, j] = H[i, j] * d[i] * d[j]
        gs[i] = g[i] * d[i]
        lbs[i] = lb[i] / d[i]
        ubs[i] = ub[i] / d[i]
    for r in range(C.shape[0]):
        for j in range(n):
            Cs[r, j] = C[r, j] * d[j]


@njit
def tight_multipliers(C, l, u, lb, ub, x, z, tol, zt):  # noqa: ANN001, ANN201
    """controllers.qp.tight_multipliers into ``zt``: ``z`` with the multipliers of the bounds b that ``x``
    misses by more than ``tol (1 + |b|)`` set to zero (rows first, then the box, as ProxQP orders them)."""
    n = x.shape[0]
    n_in = l.shape[0]
    for i in range(zt.shape[0]):
        zt[i] = z[i]
    for i in range(n_in):
        if z[i] != 0.0:
            b = u[i] if z[i] > 0.0 else l[i]
            cx = 0.0
            for j in range(n):
                cx += C[i, j] * x[j]
            if not abs(cx - b) <= tol * (1.0 + abs(b)):
                zt[i] = 0.0
    for j in range(n):
        zj = z[n_in + j]
        if zj != 0.0:
            b = ub[j] if zj > 0.0 else lb[j]
            if not abs(x[j] - b) <= tol * (1.0 + abs(b)):
                zt[n_in + j] = 0.0


@njit
def polish_system(H, g, C, l, u, lb, ub, z, K, rhs):  # noqa: ANN001, ANN201
    """The KKT system of controllers.qp.polish on the active set read off ``z``, into ``K`` and ``rhs``.

    Returns its size m (the system is ``K[:m, :m] y = rhs[:m]``, the point ``y[:n]``); a row whose
    multiplier points at an infinite bound is left out, as the reference does. The same rows in the
    same order as the reference builds, so
    that solving it with numpy's LAPACK gives the reference's polished point bit for bit (the
    solve stays in numpy: another LU would round differently, and MPC-NO's line search turns
    rounding into different iterates within its tolerance).
    """
    n = H.shape[0]
    n_in = l.shape[0]
    m = n
    for i in range(n_in):
        if z[i] != 0.0 and math.isfinite(u[i] if z[i] > 0.0 else l[i]):
            m += 1
    for i in range(n):
        if z[n_in + i] != 0.0 and math.isfinite(ub[i] if z[n_in + i] > 0.0 else lb[i]):
            m += 1
    for i in range(m):
        for j in range(m):
            K[i, j] = 0.0
    for i in range(n):
        for j in range(n):
            K[i, j] = H[i, j]
        rhs[i] = -g[i]
    r = n
    for i in range(n_in):
        if z[i] != 0.0:
            b = u[i] if z[i] > 0.0 else l[i]
            if not math.isfinite(b):
                continue
            for j in range(n):
                K[r, j] = C[i, j]
                K[j, r] = C[i, j]
            rhs[r] = b
            r += 1
    for i in range(n):
        zi = z[n_in + i]
        if zi != 0.0:
            b = ub[i] if zi > 0.0 else lb[i]
            if not math.isfinite(b):
                continue
            K[r, i] = 1.0
            K[i, r] = 1.0
            rhs[r] = b
            r += 1
    return m


@njit
def strictly_inside(C, l, u, lb, ub, x, margin):  # noqa: ANN001, ANN201
    """Whether ``x`` satisfies every row and box bound of the QP with room to spare: each finite
    bound b is missed by more than ``margin (1 + |b|)`` (NaN in x gives False)."""
    n = x.shape[0]
    for i in range(n):
        xi = x[i]
        if not math.isfinite(xi):
            return False
        if math.isfinite(lb[i]) and not xi > lb[i] + margin * (1.0 + abs(lb[i])):
            return False
        if math.isfinite(ub[i]) and not xi < ub[i] - margin * (1.0 + abs(ub[i])):
            return False
    for r in range(C.shape[0]):
        cx = 0.0
        for j in range(n):
            cx += C[r, j] * x[j]
        if math.isfinite(l[r]) and not cx > l[r] + margin * (1.0 + abs(l[r])):
            return False
        if math.isfinite(u[r]) and not cx < u[r] - margin * (1.0 + abs(u[r])):
            return False
    return True


@njit
def check_answer(x, H, g, C, lo, hi, lb, ub, lb_tol, ub_tol, c_tol, rows_max, rows_min, nv, N, n, out):  # noqa: ANN001, ANN201
    """The arithmetic of Layout.check_answer: 0 if the answer passes, else 1 (not finite), 2 (bounds),
    3 (constraints), 4 (worse than holding u(k-1)); ``out[0]`` the violation or objective, ``out[1]`` f0.

    ``rows_max`` / ``rows_min``: first row of the soft y_max / y_min block in C, or -1.
    """
    nq = x.shape[0]
    for i in range(nq):
        if not math.isfinite(x[i]):
            return 1
    over = -math.inf
    worst = -math.inf
    for i in range(nq):
        a = lb_tol[i] - x[i]
        b = x[i] - ub_tol[i]
        if a > over:
            over = a
        if b > over:
            over = b
        a = lb[i] - x[i]
        b = x[i] - ub[i]
        if a > worst:
            worst = a
        if b > worst:
            worst = b
    if over > 0.0:
        out[0] = worst
        return 2
    over = -math.inf
    worst = -math.inf
    for r in range(C.shape[0]):
        cx = 0.0
        for j in range(nq):
            cx += C[r, j] * x[j]
        a = lo[r] - c_tol[r] - cx
        b = cx - hi[r] - c_tol[r]
        if a > over:
            over = a
        if b > over:
            over = b
        a = lo[r] - cx
        b = cx - hi[r]
        if a > worst:
            worst = a
        if b > worst:
            worst = b
    if over > 0.0:
        out[0] = worst
        return 3
    f = 0.0
    for i in range(nq):
        hx = 0.0
        for j in range(nq):
            hx += H[i, j] * x[j]
        f += 0.5 * x[i] * hx + g[i] * x[i]
    f0 = 0.0
    if nq > nv:
        z0 = np.zeros(nq)
        for j in range(n):
            need = 0.0
            if rows_max >= 0:
                for p in range(N):
                    t = -hi[rows_max + p * n + j]
                    if t > need:
                        need = t
            if rows_min >= 0:
                for p in range(N):
                    t = lo[rows_min + p * n + j]
                    if t > need:
                        need = t
            z0[nv + j] = need
        for i in range(nq):
            hx = 0.0
            for j in range(nq):
                hx += H[i, j] * z0[j]
            f0 += 0.5 * z0[i] * hx + g[i] * z0[i]
    out[0] = f
    out[1] = f0
    if f > f0 + 1e-7 * (abs(f0) + abs(f)) + 1e-15:
        return 4
    return 0


@njit
def _normal(k, Cs, m_rows, nq, a):  # noqa: ANN001, ANN201
    """The row of one-sided constraint k (row k // 2: C's rows, then the box) into ``a``; its side +1 / -1."""
    r = k // 2
    side = 1.0 if k % 2 == 0 else -1.0
    if r < m_rows:
        for j in range(nq):
            a[j] = side * Cs[r, j]
    else:
        for j in range(nq):
            a[j] = 0.0
        a[r - m_rows] = side
    return side


@njit
def gi_solve(H, g, C, l, u, lb, ub, x):  # noqa: ANN001, ANN201
    """Solve the QP (module docstring) into ``x``; returns ``(status, iterations)``.

    Scaled like the other backends (``x = D xs``, ``D = diag(H)^-1/2``). Status: GI_OK,
    GI_INFEASIBLE (a violated constraint that no step can satisfy), GI_MAX_ITER, GI_BAD_DATA.
    """
    nq = H.shape[0]
    m_rows = C.shape[0]
    n_one = 2 * (m_rows + nq)
    d = np.empty(nq)
    for i in range(nq):
        if not (H[i, i] > 0.0) or not math.isfinite(H[i, i]):
            return GI_BAD_DATA, 0
        d[i] = 1.0 / np.sqrt(H[i, i])
    Hs = np.empty((nq, nq))
    gs = np.empty(nq)
    for i in range(nq):
        for j in range(nq):
            Hs[i, j] = H[i, j] * d[i] * d[j]
        gs[i] = g[i] * d[i]
        if not math.isfinite(gs[i]):
            return GI_BAD_DATA, 0
    Cs = np.empty((m_rows, nq))
    for r in range(m_rows):
        for j in range(nq):
            Cs[r, j] = C[r, j] * d[j]
            if not math.isfinite(Cs[r, j]):
                return GI_BAD_DATA, 0
    bnd = np.empty(n_one)  # the bound of each one-sided constraint: side * a' x <= bnd
    for r in range(m_rows):
        bnd[2 * r] = u[r]
        bnd[2 * r + 1] = -l[r]
    for i in range(nq):
        bnd[2 * (m_rows + i)] = ub[i] / d[i]
        bnd[2 * (m_rows + i) + 1] = -lb[i] / d[i]
    # Violation tolerances in the original units: GI_TOL (1 + |bound|) for rows, and for the box
    # (whose scaled bound is b / d) the same in x, i.e. GI_TOL (1 + |b|) / d in the scaled variables.
    tolk = np.empty(n_one)
    for k in range(n_one):
        if math.isnan(bnd[k]):
            return GI_BAD_DATA, 0
        r = k // 2
        if r < m_rows:
            tolk[k] = GI_TOL * (1.0 + abs(bnd[k]))
        else:
            di = d[r - m_rows]
            tolk[k] = GI_TOL * (1.0 + abs(bnd[k]) * di) / di
    L = np.zeros((nq, nq))
    if not cholesky(Hs, nq, L):
        return GI_BAD_DATA, 0
    x0 = np.empty(nq)
    neg = np.empty(nq)
    for i in range(nq):
        neg[i] = -gs[i]
    chol_solve_vec(L, nq, neg, x0)
    xs = x0.copy()
    # Working set: one-sided constraint ids, their v-space normals (rows) and multipliers.
    act = np.empty(nq, dtype=np.int64)
    Mact = np.empty((nq, nq))
    lam = np.empty(nq)
    in_set = np.zeros(m_rows + nq, dtype=np.bool_)
    nA = 0
    a = np.empty(nq)
    mp = np.empty(nq)
    z = np.empty(nq)
    r_ = np.empty(nq)
    rhs = np.empty(nq)
    Gm = np.empty((nq, nq))
    LG = np.zeros((nq, nq))
    dx = np.empty(nq)
    it = 0
    max_iter = 10 * (n_one + nq) + 10
    status = GI_OK
    while True:
        # The most violated constraint (relative to 1 + |bound|).
        p = -1
        best = 0.0
        for k in range(n_one):
            b = bnd[k]
            if b == math.inf or in_set[k // 2]:
                continue
            if b == -math.inf:
                return GI_INFEASIBLE, it
            r = k // 2
            if r < m_rows:
                ax = 0.0
                for j in range(nq):
                    ax += Cs[r, j] * xs[j]
            else:
                ax = xs[r - m_rows]
            s = (ax if k % 2 == 0 else -ax) - b
            tol = tolk[k]
            if s > tol:
                rel = s / tol
                if rel > best:
                    best = rel
                    p = k
        if p < 0:
            break
        # Its v-space normal m_p = L^-1 n_p.
        _normal(p, Cs, m_rows, nq, a)
        for i in range(nq):
            s = a[i]
            for kk in range(i):
                s -= L[i, kk] * mp[kk]
            mp[i] = s / L[i, i]
        mpmp = 0.0
        for i in range(nq):
            mpmp += mp[i] * mp[i]
        lam_p = 0.0
        while True:
            it += 1
            if it > max_iter:
                return GI_MAX_ITER, it
            # r = (M_A M_A')^-1 M_A m_p and z = m_p - M_A' r.
            if nA > 0:
                for i in range(nA):
                    for j in range(i + 1):
                        s = 0.0
                        for kk in range(nq):
                            s += Mact[i, kk] * Mact[j, kk]
                        Gm[i, j] = s
                        Gm[j, i] = s
                    s = 0.0
                    for kk in range(nq):
                        s += Mact[i, kk] * mp[kk]
                    rhs[i] = s
                if not cholesky(Gm, nA, LG):
                    return GI_INFEASIBLE, it
                chol_solve_vec(LG, nA, rhs, r_)
            for kk in range(nq):
                s = mp[kk]
                for i in range(nA):
                    s -= r_[i] * Mact[i, kk]
                z[kk] = s
            zz = 0.0
            for kk in range(nq):
                zz += z[kk] * z[kk]
            t1 = math.inf
            jb = -1
            for i in range(nA):
                if r_[i] > 0.0:
                    ratio = lam[i] / r_[i]
                    if ratio < t1:
                        t1 = ratio
                        jb = i
            # Current violation of p.
            _normal(p, Cs, m_rows, nq, a)
            s_p = -bnd[p]
            for kk in range(nq):
                s_p += a[kk] * xs[kk]
            t2 = s_p / zz if zz > _DEPENDENT * mpmp else math.inf
            if t2 == math.inf and t1 == math.inf:
                return GI_INFEASIBLE, it
            t = t1 if t1 < t2 else t2
            if t2 < math.inf:
                # Primal step: dv = -t z, dx = L'^-1 dv.
                for i in range(nq - 1, -1, -1):
                    s = -t * z[i]
                    for kk in range(i + 1, nq):
                        s -= L[kk, i] * dx[kk]
                    dx[i] = s / L[i, i]
                for i in range(nq):
                    xs[i] += dx[i]
            for i in range(nA):
                lam[i] -= t * r_[i]
            lam_p += t
            if t2 <= t1:
                act[nA] = p
                for kk in range(nq):
                    Mact[nA, kk] = mp[kk]
                lam[nA] = lam_p
                in_set[p // 2] = True
                nA += 1
                break
            # Drop the blocking constraint jb.
            in_set[act[jb] // 2] = False
            for i in range(jb, nA - 1):
                act[i] = act[i + 1]
                lam[i] = lam[i + 1]
                for kk in range(nq):
                    Mact[i, kk] = Mact[i + 1, kk]
            nA -= 1
    # The exact solution on the final active set, from the KKT system [Hs A'; A 0] [x; y] = [-gs; b] by
    # LU with partial pivoting (better conditioned than the dual's Gram matrix M M'), kept when its
    # multipliers are those of a minimum (y = lam >= 0 up to rounding).
    if nA > 0:
        size = nq + nA
        K = np.zeros((size, size))
        rhs = np.empty(size)
        sol = np.empty(size)
        piv = np.empty(size, dtype=np.int64)
        for i in range(nq):
            for j in range(nq):
                K[i, j] = Hs[i, j]
            rhs[i] = -gs[i]
        for i in range(nA):
            k = act[i]
            _normal(k, Cs, m_rows, nq, a)
            for j in range(nq):
                K[nq + i, j] = a[j]
                K[j, nq + i] = a[j]
            rhs[nq + i] = bnd[k]
        if lu_solve(K, size, rhs, piv, sol):
            ok = True
            for i in range(nA):
                if not (sol[nq + i] >= -1e-9 * (1.0 + abs(lam[i]))):
                    ok = False
            for i in range(nq):
                if not math.isfinite(sol[i]):
                    ok = False
            if ok:
                for i in range(nq):
                    xs[i] = sol[i]
    else:
        for i in range(nq):
            xs[i] = x0[i]
    for i in range(nq):
        x[i] = xs[i] * d[i]
    return status, it


def warm_up() -> None:
    """Compile (or load) this module's kernels for float64 arrays."""
    H = np.eye(2)
    g = np.array([1.0, -1.0])
    C = np.ones((1, 2))
    l, u = np.array([-1.0]), np.array([1.0])
    lb, ub = np.full(2, -np.inf), np.full(2, np.inf)
    x = np.empty(2)
    gi_solve(H, g, C, l, u, lb, ub, x)
    d, Hs, gs, Cs, lbs, ubs = (
        np.empty(2),
        np.empty((2, 2)),
        np.empty(2),
        np.empty((1, 2)),
        np.empty(2),
        np.empty(2),
    )
    scale(H, g, C, lb, ub, d, Hs, gs, Cs, lbs, ubs)
    polish_system(H, g, C, l, u, lb, ub, np.zeros(3), np.empty((5, 5)), np.empty(5))
    tight_multipliers(C, l, u, lb, ub, x, np.zeros(3), 1e-7, np.empty(3))
    strictly_inside(C, l, u, lb, ub, x, 1e-8)
    check_answer(x, H, g, C, l, u, lb, ub, lb, ub, np.ones(1), -1, -1, 2, 1, 2, np.empty(2))
