"""The compiled CTC-PID law (models/fast/ctc.py) gives the reference law's torques and states bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from controllers.base import Reference  # noqa: E402
from controllers.ctc import CtcPid, CtcPid2dof, CtcPid2dofConfig, CtcPidConfig  # noqa: E402


@pytest.mark.parametrize(
    ("cls", "cfg"),
    [
        (CtcPid, {}),
        (CtcPid, {"anti_windup": True, "coulomb_deadband": 1e-3}),
        (CtcPid2dof, {}),
        (CtcPid2dof, {"anti_windup": True, "feedforward": False}),
    ],
)
def test_compiled_law_is_bit_identical(cls, cfg):
    """Over 2000 random states and references (saturating ones too) torque, active set, integral and filter
    agree."""
    config_cls = CtcPidConfig if cls is CtcPid else CtcPid2dofConfig
    ref_ctrl = cls(config_cls(kernel="python", **cfg))
    fast = cls(config_cls(kernel="compiled", **cfg))
    assert fast.kernel == "compiled" and ref_ctrl.kernel == "python"
    rng = np.random.default_rng(5)
    x0 = np.array([0.2, -0.3, 0.0, 0.0])
    ref_ctrl.reset(x0)
    fast.reset(x0)
    for _ in range(2000):
        x = rng.uniform(-2.0, 2.0, 4)
        Q = rng.uniform(-3.0, 3.0, (1, 2))
        ref = Reference(Q, 2.0 * Q, 5.0 * Q)
        a, b = ref_ctrl.step(x, ref), fast.step(x, ref)
        np.testing.assert_array_equal(b.u, a.u)
        assert b.diagnostics.active == a.diagnostics.active and b.diagnostics.status == a.diagnostics.status
        assert fast.integral == ref_ctrl.integral
        if cls is CtcPid2dof:
            assert fast.prefilter.state == ref_ctrl.prefilter.state


def test_non_finite_state_fails_as_the_reference_does():
    """A NaN state gives zero torque and status 'failed', the integral kept, on the compiled law too."""
    ctrl = CtcPid(CtcPidConfig(kernel="compiled"))
    ctrl.reset(np.zeros(4))
    Q = np.array([[0.1, 0.2]])
    ctrl.step(np.array([0.0, 0.0, 0.1, 0.0]), Reference(Q, 0 * Q, 0 * Q))
    before = ctrl.integral
    res = ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), Reference(Q, 0 * Q, 0 * Q))
    assert res.diagnostics.status == "failed" and np.all(res.u == 0.0) and ctrl.integral == before
