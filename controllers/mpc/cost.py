"""The MPC's cost (7), written once: its value, its Gauss-Newton Hessian and gradient, the soft limits.

Every optimiser (MPC-NPLa, MPC-NPLn, MPC-NO) and the peers' problem description evaluate the cost
through :func:`cost`; :func:`hessian` is ``M' Psi M + Lam`` of (24) for the dynamic matrix M (21)
or the sensitivity J of MPC-NO's prediction, with :func:`gradient` ``M' Psi r``. Flat
trajectories are sample-major, ``[y_1(k+1), ..., y_n(k+1), y_1(k+2), ...]`` (nN,), as the weights
``psi`` (nN,) and ``lam`` (n Nu,) tiled over the horizons.

The functions are numba kernels whose source is plain arithmetic: :func:`cost`'s ``py_func`` also
runs on CasADi symbols (:mod:`controllers.peers.problem`).
"""

from __future__ import annotations

import math

from models.fast import njit


@njit
def cost(psi, lam, r, z):  # noqa: ANN001, ANN201
    """J of (7) from the output residual ``r = Yref - Y`` (nN,) and the increments ``z`` (n Nu,):
    ``sum_i r_i psi_i r_i + sum_j z_j lam_j z_j``, each sum in index order."""
    s1 = 0.0
    for i in range(len(r)):
        s1 += r[i] * (psi[i] * r[i])
    s2 = 0.0
    for j in range(len(z)):
        s2 += z[j] * (lam[j] * z[j])
    return s1 + s2


@njit
def soft_penalty(ymax, ymin, has_max, has_min, rho, n, Y, phi):  # noqa: ANN001, ANN201
    """``phi`` plus the soft output limits' penalty ``rho (eps + eps^2)`` per joint and limit, added in
    turn, ``eps`` the joint's largest violation over the horizon (0 inside)."""
    N = Y.shape[0] // n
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
def merit(psi, lam, ymax, ymin, has_max, has_min, rho, n, Yref, Y, z, r):  # noqa: ANN001, ANN201
    """The cost (7) of the prediction ``Y`` plus the soft-limit penalty (``r``: scratch for Yref - Y)."""
    for i in range(len(Y)):
        r[i] = Yref[i] - Y[i]
    return soft_penalty(ymax, ymin, has_max, has_min, rho, n, Y, cost(psi, lam, r, z))


@njit
def hessian(M, n, psi, lam, G):  # noqa: ANN001, ANN201
    """``G = M' Psi M + Lam`` (nv, nv) of (24) for M (nN, nv), n joints: the dynamic matrix (21) or the
    sensitivity of MPC-NO's prediction, both block lower triangular (output block p depends on no
    move after p).

    G is symmetric: its lower triangle, each entry summed over the rows in order from 0.0,
    ``G[a, c] += M[i, a] (M[i, c] psi_i)`` (from column a's first block on: the rows above are exact
    zeros), then mirrored; the rows are the outer loop, so that the inner loop updates independent
    entries (it vectorises) instead of one running sum per entry.
    """
    nN, nv = M.shape
    for a in range(nv):
        for c in range(a + 1):
            G[a, c] = 0.0
    for i in range(nN):
        p = psi[i]
        Mi = M[i]
        for a in range(min(nv, n * (i // n + 1))):
            ma = Mi[a]
            Ga = G[a]
            for c in range(a + 1):
                Ga[c] += ma * (Mi[c] * p)
    for a in range(nv):
        for c in range(a):
            G[c, a] = G[a, c]
        G[a, a] += lam[a]


@njit
def gradient(M, psi, r, b):  # noqa: ANN001, ANN201
    """``b = M' Psi r`` (nv,) for M (nN, nv), each entry summed over the rows in order."""
    nN, nv = M.shape
    for a in range(nv):
        b[a] = 0.0
    for i in range(nN):
        p = psi[i]
        ri = r[i]
        for a in range(nv):
            b[a] += (M[i, a] * p) * ri


@njit
def predicted(M, x, Y0, out):  # noqa: ANN001, ANN201
    """``out = Y0 + M x`` (15) for the first nv entries of ``x``, each product summed in order."""
    nN, nv = M.shape
    for i in range(nN):
        s = 0.0
        for c in range(nv):
            s += M[i, c] * x[c]
        out[i] = Y0[i] + s


@njit
def active(umax, du, has_du, ymax, ymin, has_max, has_min, Nu, up, dU, Y, out):  # noqa: ANN001, ANN201
    """The codes (kind * n + joint of :data:`controllers.mpc.workspace.ACTIVE_KINDS`) of the constraints
    of (7)/(23) active within 1e-7 relative at a plan ``dU`` and its outputs ``Y``, into ``out``; their
    count."""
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
