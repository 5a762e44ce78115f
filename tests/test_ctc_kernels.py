"""The CTC kernels (controllers/ctc/kernels.py): their Python source gives the compiled bits, a chain's terms
equal Pinocchio's, the records, and the first step of a fresh process."""

from __future__ import annotations

import dataclasses
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.base import Diagnostics, Reference, StepResult
from controllers.ctc import CtcPid, CtcPid2dof, CtcPid2dofConfig, CtcPidConfig
from controllers.ctc import controller as cc

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("cls", "cfg"),
    [
        (CtcPid, {}),
        (CtcPid, {"anti_windup": True, "coulomb_deadband": 1e-3}),
        (CtcPid2dof, {}),
        (CtcPid2dof, {"anti_windup": True, "feedforward": False}),
    ],
)
def test_the_python_source_gives_the_compiled_bits(cls, cfg):
    """kernel = 'python' (the entry kernel's py_func): over 2000 random states and references (saturating
    ones too) torque, active set, integral and filter agree with the compiled law bit for bit."""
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
        a = ref_ctrl.step(x, ref)
        b = fast.step(x, ref)
        np.testing.assert_array_equal(b.u, a.u)
        assert b.diagnostics.active == a.diagnostics.active and b.diagnostics.status == a.diagnostics.status
        assert fast.integral == ref_ctrl.integral
        np.testing.assert_array_equal(fast.prefilter_state, ref_ctrl.prefilter_state)


def test_non_finite_state_fails_as_the_reference_does():
    """A NaN state gives zero torque and status 'failed', the integral kept, on the compiled law too."""
    ctrl = CtcPid(CtcPidConfig(kernel="compiled"))
    ctrl.reset(np.zeros(4))
    Q = np.array([[0.1, 0.2]])
    ctrl.step(np.array([0.0, 0.0, 0.1, 0.0]), Reference(Q, 0 * Q, 0 * Q))
    before = ctrl.integral
    res = ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), Reference(Q, 0 * Q, 0 * Q))
    assert res.diagnostics.status == "failed" and np.all(res.u == 0.0) and ctrl.integral == before


def _fields_equal(a, b) -> bool:
    """Two records' fields equal (NaN equal to NaN), and the same type."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, float) and math.isnan(va):
            if not (isinstance(vb, float) and math.isnan(vb)):
                return False
        elif va is not vb and va != vb:
            return False
    return True


def test_fast_records_equal_the_dataclasses():
    """The law's record builders give the same StepResult and Diagnostics as their constructors."""
    u = np.array([1.0, -2.0])
    for active in ((), ("u_max[0]",), ("u_max[0]", "u_max[1]")):
        d = cc._diagnostics("ok", 0, active, 0.0, 0.0, 1.5, None, None, math.nan, False)
        fast = cc._result(u, d)
        slow = StepResult(u=u, diagnostics=Diagnostics(active=active, t_opt_us=1.5))
        assert type(fast) is StepResult and fast.u is u
        assert _fields_equal(fast.diagnostics, slow.diagnostics)
        assert fast.diagnostics == slow.diagnostics and fast == slow  # NaN cost: the same default object
        assert repr(fast.diagnostics) == repr(slow.diagnostics)
        back = pickle.loads(pickle.dumps(fast))  # as a sweep's worker process sends it
        assert _fields_equal(back.diagnostics, slow.diagnostics) and np.array_equal(back.u, u)
        with pytest.raises(dataclasses.FrozenInstanceError):
            fast.diagnostics.status = "failed"


def test_a_chains_terms_equal_pinocchios(menagerie):
    """On the Panda the kernel's M(q) and C qd + Fv qd + g (the composite-rigid-body pass) give the torque of
    the law with Pinocchio's M and bias to 1e-9 relative, saturated joints included."""
    from controllers.ctc import kernels as kc
    from models.robots import load_robot

    robot = load_robot("menagerie:franka_emika_panda").controller_model()
    n = robot.n
    ctrl = CtcPid(CtcPidConfig(alpha=(20.0,) * n), 0.001, robot)
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = np.concatenate([rng.uniform(-1.5, 1.5, n), rng.uniform(-2.0, 2.0, n)])
        M, h = np.empty((n, n)), np.empty(n)
        kc.terms(robot.kernel_constants(), n, x, M, h)
        np.testing.assert_allclose(M, robot.mass_matrix(x[:n]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(h, robot.bias(x[:n], x[n:]) + robot.fv * x[n:], rtol=1e-10, atol=1e-10)
        Q = x[:n][None] + rng.uniform(-0.1, 0.1, (1, n))
        ref = Reference(Q, 0 * Q, 0 * Q)
        ctrl.reset(x)
        got = ctrl.step(x, ref).u
        ctrl._P = None  # the same controller on Pinocchio's terms
        ctrl.reset(x)
        want = ctrl.step(x, ref).u
        ctrl._P = robot.kernel_constants()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(robot.u_max).max())


def test_successive_torques_are_distinct_arrays():
    """Each step returns its own torque array: a later step does not overwrite an earlier result."""
    ctrl = CtcPid(CtcPidConfig(kernel="compiled"))
    ctrl.reset(np.zeros(4))
    Q = np.array([[0.3, -0.2]])
    a = ctrl.step(np.zeros(4), Reference(Q, 0 * Q, 0 * Q))
    kept = a.u.copy()
    b = ctrl.step(np.array([0.1, 0.1, 0.5, 0.5]), Reference(-Q, 0 * Q, 0 * Q))
    np.testing.assert_array_equal(a.u, kept)
    assert not np.array_equal(a.u, b.u)


_FIRST_STEP = """
import time
import numpy as np
from controllers.base import Reference
from controllers.ctc import CtcPid, CtcPid2dof
from controllers.ctc import kernels as fast_ctc
Q = np.array([[0.1, 0.2]])
ref = Reference(Q, 0 * Q, 0 * Q)
x = np.array([0.0, 0.0, 0.1, 0.0])
for cls in (CtcPid, CtcPid2dof):
    ctrl = cls()
    assert ctrl.kernel == "compiled"
    kernel = fast_ctc.ctc2dof_step if cls is CtcPid2dof else fast_ctc.ctc_step
    assert kernel.signatures, "not loaded by the constructor"
    ctrl.reset(x)
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        ctrl.step(x, ref)
        times.append(time.perf_counter() - t0)
    print(cls.name, times[0], float(np.median(times)))
"""


def test_first_step_of_a_fresh_process_is_not_the_kernel_load():
    """In a fresh interpreter the constructor loads the kernels (numba's disk cache: ~0.3 s), not the first
    timed step: that step is within a generous 50 ms (the median is a few us)."""
    cmd = [sys.executable, "-c", _FIRST_STEP]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    rows = [line.split() for line in lines if line.startswith("ctc-pid")]
    assert [r[0] for r in rows] == ["ctc-pid", "ctc-pid2dof"]
    for name, first, median in rows:
        why = f"{name}: first step {float(first) * 1e3:.1f} ms (median {float(median) * 1e6:.1f} us)"
        assert float(first) < 0.05, why
