"""Small dense linear algebra for the kernels, written as loops (no BLAS: alignment-independent results).

Sizes here are those of MPC problems (a few to a few dozen unknowns); every routine works in
place on caller-owned arrays and allocates nothing.
"""

from __future__ import annotations

import math

from models.fast import njit


@njit
def cholesky(A, n, L):  # noqa: ANN001, ANN201
    """Lower Cholesky factor of the leading (n, n) block of symmetric ``A`` into ``L``; False if not positive
    definite."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0) or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit
def chol_solve_vec(L, n, b, x):  # noqa: ANN001, ANN201
    """Solve ``L L' x = b`` (leading n entries) with a Cholesky factor from :func:`cholesky`."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit
def chol_solve_cols(L, n, B, m, X):  # noqa: ANN001, ANN201
    """Solve ``L L' X = B`` for the (n, m) leading blocks, column by column (X may alias B)."""
    for c in range(m):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]


@njit
def lu_solve(A, n, b, piv, x):  # noqa: ANN001, ANN201
    """Solve ``A x = b`` (leading (n, n) block, overwritten by its LU factors) by partial pivoting; False if
    singular."""
    for i in range(n):
        x[i] = b[i]
    for k in range(n):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                p = i
        if not (big > 0.0) or not math.isfinite(big):
            return False
        piv[k] = p
        if p != k:
            for c in range(n):
                t = A[k, c]
                A[k, c] = A[p, c]
                A[p, c] = t
            t = x[k]
            x[k] = x[p]
            x[p] = t
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            A[i, k] = f
            if f != 0.0:
                for c in range(k + 1, n):
                    A[i, c] -= f * A[k, c]
                x[i] -= f * x[k]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for c in range(i + 1, n):
            s -= A[i, c] * x[c]
        x[i] = s / A[i, i]
    return True
