"""The MPC's kernels and their engine (controllers/mpc/sample.py, optimisers.py, engine.py): optimality,
the chain of fallbacks inside the kernels, the Python QP backends' round trips, the records."""

from __future__ import annotations

import dataclasses
import importlib
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.base import Diagnostics, Reference, StepResult
from controllers.mpc import MpcConfig, MpcNO, MpcNPLa, MpcNPLn
from controllers.mpc import engine as me
from models.eddm.params import NOMINAL
from models.fast import eddm as fe
from tests import reference
from tests.conftest import MPC_KERNELS, as_python

ROOT = Path(__file__).resolve().parents[1]
TC = 0.005  # [s]
U_MAX = np.array(NOMINAL.u_max)  # [N m]
P = fe.params_array(NOMINAL)
GI = "goldfarb-idnani"
PROXSUITE = "proxsuite"


def _ref(q, N: int = 18) -> Reference:
    Q = np.tile(np.asarray(q, dtype=float), (N + 1, 1))
    Q[:, 0] += np.linspace(0.0, 0.05, N + 1)  # a moving reference on joint 1
    return Reference(Q, np.zeros_like(Q), np.zeros_like(Q))


def _instances(seed: int, count: int):
    """Random state, previous torque within the limits and a reference nearby (some far: limits active)."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        x = np.concatenate([rng.uniform(-1.5, 1.5, 2), rng.uniform(-2.0, 2.0, 2)])
        u_prev = rng.uniform(-0.6, 0.6, 2) * U_MAX
        reach = 0.05 if i % 2 else 0.8
        yield x, u_prev, x[:2] + rng.uniform(-reach, reach, 2)


def _step(x, u):
    return np.array(fe.step(P, TC, x[0], x[1], x[2], x[3], u[0], u[1]))


@pytest.mark.parametrize("cfg", [{}, {"delay": 1, "du_max": (30.0, 3.0)}, {"y_max": (1.6, 1.6)}])
def test_mpc_no_reaches_an_optimum_of_7_on_every_backend(cfg):
    """MPC-NO's plan, on the compiled QP and on proxsuite, is an optimum of (7) as tests/reference.py states
    it: the cost each reports is (7) at its plan, the two costs agree, and each plan's KKT residual is within
    what the SQP's stopping rule leaves (a step of tol (1 + max u_max) N m times the curvature, 10x).

    MPC-NO's cost is flat at its optimum (smallest curvature ~1e-8 of the largest), so two exact
    implementations that round differently stop at plans up to ~2e-6 N m apart: plans are not compared.
    """
    tol = 1e-10
    tol_u = tol * (1.0 + U_MAX.max())  # [N m], MpcNO's stopping rule
    for x, u_prev, target in _instances(12, 24):
        ref = _ref(target)
        outs = []
        for solver in (GI, PROXSUITE):
            ctrl = MpcNO(MpcConfig(solver=solver, tol=tol, **cfg))
            ctrl.reset(x, u_prev)
            ctrl.step(x, ref)
            res = ctrl.step(x + 1e-4, ref)
            p = reference.problem_of(ctrl, _step)
            z = ctrl.last_plan
            assert res.diagnostics.cost == pytest.approx(reference.cost(p, z), rel=1e-12, abs=1e-16)
            bound = 10.0 * reference.hessian_norm(p, z) * tol_u + 1e-9  # 1e-9: the difference quotient
            assert reference.kkt_residual(p, z) <= bound
            outs.append(res)
        a, b = outs
        assert b.diagnostics.status == a.diagnostics.status
        assert b.diagnostics.cost == pytest.approx(a.diagnostics.cost, rel=1e-8, abs=1e-15)
        assert b.diagnostics.active == a.diagnostics.active


@pytest.mark.parametrize(
    ("cls", "cfg"),
    [(MpcNPLa, {}), (MpcNPLa, {"nrlin": 10}), (MpcNPLn, {}), (MpcNPLn, {"solver": PROXSUITE}), (MpcNO, {})],
    ids=["npla", "k1", "npln", "npln-proxsuite", "no"],
)
def test_the_python_source_of_the_kernels_gives_the_same_bits(cls, cfg):
    """kernel = 'python' runs the entry kernels' Python source (numba's py_func) over the same compiled
    callees: the same torques, bit for bit, over samples with and without active limits."""
    outs = []
    for kernel in ("compiled", "python"):
        ctrl = cls(MpcConfig(kernel=kernel, **cfg))
        us = []
        for x, u_prev, target in _instances(5, 6):
            ctrl.reset(x, u_prev)
            ctrl.step(x, _ref(target))
            us.append(ctrl.step(x + 1e-4, _ref(target)).u)
        outs.append(np.array(us))
    np.testing.assert_array_equal(outs[1], outs[0])


def test_npln_on_proxsuite_answers_interior_qps_in_the_kernel():
    """MPC-NPLn on proxsuite: a QP whose unconstrained minimiser is strictly feasible is answered in the
    kernel (0 iterations), the others by ProxQP; both agree with the compiled solver's answer to 1e-9 N m."""
    kinds = {"interior": 0, "proxqp": 0}
    for x, u_prev, target in _instances(3, 40):
        outs = []
        for solver in (PROXSUITE, GI):
            ctrl = MpcNPLn(MpcConfig(solver=solver))
            ctrl.reset(x, u_prev)
            ctrl.step(x, _ref(target))
            outs.append(ctrl.step(x + 1e-4, _ref(target)))
        a, b = outs
        kinds["interior" if a.diagnostics.iterations == 0 else "proxqp"] += 1
        np.testing.assert_allclose(a.u, b.u, rtol=1e-12, atol=1e-9)
        assert a.diagnostics.active == b.diagnostics.active
    assert kinds["interior"] >= 5 and kinds["proxqp"] >= 5, kinds
    assert MpcNO(MpcConfig(solver=PROXSUITE)).engine.I[me.ws.I_INTERIOR] == 0  # not for MPC-NO's SQP


