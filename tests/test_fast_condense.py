"""The condensation kernel (controllers/mpc/prediction.py) on a 7-joint Euler model: M (21), G, M' Psi and K1
equal their definitions from tests/reference.py (the 7 torque columns run padded to 8 in the kernel)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc import prediction as kp
from tests import reference

N_J = 7


def _linear_model(rng: np.random.Generator, T: float = 0.001):
    """A fixed random (A, B) of the Euler form (3)."""
    n = N_J
    A = np.eye(2 * n)
    A[:n, n:] += T * np.eye(n)
    A[n:] += T * rng.normal(0.0, 30.0, (n, 2 * n))
    B = np.zeros((2 * n, n))
    B[n:] = T * rng.normal(0.0, 2.0, (n, n))
    return A, B


@pytest.mark.parametrize("d", [0, 2])
@pytest.mark.parametrize("Nu", [1, 2, 3])
@pytest.mark.parametrize("N", [5, 90])
def test_condense_of_a_7_joint_arm_is_the_definition(d, Nu, N):
    """The step response (29) with the delay (32), M (21), G = M' Psi M + Lam (symmetric), M' Psi and the
    first n rows K1 of G^-1 M' Psi (30) equal the matrix-power definitions to 1e-12."""
    n = N_J
    rng = np.random.default_rng(100 * d + 10 * Nu + N)
    A, B = _linear_model(rng)
    psi = np.tile(rng.uniform(1.0, 10.0, n), N)
    lam = np.tile(rng.uniform(1e-4, 1e-2, n), Nu)
    nx, nxa, w = 2 * n, 2 * n + n * d, 8
    Aa, Ba = np.empty((nxa, nxa)), np.zeros((nxa, w))
    kp.augment(A, B, nx, n, d, Aa, Ba)
    flat = np.empty((n * N, n))
    kp.step_response(Aa, Ba, nxa, n, N, np.empty((nxa, w)), np.empty((nxa, w)), flat)
    nN, nv = n * N, n * Nu
    M, G, MtPsi, K1 = np.empty((nN, nv)), np.empty((nv, nv)), np.empty((nv, nN)), np.empty((n, nN))
    kp.condense(flat, n, N, Nu, psi, lam, True, M, G, MtPsi, K1, np.empty((nv, nv)))
    Ar, Br = reference.augment_delay(A, B, d)
    Mr = reference.dynamic_matrix(reference.step_response(Ar, Br, N, n), Nu)
    Gr = Mr.T @ np.diag(psi) @ Mr + np.diag(lam)
    K1r = np.linalg.solve(Gr, Mr.T @ np.diag(psi))[:n]
    for mine, theirs in zip((M, G, MtPsi), (Mr, Gr, Mr.T * psi), strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())
    # K1 is a solve with G: rounding of G (the recursion vs matrix powers: ~1e-16) grows by cond(G).
    tol = 1e-15 * np.linalg.cond(Gr) * np.abs(K1r).max()
    np.testing.assert_allclose(K1, K1r, rtol=0, atol=max(tol, 1e-12 * np.abs(K1r).max()))
    np.testing.assert_array_equal(G, G.T)
