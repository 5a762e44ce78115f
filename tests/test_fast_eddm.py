"""The EDDM's kernels (models/fast/eddm.py) against the plain NumPy statement of (33)-(36) and differences."""

from __future__ import annotations

import numpy as np
import pytest

from models.eddm import analytic
from models.eddm.analytic import EddmAnalytic
from models.eddm.params import NOMINAL, P1
from models.fast import eddm as fe
from tests import reference

TC = 0.005  # [s]


def _instances(seed: int, count: int = 40):
    """Random states [rad, rad/s], torques [N m], disturbances and input sequences (N = 18, 2 joints)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        x = np.concatenate([rng.uniform(-3.0, 3.0, 2), rng.uniform(-5.0, 5.0, 2)])
        u = rng.uniform(-200.0, 200.0, 2) * np.array([1.0, 0.075])
        v = rng.uniform(-1e-3, 1e-3, 4)
        us = rng.uniform(-1.0, 1.0, (18, 2)) * np.array([200.0, 15.0])
        yield x, u, v, us


def _step(P, x, u, T=TC):
    return np.array(fe.step(P, T, x[0], x[1], x[2], x[3], u[0], u[1]))


@pytest.mark.parametrize("params", [NOMINAL, P1], ids=["nominal", "P1"])
def test_the_euler_step_is_the_reference_model(params):
    """One step of (3) equals tests/reference.py's (M^-1 of the readable (33)-(36) by numpy) to 1e-13."""
    P = fe.params_array(params)
    for x, u, _, _ in _instances(1):
        want = reference.eddm_f(x, u, TC, params)
        np.testing.assert_allclose(_step(P, x, u), want, rtol=1e-13, atol=1e-13)


def test_free_trajectory_and_prediction_are_steps_plus_v():
    """The free trajectory (13) and the prediction (11) are the kernel's own steps with v added after each,
    the held input after n_var samples: the same bits."""
    P = fe.params_array(NOMINAL)
    for x, u, v, us in _instances(2, 20):
        xs, want = x, []
        for _ in range(18):
            xs = _step(P, xs, u) + v
            want.append(xs[:2])
        out = np.empty(40)
        fe.free_into(P, TC, x[0], x[1], x[2], x[3], u[0], u[1], v, 18, out, 4)
        np.testing.assert_array_equal(out[4:], np.ravel(want))
        for n_var in (0, 1, 5, 18):
            xs, want = x, []
            for p in range(18):
                xs = _step(P, xs, us[p] if p < n_var else us[-1]) + v
                want.append(xs[:2])
            Y = np.empty(36)
            fe.predict_into(P, TC, x, us, v, n_var, Y)
            np.testing.assert_allclose(Y, np.ravel(want), rtol=1e-15, atol=1e-15)


def test_jacobians_equal_differences_of_the_step():
    """A, B (20) equal central differences of the kernel's own Euler step."""
    P = fe.params_array(NOMINAL)
    A, B = np.empty((4, 4)), np.empty((4, 2))
    for x, u, _, _ in _instances(3, 20):
        fe.jacobians_into(P, TC, x[0], x[1], x[2], x[3], u[0], u[1], A, B)
        Af, Bf = reference.jacobians_fd(lambda xx, uu: _step(P, xx, uu), x, u)
        np.testing.assert_allclose(A, Af, rtol=1e-6, atol=1e-8)  # the quotient's rounding: ~1e-16 |x| / h
        np.testing.assert_allclose(B, Bf, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(("d", "Nu"), [(0, 1), (0, 2), (1, 3), (3, 2)])
def test_sensitivities_equal_differences_of_the_prediction(d, Nu):
    """MPC-NO's rollout: Y is the prediction (1e-13) and J = dY/dz central differences of it, the inputs
    of (11) for increments z (the first d committed) acting from sample d."""
    P = fe.params_array(NOMINAL)
    rng = np.random.default_rng(d + 10 * Nu)
    for x, _, v, us in _instances(4, 6):
        committed, up = us[:d], us[d]

        def torques(z, committed=committed, up=up):
            dec = up + np.cumsum(z.reshape(Nu, 2), axis=0)
            return np.array([committed[p] if p < d else dec[min(p - d, Nu - 1)] for p in range(18)])

        def predict(z, x=x, v=v, torques=torques):
            Y = np.empty(36)
            fe.predict_into(P, TC, x, torques(z), v, 18, Y)
            return Y

        z = rng.uniform(-5.0, 5.0, 2 * Nu)
        Y, J, S = np.empty(36), np.empty((36, 2 * Nu)), np.empty(8 * Nu)
        fe.sens_into(P, TC, x, torques(z), v, d, Nu, Y, J, S)
        np.testing.assert_allclose(Y, predict(z), rtol=1e-13, atol=1e-13)
        h = 1e-4
        Jf = np.column_stack([(predict(z + h * e) - predict(z - h * e)) / (2 * h) for e in np.eye(2 * Nu)])
        np.testing.assert_allclose(J, Jf, rtol=0, atol=1e-8 * np.abs(J).max())


def test_the_paper_plant_is_euler_with_full_friction():
    """The paper's plant (simulate_euler, 50 steps of 0.1 ms) equals explicit Euler of the readable model
    with Coulomb friction (35), also at rest (sgn(0) = 0), to 1e-12."""
    robot = EddmAnalytic(NOMINAL)
    for x, u, _, _ in _instances(5, 20):
        for xx in (x, np.array([x[0], x[1], 0.0, 0.0])):
            want = xx.copy()
            for _ in range(50):
                q, qd = want[:2], want[2:]
                a = analytic.forward_dynamics(NOMINAL, q, qd, u, coulomb=True)
                want = np.concatenate([q + 1e-4 * qd, qd + 1e-4 * a])
            got = robot.simulate_euler(xx, u, 50, 1e-4)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_accel_derivatives_equal_differences():
    """EddmAnalytic.accel_derivatives (the kernel's Jacobians at T = 1) equal differences of the readable
    forward dynamics."""
    robot = EddmAnalytic(NOMINAL)
    for x, u, _, _ in _instances(6, 10):
        q, qd = x[:2], x[2:]
        a, dq, dqd, Minv = robot.accel_derivatives(q, qd, u)

        def fd(qq, vv, uu):
            return analytic.forward_dynamics(NOMINAL, qq, vv, uu, coulomb=False)

        h = 1e-6
        np.testing.assert_allclose(a, fd(q, qd, u), rtol=1e-12)
        dqf = np.column_stack([(fd(q + h * e, qd, u) - fd(q - h * e, qd, u)) / (2 * h) for e in np.eye(2)])
        dvf = np.column_stack([(fd(q, qd + h * e, u) - fd(q, qd - h * e, u)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(dq, dqf, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(dqd, dvf, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(Minv, np.linalg.inv(analytic.mass_matrix(NOMINAL, q)), rtol=1e-12)
