"""The compiled EDDM kernels (models/fast/eddm.py) give the reference EddmModel's numbers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from models.eddm.analytic import EddmAnalytic, EddmModel  # noqa: E402
from models.eddm.params import NOMINAL, P1  # noqa: E402
from models.fast import compiled_model  # noqa: E402
from models.fast import eddm as fe  # noqa: E402

TC = 0.005  # [s]


def _instances(seed: int, count: int = 60):
    """Random states [rad, rad/s], torques [N m], disturbances and input sequences (N = 18, 2 joints)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        x = np.concatenate([rng.uniform(-3.0, 3.0, 2), rng.uniform(-5.0, 5.0, 2)])
        u = rng.uniform(-200.0, 200.0, 2) * np.array([1.0, 0.075])
        v = rng.uniform(-1e-3, 1e-3, 4)
        us = [tuple(r) for r in rng.uniform(-1.0, 1.0, (18, 2)) * np.array([200.0, 15.0])]
        yield x, u, v, us


@pytest.mark.parametrize("params", [NOMINAL, P1], ids=["nominal", "P1"])
def test_every_method_is_bit_identical(params):
    """step, f, free trajectory, rollout, Jacobians, predict and the sensitivities equal EddmModel's
    exactly."""
    ref = EddmModel(params, TC)
    fast = fe.CompiledEddmModel(params, TC)
    for x, u, v, us in _instances(1):
        xt, ut = tuple(x), tuple(u)
        assert fast.step_tuple(xt, ut) == ref.step_tuple(xt, ut)
        assert fast.step(*xt, *ut) == ref.step(*xt, *ut)
        np.testing.assert_array_equal(fast.f(x, u), ref.f(x, u))
        np.testing.assert_array_equal(fast.free_trajectory(x, u, v, 18), ref.free_trajectory(x, u, v, 18))
        np.testing.assert_array_equal(fast.rollout(x, np.array(us), v), ref.rollout(x, np.array(us), v))
        for a, b in zip(fast.jacobians(x, u), ref.jacobians(x, u), strict=True):
            np.testing.assert_array_equal(a, b)
        for n_var in (0, 1, 3, 18):
            np.testing.assert_array_equal(fast.predict(x, us, v, n_var), ref.predict(x, us, v, n_var))
        for d, Nu in ((0, 1), (0, 2), (1, 3), (3, 2)):
            for a, b in zip(
                fast.rollout_sens(x, us, v, d, Nu), ref.rollout_sens(x, us, v, d, Nu), strict=True
            ):
                np.testing.assert_array_equal(a, b)


def test_the_euler_plant_kernel_is_bit_identical():
    """simulate_euler with full friction (35) equals EddmAnalytic.simulate_euler exactly, also at qd = 0."""
    robot = EddmAnalytic(NOMINAL)
    P = fe.params_array(NOMINAL)
    for x, u, _, _ in _instances(2, 30):
        for xx in (x, np.array([x[0], x[1], 0.0, 0.0])):
            assert fe.simulate_euler(P, 1e-4, xx, u[0], u[1], 50) == robot.simulate_euler(xx, u, 50, 1e-4)


def test_compiled_model_is_chosen_only_for_the_unmodified_reference(monkeypatch):
    """compiled_model gives the kernels for the EDDM, and the Python model once a reference method is
    swapped."""
    robot = EddmAnalytic(NOMINAL)
    assert isinstance(compiled_model(robot, TC), fe.CompiledEddmModel)
    monkeypatch.setattr(EddmModel, "jacobians", lambda self, x, u: (np.eye(4), np.zeros((4, 2))))
    model = compiled_model(robot, TC)
    assert type(model) is EddmModel
