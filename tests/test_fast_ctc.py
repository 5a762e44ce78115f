"""The compiled CTC-PID law (models/fast/ctc.py) gives the reference law's torques and states bit for bit."""

from __future__ import annotations

import dataclasses
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("numba")

from controllers import ctc  # noqa: E402
from controllers.base import Diagnostics, Reference, StepResult  # noqa: E402
from controllers.ctc import CtcPid, CtcPid2dof, CtcPid2dofConfig, CtcPidConfig  # noqa: E402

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
        a = ref_ctrl.step(x, ref)
        b = fast.step(x, ref) if rng.random() < 0.5 else cls.step(fast, x, ref)  # the closure, or the class's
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
    """The compiled law's record builder gives the same StepResult and Diagnostics as their constructors."""
    u = np.array([1.0, -2.0])
    for active in ((), ("u_max[0]",), ("u_max[0]", "u_max[1]")):
        fast = ctc._ok_result(u, active, 1.5)
        slow = StepResult(u=u, diagnostics=Diagnostics(active=active, t_opt_us=1.5))
        assert type(fast) is StepResult and fast.u is u
        assert _fields_equal(fast.diagnostics, slow.diagnostics)
        assert fast.diagnostics == slow.diagnostics and fast == slow  # NaN cost: the same default object
        assert repr(fast.diagnostics) == repr(slow.diagnostics)
        back = pickle.loads(pickle.dumps(fast))  # as a sweep's worker process sends it
        assert _fields_equal(back.diagnostics, slow.diagnostics) and np.array_equal(back.u, u)
        with pytest.raises(dataclasses.FrozenInstanceError):
            fast.diagnostics.status = "failed"


def test_only_the_compiled_law_binds_its_step():
    """The compiled controller's step is its kernel closure; the reference path keeps the class's method."""
    for cls, cfg in ((CtcPid, CtcPidConfig), (CtcPid2dof, CtcPid2dofConfig)):
        assert "step" in vars(cls(cfg(kernel="compiled")))
        assert "step" not in vars(cls(cfg(kernel="python")))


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
from models.fast import ctc as fast_ctc
Q = np.array([[0.1, 0.2]])
ref = Reference(Q, 0 * Q, 0 * Q)
x = np.array([0.0, 0.0, 0.1, 0.0])
for cls in (CtcPid, CtcPid2dof):
    ctrl = cls()
    assert ctrl.kernel == "compiled"
    assert fast_ctc.ctc_step.signatures and fast_ctc.ctc2dof_step.signatures, "not loaded by the constructor"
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
