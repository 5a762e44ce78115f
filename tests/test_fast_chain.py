"""The compiled chain kernels (models/fast/chain.py, chain_derivatives.py) equal Pinocchio and EulerModel.

- :func:`models.fast.chain.aba` equals ``pinocchio.aba`` on every arm;
- :func:`models.fast.chain_derivatives.accel_derivatives` equals
  :meth:`models.pinocchio_model.PinocchioModel.accel_derivatives` (``computeABADerivatives``);
- :class:`models.fast.chain.CompiledChainModel` equals :class:`models.robot.EulerModel` on the
  same PinocchioModel: free trajectory, rollout, prediction, Jacobians, rollout with sensitivities.

Matrices are compared relative to their largest entry.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from tests.conftest import ARMS  # noqa: E402

EPS = np.finfo(float).eps

SKEW_MJCF = """
<mujoco model="skew3">
  <worldbody>
    <body name="l1" pos="0 0 0.1" quat="0.9 0.1 0.3 0.2">
      <joint name="j1" type="hinge" axis="1 0 0" armature="0.01" damping="0.5"/>
      <inertial pos="0.05 0.01 0.1" quat="0.8 0.1 -0.4 0.3" mass="1.5" diaginertia="0.02 0.025 0.015"/>
      <body name="l2" pos="0.1 0.2 0.3" quat="0.7 -0.2 0.5 0.1">
        <joint name="j2" type="hinge" axis="0.3 -0.5 0.8"/>
        <inertial pos="0.1 -0.05 0.02" mass="0.8" diaginertia="0.01 0.02 0.015"/>
        <body name="l3" pos="0.2 0 0.1">
          <joint name="j3" type="hinge" axis="0 1 0" damping="0.2" armature="0.002"/>
          <inertial pos="0 0.05 0.1" quat="0.9 0.3 0.1 0.2" mass="0.5" diaginertia="0.004 0.005 0.006"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
"""Three links on an RX, a RevoluteUnaligned and an RY joint, rotated placements and inertias."""


def _arm(name):
    from models.robots import load_robot

    return load_robot(f"menagerie:{name}").controller_model()


def _skew(tmp_path):
    pytest.importorskip("pinocchio")
    from models.pinocchio_model import PinocchioModel

    path = tmp_path / "skew3.xml"
    path.write_text(SKEW_MJCF)
    return PinocchioModel(path, ["j1", "j2", "j3"], 10.0)


def _states(robot, rng, count):
    n = robot.n
    for _ in range(count):
        yield rng.uniform(-2.0, 2.0, n), rng.uniform(-3.0, 3.0, n), rng.uniform(-1.0, 1.0, n) * robot.u_max


def _check_aba(robot):
    from models.fast import chain

    K = chain.chain_constants(robot)
    assert K is not None, "a serial chain of hinges"
    n = robot.n
    for q, qd, tau in _states(robot, np.random.default_rng(0), 200):
        ref = np.array(robot._aba(robot._model, robot._data, q, qd, tau))
        out = np.empty(n)
        chain.accelerations(K, n, q, qd, tau, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * (1.0 + np.abs(ref).max()))


@pytest.mark.parametrize("arm", ARMS)
def test_aba_equals_pinocchio(menagerie, arm):
    """At 200 random states and torques the accelerations equal pinocchio.aba to 1e-12 relative."""
    _check_aba(_arm(arm))


def test_aba_on_rx_unaligned_and_ry_joints(tmp_path):
    """The frame change putting each axis on z (a permutation for RX, RY; a rotation otherwise) is exact."""
    _check_aba(_skew(tmp_path))


def _check_derivatives(robot, count, rng):
    from models.fast import chain, chain_derivatives

    K = chain.chain_constants(robot)
    n = robot.n
    names = ("a", "da/dq", "da/dqd", "M^-1")
    for q, qd, u in _states(robot, rng, count):
        ref = robot.accel_derivatives(q, qd, u)
        out = (np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)))
        chain_derivatives.accel_derivatives(K, n, q, qd, u, *out)
        # Both sides solve with M: beyond 1e-12 only where M's conditioning allows less.
        tol = max(1e-12, 10.0 * np.linalg.cond(robot.mass_matrix(q)) * EPS)
        for name, got, want in zip(names, out, ref, strict=True):
            scale = np.abs(want).max()
            assert np.abs(got - want).max() <= tol * scale, (name, q, qd, u)