def test_a_failing_compiled_qp_falls_back_inside_the_kernels(monkeypatch):
    """The compiled QP solver reporting infeasible: MPC-NPLn hands over to MPC-NPLa in the kernel, and the
    record names the failure; MPC-NO goes down NPLn to NPLa."""
    as_python(monkeypatch, *(importlib.import_module(m) for m in MPC_KERNELS))
    monkeypatch.setattr("controllers.mpc.optimisers.gi_solve", lambda *args: (1, 0))
    x, u_prev, target = next(_instances(8, 1))
    infeasible = "failed (QpSolveError: goldfarb-idnani: infeasible)"
    for cls, text in (
        (MpcNPLn, f"mpc-npla: mpc-npln {infeasible}"),
        (MpcNO, f"mpc-npla: mpc-no {infeasible}; mpc-npln {infeasible}"),
    ):
        ctrl = cls()
        ctrl.reset(x, u_prev)
        res = ctrl.step(x, _ref(target))
        expected = MpcNPLa()
        expected.reset(x, u_prev)
        assert res.diagnostics.fallback == text and res.diagnostics.degraded
        np.testing.assert_array_equal(res.u, expected.step(x, _ref(target)).u)
        assert ctrl.last_plan is None


@pytest.mark.parametrize("cls", [MpcNPLa, MpcNPLn, MpcNO])
@pytest.mark.parametrize("solver", [GI, PROXSUITE])
def test_a_nan_state_holds_the_last_torque(cls, solver):
    """A NaN measurement: every optimiser fails, u(k-1) is held, and the record says so."""
    ctrl = cls(MpcConfig(solver=solver))
    ctrl.reset(np.zeros(4), np.array([5.0, 1.0]))
    res = ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), _ref((0.1, 0.1)))
    np.testing.assert_array_equal(res.u, [5.0, 1.0])
    d = res.diagnostics
    assert d.status == "hold" and d.fallback.startswith("hold u(k-1): ") and d.degraded
    assert d.predicted is None and math.isnan(d.cost)


def test_last_problem_follows_the_samples():
    """last_problem is None after reset, then the last sample's (k = 0, 1, ...), a held one included."""
    ctrl = MpcNPLa()
    ctrl.reset(np.zeros(4), np.zeros(2))
    assert ctrl.last_problem is None
    states = [np.zeros(4), np.full(4, 0.01), np.array([np.nan, 0.0, 0.0, 0.0]), np.zeros(4)]
    for k, x in enumerate(states):
        ctrl.step(x, _ref((0.1, 0.1)))
        prob = ctrl.last_problem
        assert prob.k == k
        np.testing.assert_array_equal(prob.x[1:], x[1:])
    ctrl.reset(np.zeros(4), np.zeros(2))
    assert ctrl.last_problem is None


def test_last_problem_and_history_follow_the_delay():
    """With a delay of 2 the last problem holds the committed torques it was solved with, and the next
    history ends with the torque just computed (u(k-1) + the first planned increment)."""
    x = np.array([0.3, 0.8, 0.5, -1.0])
    ctrl = MpcNPLa(MpcConfig(delay=2))
    ctrl.reset(x, np.array([20.0, 1.0]))
    ctrl.engine.hist[:] = [(0.0, 0.0), (10.0, 1.0), (20.0, -1.0)]
    res = ctrl.step(x, _ref((0.4, 0.9)))
    prob = ctrl.last_problem
    np.testing.assert_array_equal(prob.committed, [(0.0, 0.0), (10.0, 1.0), (20.0, -1.0)])
    np.testing.assert_array_equal(ctrl.engine.hist[-1], res.u)
    np.testing.assert_allclose(res.u, prob.up + ctrl.last_plan[:2], rtol=1e-15)


