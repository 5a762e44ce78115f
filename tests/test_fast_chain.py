"""The compiled chain kernels (models/fast/chain.py, chain_derivatives.py) against Pinocchio.

- :func:`models.fast.chain.aba` equals ``pinocchio.aba`` on every arm;
- :func:`models.fast.chain_derivatives.accel_derivatives` equals
  :meth:`models.pinocchio_model.PinocchioModel.accel_derivatives` (``computeABADerivatives``);
- the Euler model (3) the MPC runs on (steps, free trajectory, prediction, Jacobians, rollout with
  sensitivities, :mod:`models.fast.model`) equals explicit Euler of Pinocchio's forward dynamics, its
  derivatives, and central differences.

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


T = 0.001  # [s]


def _euler(robot, x, u, v):
    """One Euler step (3) of Pinocchio's forward dynamics (viscous friction only), v added: (2n,)."""
    n = robot.n
    a = robot.forward_dynamics(x[:n], x[n:], u, coulomb=False)
    return np.concatenate([x[:n] + T * x[n:], x[n:] + T * a]) + v


def _close(got, want, tol=1e-12):
    """``got`` equals ``want`` to ``tol`` of want's largest entry, with its shape and dtype."""
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_allclose(got, want, rtol=0, atol=tol * max(np.abs(want).max(), 1e-300))


def test_the_chain_euler_model_equals_pinocchios(menagerie):
    """One step, the free trajectory (13) and the prediction (11) of the Panda equal explicit Euler of
    pinocchio's forward dynamics to 1e-12."""
    from models.fast import model

    robot = _arm("franka_emika_panda")
    P, n = robot.kernel_constants(), robot.n
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
        u = rng.uniform(-0.3, 0.3, n) * robot.u_max
        v = rng.uniform(-1e-5, 1e-5, 2 * n)
        U = rng.uniform(-0.3, 0.3, (30, n)) * robot.u_max
        f = np.empty(2 * n)
        model.f_into(P, n, T, x, u, f)
        _close(f, _euler(robot, x, u, np.zeros(2 * n)))
        out = np.empty(n * 30)
        model.free_into(P, n, T, x, u, v, 30, out, 0)
        xs, want = x, []
        for _ in range(30):
            xs = _euler(robot, xs, u, v)
            want.append(xs[:n])
        _close(out, np.ravel(want))
        model.predict_into(P, n, T, x, U, v, 3, out)
        xs, want = x, []
        for p in range(30):
            xs = _euler(robot, xs, U[min(p, 2)] if p < 3 else U[-1], v)
            want.append(xs[:n])
        _close(out, np.ravel(want))


@pytest.mark.parametrize("arm", ["franka_emika_panda", "universal_robots_ur10e"])
def test_chain_jacobians_equal_pinocchios_derivatives(menagerie, arm):
    """A (19) and B (20) at 20 random states and torques equal I + T [[0, I], [da/dq, da/dqd]] and
    [0; T M^-1] from Pinocchio's computeABADerivatives to 1e-12."""
    from models.fast import model

    robot = _arm(arm)
    P, n = robot.kernel_constants(), robot.n
    rng = np.random.default_rng(4)
    for q, qd, u in _states(robot, rng, 20):
        x = np.concatenate([q, qd])
        A, B = np.empty((2 * n, 2 * n)), np.empty((2 * n, n))
        model.jacobians_into(P, n, T, x, u, A, B)
        _, dq, dv, Minv = robot.accel_derivatives(q, qd, u)
        I = np.eye(n)
        A_ref = np.block([[I, T * I], [T * dq, I + T * dv]])
        B_ref = np.vstack([np.zeros((n, n)), T * Minv])
        tol = max(1e-12, 10.0 * np.linalg.cond(robot.mass_matrix(q)) * EPS)
        _close(A, A_ref, tol)
        _close(B, B_ref, tol)
        assert np.all(B[:n] == 0.0)


@pytest.mark.parametrize("arm", ["franka_emika_panda", "universal_robots_ur10e"])
@pytest.mark.parametrize(("d", "Nu"), [(0, 1), (0, 2), (1, 1), (1, 2), (2, 3)])
def test_chain_rollout_sens_is_the_prediction_and_its_derivative(menagerie, arm, d, Nu):
    """Y along (11) equals the prediction to 1e-12 and J = dY/dz central differences of it (1e-6 of its
    largest entry): delay d, control horizon Nu, the disturbance v, N = 90 and N = 3 (fewer samples than
    d + Nu); nothing before the delay depends on z."""
    from models.fast import model

    robot = _arm(arm)
    P, n = robot.kernel_constants(), robot.n
    rng = np.random.default_rng(10 * d + Nu)
    for N in (90, 3):
        x = np.concatenate([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
        base = rng.uniform(-0.3, 0.3, (N, n)) * robot.u_max
        v = rng.uniform(-1e-4, 1e-4, 2 * n)

        def torques(z, base=base, N=N):
            dec = base[min(d, N - 1)] + np.cumsum(z.reshape(Nu, n), axis=0)
            return np.array([base[p] if p < d else dec[min(p - d, Nu - 1)] for p in range(N)])

        def predict(z, N=N, x=x, v=v, torques=torques):
            Y = np.empty(n * N)
            model.predict_into(P, n, T, x, torques(z), v, N, Y)
            return Y

        z = rng.uniform(-1.0, 1.0, n * Nu)
        Y, J = np.empty(n * N), np.empty((n * N, n * Nu))
        model.sens_into(P, n, T, x, torques(z), v, d, Nu, Y, J, np.empty(4 * n * Nu))
        _close(Y, predict(z))
        h = 1e-4
        Jf = np.column_stack([(predict(z + h * e) - predict(z - h * e)) / (2 * h) for e in np.eye(n * Nu)])
        _close(J, Jf, 1e-6)
        assert np.all(J[: n * d] == 0.0), "nothing before the delay depends on z"