@pytest.mark.parametrize("arm", ARMS)
def test_accel_derivatives_equal_pinocchio(menagerie, arm):
    """a, da/dq, da/dqd (viscous friction in) and M^-1 equal computeABADerivatives' at 100 random states.

    To 1e-12 of each output's largest entry on the arms with armature (Panda, xArm7, UR5e, UR10e,
    Lite6: cond(M) <= 140, so 10 cond(M) eps < 1e-12); the iiwa14 and Gen3 have none, cond(M)
    reaches 6e3 and the bound is 10 cond(M) eps (about 1.4e-11): Pinocchio's own M^-1 carries an
    error of that order.
    """
    _check_derivatives(_arm(arm), 100, np.random.default_rng(2))


def test_accel_derivatives_on_rx_unaligned_and_ry_joints(tmp_path):
    """The derivatives on the three-link chain with RX, RevoluteUnaligned and RY joints and friction."""
    _check_derivatives(_skew(tmp_path), 100, np.random.default_rng(3))


def _models(robot):
    from models.fast import compiled_model
    from models.fast.chain import CompiledChainModel

    fast, ref = compiled_model(robot, 0.001), robot.discrete(0.001)
    assert isinstance(fast, CompiledChainModel)
    return fast, ref


def _close(got, want, tol=1e-12):
    """``got`` equals ``want`` to ``tol`` of want's largest entry, with its shape and dtype."""
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_allclose(got, want, rtol=0, atol=tol * max(np.abs(want).max(), 1e-300))


def test_compiled_chain_model_equals_the_generic_euler_model(menagerie):
    """Free trajectory (13), rollout and prediction of the Panda equal models.robot.EulerModel's to 1e-12."""
    robot = _arm("franka_emika_panda")
    fast, ref = _models(robot)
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


@pytest.mark.parametrize("arm", ["franka_emika_panda", "universal_robots_ur10e"])
def test_compiled_jacobians_equal_the_generic_ones(menagerie, arm):
    """A (19) and B (20) at 20 random states and torques equal the generic model's (Pinocchio) to 1e-12."""
    robot = _arm(arm)
    fast, ref = _models(robot)
    n = robot.n
    rng = np.random.default_rng(4)
    for q, qd, u in _states(robot, rng, 20):
        x = np.concatenate([q, qd])
        A, B = fast.jacobians(x, u)
        A_ref, B_ref = ref.jacobians(x, u)
        _close(A, A_ref)
        _close(B, B_ref)
        assert np.all(B[:n] == 0.0)


@pytest.mark.parametrize("arm", ["franka_emika_panda", "universal_robots_ur10e"])
@pytest.mark.parametrize(("d", "Nu"), [(0, 1), (0, 2), (1, 1), (1, 2), (2, 3)])
def test_compiled_rollout_sens_equals_the_generic_one(menagerie, arm, d, Nu):
    """Y and J = dY/dz along (11) equal EulerModel.rollout_sens to 1e-12: delay d, control horizon Nu,
    the disturbance v, N = 90 and N = 3 (fewer samples than d + Nu), inputs as tuples or an array."""
    robot = _arm(arm)
    fast, ref = _models(robot)
    n = robot.n
    rng = np.random.default_rng(10 * d + Nu)
    for N in (90, 3):
        x = np.concatenate([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
        us = [tuple(r) for r in rng.uniform(-0.3, 0.3, (N, n)) * robot.u_max]
        v = rng.uniform(-1e-4, 1e-4, 2 * n)
        Y_ref, J_ref = ref.rollout_sens(x, us, v, d, Nu)
        for inputs in (us, np.array(us)):
            Y, J = fast.rollout_sens(x, inputs, v, d, Nu)
            _close(Y, Y_ref)
            _close(J, J_ref)
            assert np.all(J[: n * d] == 0.0), "nothing before the delay depends on z"
        # v enters Y (and the states the sensitivities are taken at), so the test sees it.
        assert np.abs(fast.rollout_sens(x, us, np.zeros(2 * n), d, Nu)[0] - Y_ref).max() > 1e-9
