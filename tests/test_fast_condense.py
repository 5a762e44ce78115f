"""The compiled condensation (models.fast.mpc.condense) on a 7-joint Euler model: equal to the reference
Prediction.linearise to 1e-12 (the 7 torque columns run padded to 8 in the kernel)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc.config import MpcConfig
from controllers.mpc.prediction import Prediction
from controllers.mpc.problem import Layout
from models.fast import mpc as fm

N_J = 7
U_MAX = np.linspace(80.0, 12.0, N_J)


class _LinearModel:
    """An EulerModel stand-in whose jacobians are a fixed random (A, B) of the Euler form (3)."""

    def __init__(self, rng: np.random.Generator, T: float = 0.001) -> None:
        n = N_J
        self.n, self.nx, self.Tc = n, 2 * n, T
        A = np.eye(2 * n)
        A[:n, n:] += T * np.eye(n)
        A[n:] += T * rng.normal(0.0, 30.0, (n, 2 * n))
        B = np.zeros((2 * n, n))
        B[n:] = T * rng.normal(0.0, 2.0, (n, n))
        self.A, self.B = A, B

    def jacobians(self, x, u):  # noqa: ANN001, ANN201
        return self.A.copy(), self.B.copy()


@pytest.mark.parametrize("d", [0, 2])
@pytest.mark.parametrize("Nu", [1, 2, 3])
@pytest.mark.parametrize("N", [5, 90])
def test_condense_of_a_7_joint_arm_equals_the_reference(d, Nu, N):
    per_joint = {f: (1.0,) for f in ("psi", "lam")}
    cfg = MpcConfig(N=N, Nu=Nu, delay=d, kernel="python", **per_joint)
    lay = Layout(cfg, N_J, U_MAX)
    rng = np.random.default_rng(100 * d + 10 * Nu + N)
    model = _LinearModel(rng)
    pred = Prediction(model, lay, k1=True)

    class _Prob:
        xs, k, committed = tuple(np.zeros(2 * N_J)), 0, [tuple(np.zeros(N_J))] * (d + 1)

    pred.linearise(_Prob)
    nN, nv = N_J * N, N_J * Nu
    out = (np.empty((nN, nv)), np.empty((nv, nv)), np.empty((nv, nN)), np.empty((N_J, nN)))
    fm.condense(model.A, model.B, d, N, Nu, lay.psi, lay.lam, True, *out)
    for mine, theirs in zip(out, (pred.M, pred.G, pred.MtPsi, pred.K1), strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())
    np.testing.assert_array_equal(out[1], out[1].T)