def test_fast_records_equal_the_dataclasses():
    """The engine's record builders give the same Diagnostics and StepResult as their constructors."""
    pred = np.ones((18, 2))
    args = ("trimmed", 3, ("u_max[0]",), 1.0, 2.0, 3.0, pred, "a note", 0.25, False)
    fast = me._diagnostics(*args)
    assert type(fast) is Diagnostics and vars(fast) == vars(Diagnostics(*args))
    assert list(vars(fast)) == [f.name for f in dataclasses.fields(Diagnostics)]
    u = np.zeros(2)
    res = me._result(u, fast)
    assert type(res) is StepResult and res.u is u and res.diagnostics is fast
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.u = None


def test_results_do_not_share_memory_between_samples():
    """Each sample's torque and prediction are its own arrays: later samples leave them unchanged."""
    ctrl = MpcNPLa()
    ctrl.reset(np.zeros(4), np.zeros(2))
    a = ctrl.step(np.zeros(4), _ref((0.3, 0.1)))
    u, pred = a.u.copy(), a.diagnostics.predicted.copy()
    ctrl.step(np.full(4, 0.05), _ref((-0.3, 0.2)))
    np.testing.assert_array_equal(a.u, u)
    np.testing.assert_array_equal(a.diagnostics.predicted, pred)
    assert a.u.shape == (2,) and pred.shape == (18, 2)


_FIRST_STEP = """
import time
import numpy as np
from controllers.base import Reference
from controllers.mpc import MpcConfig, MpcNO, MpcNPLa, MpcNPLn
from controllers.mpc import sample
Q = np.tile([0.1, 0.2], (19, 1))
ref = Reference(Q, 0 * Q, 0 * Q)
x = np.array([0.0, 0.0, 0.1, 0.0])
for label, make in (
    ("npla", lambda: MpcNPLa()),
    ("k1", lambda: MpcNPLa(MpcConfig(nrlin=10))),
    ("npln", lambda: MpcNPLn()),
    ("no", lambda: MpcNO()),
):
    ctrl = make()
    assert ctrl.kernel == "compiled" and sample.mpc_step.signatures, "not loaded by the constructor"
    ctrl.reset(x, np.zeros(2))
    times = []
    for _ in range(100):
        t0 = time.perf_counter()
        ctrl.step(x, ref)
        times.append(time.perf_counter() - t0)
    print("first-step", label, times[0], float(np.median(times)))
"""


def test_first_step_of_a_fresh_process_is_not_the_kernel_load():
    """In a fresh interpreter the constructor loads the kernels (numba's disk cache: ~0.3 s), not the first
    timed step: that step is within a generous 50 ms (the median is a few us)."""
    cmd = [sys.executable, "-c", _FIRST_STEP]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split()[1:] for line in proc.stdout.split("\n") if line.startswith("first-step")]
    assert [r[0] for r in rows] == ["npla", "k1", "npln", "no"]
    for label, first, median in rows:
        why = f"{label}: first step {float(first) * 1e3:.1f} ms (median {float(median) * 1e6:.1f} us)"
        assert float(first) < 0.05, why


def test_mpc_no_on_a_7_joint_arm_reaches_the_same_optimum_warm_or_cold(menagerie):
    """The Panda at Tc = 1 ms, N = 90: MPC-NO's plan from the arms' default warm start and from the paper's
    constant start are optima of (7) (tests/reference.py: the cost each reports, a KKT residual within what
    the SQP's stopping rule leaves) with costs equal to 1e-8."""
    from models.fast import model as km
    from models.robots import load_robot

    robot = load_robot("menagerie:franka_emika_panda").controller_model()
    n, K, Tc = robot.n, robot.kernel_constants(), 0.001

    def step(x, u):
        out = np.empty(2 * n)
        km.f_into(K, n, Tc, np.asarray(x, dtype=float), np.asarray(u, dtype=float), out)
        return out

    rng = np.random.default_rng(4)
    q0 = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0])
    x = np.concatenate([q0 + rng.uniform(-0.05, 0.05, n), rng.uniform(-0.2, 0.2, n)])
    Q = np.tile(q0 + 0.1, (91, 1))
    ref = Reference(Q, 0 * Q, 0 * Q)
    costs = []
    for warm in (True, False):
        ctrl = MpcNO(MpcConfig(N=90, Nu=2, psi=(10.0,), lam=(1e-4,), warm_start=warm, tol=1e-10), Tc, robot)
        ctrl.reset(x, np.zeros(n))
        for _ in range(3):  # the third sample starts from the shifted second plan when warm
            res = ctrl.step(x, ref)
        p = reference.problem_of(ctrl, step)
        z = ctrl.last_plan
        assert res.diagnostics.status == "ok" and res.diagnostics.fallback is None
        assert res.diagnostics.cost == pytest.approx(reference.cost(p, z), rel=1e-10)
        tol_u = 1e-10 * (1.0 + robot.u_max.max())
        assert reference.kkt_residual(p, z) <= 10.0 * reference.hessian_norm(p, z) * tol_u + 1e-9
        costs.append(res.diagnostics.cost)
    assert costs[0] == pytest.approx(costs[1], rel=1e-8)
