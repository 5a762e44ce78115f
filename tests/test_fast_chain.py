"""The compiled articulated-body algorithm (models/fast/chain.py) equals Pinocchio's aba on every arm."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from tests.conftest import ARMS  # noqa: E402


@pytest.mark.parametrize("arm", ARMS)
def test_aba_equals_pinocchio(menagerie, arm):
    """At 200 random states and torques the accelerations equal pinocchio.aba to 1e-12 relative."""
    from models.fast import chain
    from models.robots import load_robot

    robot = load_robot(f"menagerie:{arm}").controller_model()
    K = chain.chain_constants(robot)
    assert K is not None, "every shipped arm is a serial chain of hinges"
    n = robot.n
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(-2.0, 2.0, n)
        qd = rng.uniform(-3.0, 3.0, n)
        tau = rng.uniform(-1.0, 1.0, n) * robot.u_max
        ref = np.array(robot._aba(robot._model, robot._data, q, qd, tau))
        out = np.empty(n)
        chain.accelerations(K, n, q, qd, tau, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * (1.0 + np.abs(ref).max()))


def test_compiled_chain_model_equals_the_generic_euler_model(menagerie):
    """Free trajectory (13), rollout and prediction of the Panda equal models.robot.EulerModel's to 1e-12."""
    from models.fast import compiled_model
    from models.fast.chain import CompiledChainModel
    from models.robots import load_robot

    robot = load_robot("menagerie:franka_emika_panda").controller_model()
    fast, ref = compiled_model(robot, 0.001), robot.discrete(0.001)
    assert isinstance(fast, CompiledChainModel)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-1.0, 1.0, 7), rng.uniform(-1.0, 1.0, 7)])
        u = rng.uniform(-0.3, 0.3, 7) * robot.u_max
        v = rng.uniform(-1e-5, 1e-5, 14)
        U = rng.uniform(-0.3, 0.3, (30, 7)) * robot.u_max
        tol = {"rtol": 0, "atol": 1e-12}
        np.testing.assert_allclose(fast.free_trajectory(x, u, v, 90), ref.free_trajectory(x, u, v, 90), **tol)
        np.testing.assert_allclose(fast.rollout(x, U, v), ref.rollout(x, U, v), **tol)
        np.testing.assert_allclose(fast.f(x, u), ref.f(x, u), **tol)
        us = [tuple(r) for r in U]
        np.testing.assert_allclose(fast.predict(x, us, v, 3), ref.predict(x, us, v, 3), **tol)
