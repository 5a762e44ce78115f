"""The dynamic matrix M(k) of (21) from the step-response blocks (22), built by the recursion (29).

Sizes are general: a state of nx, nu inputs and n_out outputs (the first n_out states).
"""

from __future__ import annotations

import numpy as np


class StepResponse:
    """Step-response blocks ``M_i = C (I + A + ... + A^(i-1)) B`` of (22), i = 1..N, for fixed sizes.

    The recursion (29), ``P_i = B + A P_(i-1)`` with ``P_0 = 0``, is ``[P_i; I] = Abar [P_(i-1); I]``
    with ``Abar = [[A, B], [0, I]]``, so ``M_i = [C 0] Abar^i [0; I]``. The row blocks
    ``R_i = [C 0] Abar^i`` are built by doubling, ``R_(m+j) = R_j Abar^m``: O(log N) small matrix
    products into preallocated buffers instead of N - 1 (about 9 us instead of 30 us for N = 18).
    Equal to ``step_response_recursive`` up to rounding. ``C`` selects the first ``n_out`` states.

    Parameters
    ----------
    nx, nu : sizes of A (nx, nx) and B (nx, nu).
    N : number of blocks.
    n_out : number of outputs (rows of C).
    """

    def __init__(self, nx: int, nu: int, N: int, n_out: int) -> None:
        n = nx + nu
        self.nx, self.nu, self.N, self.n_out = nx, nu, N, n_out
        self._Ab = np.zeros((n, n))
        self._Ab[nx:, nx:] = np.eye(nu)
        self._R = np.zeros((n_out * (N + 1), n))
        self._R[:n_out, :n_out] = np.eye(n_out)
        schedule = []
        m = 1
        while m < N + 1:
            k = min(m, N + 1 - m)
            schedule.append((n_out * k, n_out * m, n_out * (m + k), m + k < N + 1))
            m += k
        self._schedule = tuple(schedule)
        self._out = self._R[n_out:, nx:]

    def __call__(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``[M_1; ...; M_N]`` stacked, (N n_out, nu); a view into an internal buffer (copy to keep)."""
        nx = self.nx
        Ab = self._Ab
        Ab[:nx, :nx] = A
        Ab[:nx, nx:] = B
        R = self._R
        Ap = Ab
        matmul = np.matmul
        for rows, lo, hi, square in self._schedule:
            matmul(R[:rows], Ap, out=R[lo:hi])
            if square:
                Ap = Ap @ Ap
        return self._out


def step_response(A: np.ndarray, B: np.ndarray, N: int, n_out: int | None = None) -> np.ndarray:
    """Step-response blocks ``M_i`` of (22), i = 1..N, as (N, n_out, nu) (see ``StepResponse``).

    ``n_out`` defaults to ``nu`` (the arm's outputs are its joint angles, one per torque).
    """
    nx, nu = B.shape
    n_out = nu if n_out is None else n_out
    return StepResponse(nx, nu, N, n_out)(A, B).reshape(N, n_out, nu).copy()


def step_response_recursive(A: np.ndarray, B: np.ndarray, N: int, n_out: int | None = None) -> np.ndarray:
    """The recursion (29): ``P1 = B, Pi = B + A P(i-1), M_i = C Pi``, i = 1..N; (N, n_out, nu)."""
    n_out = B.shape[1] if n_out is None else n_out
    out = np.empty((N, n_out, B.shape[1]))
    P = B
    out[0] = P[:n_out]
    for i in range(1, N):
        P = B + A @ P
        out[i] = P[:n_out]
    return out


def dynamic_matrix(S: np.ndarray, Nu: int) -> np.ndarray:
    """Block-Toeplitz dynamic matrix M of (21) from the step-response blocks S (N, n, nu): (nN, nu Nu).

    Block (i, j) is ``M_(i-j+1)`` for i >= j, else 0; the step responses already account for the
    increments being held beyond their sample.
    """
    N, n, nu = S.shape
    flat = S.reshape(N * n, nu)
    M = np.zeros((N * n, nu * Nu))
    for j in range(Nu):
        M[j * n :, j * nu : (j + 1) * nu] = flat[: (N - j) * n]
    return M


