"""The MPC's compiled path (controllers/mpc/compiled.py, models/fast/mpc.py) equals the reference path."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests import reference_mpc

pytest.importorskip("numba")

from controllers.base import Diagnostics, Reference, StepResult  # noqa: E402
from controllers.mpc import MpcConfig, MpcNO, MpcNPLa, MpcNPLn, compiled  # noqa: E402
from controllers.mpc.prediction import Prediction  # noqa: E402
from controllers.mpc.problem import Layout  # noqa: E402
from models.eddm.analytic import EddmModel  # noqa: E402
from models.eddm.params import NOMINAL  # noqa: E402
from models.fast import mpc as fm  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TC = 0.005  # [s]
U_MAX = np.array(NOMINAL.u_max)  # [N m]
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


def _pair(cls, **cfg):
    return cls(MpcConfig(kernel="python", **cfg)), cls(MpcConfig(kernel="compiled", **cfg))


CONFIGS = [
    (MpcNPLa, {}),
    (MpcNPLa, {"nrlin": 5}),
    (MpcNPLa, {"npla_gain": "solve", "delay": 2, "du_max": (40.0, 2.0)}),
    (MpcNPLa, {"t_ref": 0.9, "Nu": 3}),
    (MpcNPLn, {"solver": GI}),
    (MpcNPLn, {"solver": GI, "delay": 1, "du_max": (30.0, 3.0)}),
    (MpcNPLn, {"solver": GI, "y_max": (1.6, 1.6), "y_min": (-1.6, -1.6)}),
    (MpcNPLn, {"solver": PROXSUITE}),
    (MpcNPLn, {"solver": "daqp", "Nu": 3}),
    (MpcNO, {"solver": PROXSUITE, "tol": 1e-12}),
]


@pytest.mark.parametrize(("cls", "cfg"), CONFIGS, ids=lambda v: getattr(v, "name", None) or str(v))
def test_one_step_equals_the_reference_path(cls, cfg):
    """From the same state, history and reference, torque, plan, prediction and cost agree to 1e-12."""
    if cfg.get("solver") == "daqp":
        pytest.importorskip("daqp")
    for x, u_prev, target in _instances(11, 24):
        ref = _ref(target)
        results = []
        for ctrl in _pair(cls, **cfg):
            assert ctrl.kernel in ("python", "compiled")
            ctrl.reset(x, u_prev)
            ctrl.step(x, ref)  # v(k) from a second sample
            results.append((ctrl.step(x + 1e-4, ref), ctrl.last_plan))
        (a, pa), (b, pb) = results
        np.testing.assert_allclose(b.u, a.u, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(pb, pa, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(b.diagnostics.predicted, a.diagnostics.predicted, rtol=1e-12, atol=1e-14)
        assert b.diagnostics.cost == pytest.approx(a.diagnostics.cost, rel=1e-10, abs=1e-16)
        assert b.diagnostics.active == a.diagnostics.active
        assert (
            b.diagnostics.status == a.diagnostics.status and b.diagnostics.fallback == a.diagnostics.fallback
        )


@pytest.mark.parametrize("cfg", [{}, {"delay": 1, "du_max": (30.0, 3.0)}, {"y_max": (1.6, 1.6)}])
def test_fused_mpc_no_reaches_the_reference_optimum(cfg):
    """The fused SQP (compiled QP) and the Python SQP on the same QP solver both reach an optimum of (7),
    judged by the plain statement of the problem in tests/reference_mpc.py: the cost each reports is
    (7) at its plan, the two costs agree, and each plan's KKT residual is within what the SQP's stopping
    rule leaves (a step of tol (1 + max u_max) N m times the curvature, 10x).

    MPC-NO's cost is flat at its optimum (smallest curvature ~1e-8 of the largest), so two exact
    implementations that round differently stop at plans up to ~2e-6 N m apart: plans are not compared.
    """
    model = EddmModel(NOMINAL, TC)

    def step(x, u):
        return model.step(*x, *u)

    tol = 1e-10
    tol_u = tol * (1.0 + U_MAX.max())  # [N m], MpcNO's stopping rule
    for x, u_prev, target in _instances(12, 24):
        ref = _ref(target)
        outs = []
        for ctrl in _pair(MpcNO, solver=GI, tol=tol, **cfg):
            ctrl.reset(x, u_prev)
            ctrl.step(x, ref)
            res = ctrl.step(x + 1e-4, ref)
            p = reference_mpc.problem_of(ctrl, step)
            z = ctrl.last_plan
            assert res.diagnostics.cost == pytest.approx(reference_mpc.cost(p, z), rel=1e-12, abs=1e-16)
            bound = 10.0 * reference_mpc.hessian_norm(p, z) * tol_u + 1e-9  # 1e-9: the difference quotient
            assert reference_mpc.kkt_residual(p, z) <= bound
            outs.append(res)
        a, b = outs
        assert b.diagnostics.status == a.diagnostics.status
        assert b.diagnostics.cost == pytest.approx(a.diagnostics.cost, rel=1e-8, abs=1e-15)
        assert b.diagnostics.active == a.diagnostics.active


class _Plant:
    """The analytic model at Tp = 0.1 ms with a constant extra torque (the reference's EulerPlant of
    test_mpc)."""

    def __init__(self, tau=(2.0, 0.5)):
        self.model = EddmModel(NOMINAL, 1e-4)
        self.x = (0.0, 0.0, 0.0, 0.0)
        self.tau = tau

    def step(self, u):
        q1, q2, w1, w2 = self.x
        u1, u2 = float(u[0]) + self.tau[0], float(u[1]) + self.tau[1]
        for _ in range(50):
            q1, q2, w1, w2 = self.model.step(q1, q2, w1, w2, u1, u2)
        self.x = (q1, q2, w1, w2)
        return np.array(self.x)


def _closed_loop(ctrl, samples: int = 150):
    N = ctrl.horizon
    t = np.arange(samples + N + 1) * TC
    s = np.clip((t - 0.15) / 0.5, 0.0, 1.0)[:, None]
    q_ref = np.array([1.13, 1.10]) * (3 * s**2 - 2 * s**3)
    plant = _Plant()
    x = np.zeros(4)
    ctrl.reset(x, np.zeros(2))
    us = []
    for k in range(samples):
        Q = q_ref[k : k + N + 1]
        us.append(ctrl.step(x, Reference(Q, 0 * Q, 0 * Q)).u)
        x = plant.step(us[-1])
    return np.array(us)


@pytest.mark.parametrize(
    ("cls", "cfg"),
    [
        (MpcNPLa, {}),
        (MpcNPLa, {"nrlin": 10}),
        (MpcNPLn, {"solver": PROXSUITE}),
        (MpcNPLn, {"solver": GI, "delay": 1}),
        (MpcNO, {"solver": PROXSUITE}),
    ],
    ids=["npla", "k1", "npln-proxsuite", "npln-gi-delay", "no-proxsuite"],
)
def test_closed_loop_equals_the_reference_path(cls, cfg):
    """150 closed-loop samples with the cubic move: the torques of both paths agree to 1e-11 of the limits."""
    a, b = (_closed_loop(c) for c in _pair(cls, **cfg))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-11 * U_MAX.max())
    if cls is MpcNO:  # its line search sees every rounding: the compiled pieces keep numpy's arithmetic
        np.testing.assert_array_equal(b, a)


def test_fused_npln_answers_interior_qps_itself_and_hands_the_others_to_proxsuite():
    """MPC-NPLn on proxsuite: the fused kernel answers a QP whose unconstrained minimiser is strictly
    feasible (0 QP iterations) and hands the others to ProxQP; both kinds of sample agree with the
    reference path (instances of two samples, half with a far target: torque limits active)."""
    py, co = _pair(MpcNPLn, solver=PROXSUITE)
    assert co.fused.I[fm.I_INTERIOR] == 1 and py.fused is None
    kinds = {"interior": 0, "proxqp": 0}
    for x, u_prev, target in _instances(3, 40):
        ref = _ref(target)
        for ctrl in (py, co):
            ctrl.reset(x, u_prev)
            ctrl.step(x, ref)
        a, b = py.step(x + 1e-4, ref), co.step(x + 1e-4, ref)
        inside = co.fused.I[fm.I_QP_DONE] == 1
        kinds["interior" if inside else "proxqp"] += 1
        assert (b.diagnostics.iterations == 0) if inside else (b.diagnostics.iterations > 0)
        # The reference path's answers carry ProxQP's tolerance where its polish did not apply: 1e-9 N m.
        np.testing.assert_allclose(b.u, a.u, rtol=1e-12, atol=1e-9)
        if inside:  # the kernel's answer is the unconstrained minimiser, exact to rounding: H x + g = 0
            H, g = co.fused._qp_views[:2]
            qx = co.fused.layout.view("qx")
            assert np.abs(H @ qx + g).max() <= 1e-12 * np.abs(g).max()
        assert b.diagnostics.active == a.diagnostics.active
    assert kinds["interior"] >= 5 and kinds["proxqp"] >= 5, kinds
    assert MpcNPLn(MpcConfig(solver=GI)).fused.I[fm.I_INTERIOR] == 0  # its own QP solver does that anyway


@pytest.mark.parametrize(("d", "Nu"), [(0, 1), (0, 3), (2, 3), (4, 2)])
def test_array_inputs_equal_the_reference_inputs(d, Nu):
    """CompiledPrediction._inputs (the arms' rollouts) gives Prediction.inputs' torques bit for bit,
    the torque history of a delay included."""
    ctrl = MpcNO(MpcConfig(kernel="compiled", delay=d, Nu=Nu, solver=PROXSUITE))
    rng = np.random.default_rng(d + Nu)
    x = np.array([0.3, -0.2, 0.5, 0.1])
    ref = _ref([0.5, 0.1])
    ctrl.reset(x, np.array([20.0, -3.0]))
    for _ in range(d + 2):  # fill the history with the controller's own torques
        ctrl.step(x, ref)
    prob = ctrl._last_problem
    for _ in range(5):
        z = rng.uniform(-5.0, 5.0, 2 * Nu)
        want = np.array(Prediction.inputs(ctrl.prediction, prob, z))
        np.testing.assert_array_equal(ctrl.prediction._inputs(prob, z), want)


@pytest.mark.parametrize("d", [0, 1, 3])
@pytest.mark.parametrize("Nu", [1, 2, 3])
def test_condense_equals_the_reference_linearisation(d, Nu):
    """M (21), M' Psi, G and K1 of the kernel equal Prediction.linearise's to 1e-12 relative."""
    cfg = MpcConfig(delay=d, Nu=Nu, kernel="python")
    lay = Layout(cfg, 2, U_MAX)
    model = EddmModel(NOMINAL, TC)
    pred = Prediction(model, lay, k1=True)
    rng = np.random.default_rng(d + 10 * Nu)
    x = np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.uniform(-2.0, 2.0, 2)])
    u = tuple(rng.uniform(-0.5, 0.5, 2) * U_MAX)

    class _Prob:
        xs, k, committed = tuple(x), 0, [u] * (d + 1)

    pred.linearise(_Prob)
    A, B = model.jacobians(x, u)
    nN, nv = 2 * cfg.N, 2 * Nu
    out = (np.empty((nN, nv)), np.empty((nv, nv)), np.empty((nv, nN)), np.empty((2, nN)))
    fm.condense(A, B, d, cfg.N, Nu, lay.psi, lay.lam, True, *out)
    for mine, theirs in zip(out, (pred.M, pred.G, pred.MtPsi, pred.K1), strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())


def test_last_problem_and_history_match_the_reference():
    """The fused path's last_problem (x, v(k), reference, free trajectory, history) is the reference's."""
    x = np.array([0.3, 0.8, 0.5, -1.0])
    probs = []
    for ctrl in _pair(MpcNPLa, delay=2):
        ctrl.reset(x, np.array([20.0, 1.0]))
        ctrl.history.rows = [(0.0, 0.0), (10.0, 1.0), (20.0, -1.0)]
        ctrl.step(x, _ref((0.4, 0.9)))
        ctrl.step(x + 1e-3, _ref((0.4, 0.9)))
        probs.append(ctrl.last_problem)
        assert ctrl.history.rows[-1] == tuple(ctrl.last_plan[:2] + np.array(probs[-1].up))
    a, b = probs
    assert b.k == a.k and b.xs == a.xs and b.v == a.v
    np.testing.assert_allclose(np.array(b.committed), np.array(a.committed), rtol=1e-13)
    np.testing.assert_allclose(b.up, a.up, rtol=1e-13)
    np.testing.assert_array_equal(b.Yref, a.Yref)
    np.testing.assert_allclose(b.Y0, a.Y0, rtol=1e-13)


@pytest.mark.parametrize("cls", [MpcNPLa, MpcNPLn, MpcNO])
def test_a_failed_fused_optimiser_goes_down_the_python_chain(cls):
    """A NaN state makes the fused optimiser fail: the Python stages follow and u(k-1) is held, as on the
    reference."""
    cfg = {} if cls is MpcNPLa else {"solver": GI}
    outs = []
    for ctrl in _pair(cls, **cfg):
        ctrl.reset(np.zeros(4), np.array([5.0, 1.0]))
        outs.append(ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), _ref((0.1, 0.1))))
    a, b = outs
    np.testing.assert_array_equal(b.u, [5.0, 1.0])
    assert b.diagnostics.status == "hold" and b.diagnostics.fallback.startswith("hold u(k-1)")
    assert b.diagnostics.degraded and a.diagnostics.degraded


def test_last_problem_follows_the_samples():
    """last_problem is None after reset, then the last sample's (k = 0, 1, ...), on the fused and the Python
    optimisers' paths alike (a NaN state sends the fused MPC-NPLa down the Python chain)."""
    for ctrl in _pair(MpcNPLa):
        ctrl.reset(np.zeros(4), np.zeros(2))
        assert ctrl.last_problem is None
        states = [np.zeros(4), np.full(4, 0.01), np.array([np.nan, 0.0, 0.0, 0.0]), np.zeros(4)]
        for k, x in enumerate(states):
            ctrl.step(x, _ref((0.1, 0.1)))
            prob = ctrl.last_problem
            assert prob.k == k and prob is ctrl.last_problem
            assert prob.xs[1:] == tuple(x[1:].tolist())
        ctrl.reset(np.zeros(4), np.zeros(2))
        assert ctrl.last_problem is None


def test_fast_records_equal_the_dataclasses():
    """The fused path's record builders give the same Diagnostics and StepResult as their constructors."""
    pred = np.ones((18, 2))
    args = ("trimmed", 3, ("u_max[0]",), 1.0, 2.0, 3.0, pred, "a note", 0.25, False)
    fast = compiled._diagnostics(*args)
    assert type(fast) is Diagnostics and vars(fast) == vars(Diagnostics(*args))
    assert list(vars(fast)) == [f.name for f in dataclasses.fields(Diagnostics)]
    nan = compiled._diagnostics("ok", 0, (), 0.0, 0.0, 0.0, None, None, math.nan, True)
    assert math.isnan(nan.cost) and nan.degraded is True
    u = np.zeros(2)
    res = compiled._result(u, fast)
    assert type(res) is StepResult and res.u is u and res.diagnostics is fast
    assert list(vars(res)) == [f.name for f in dataclasses.fields(StepResult)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.u = None


def test_results_do_not_share_memory_between_samples():
    """Each sample's torque and prediction are its own arrays: later samples leave them unchanged."""
    ctrl = MpcNPLa(MpcConfig(kernel="compiled"))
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
from models.fast import mpc as fm
Q = np.tile([0.1, 0.2], (19, 1))
ref = Reference(Q, 0 * Q, 0 * Q)
x = np.array([0.0, 0.0, 0.1, 0.0])
GI = "goldfarb-idnani"
PROXSUITE = "proxsuite"
for label, make in (
    ("npla", lambda: MpcNPLa()),
    ("k1", lambda: MpcNPLa(MpcConfig(nrlin=10))),
    ("npln-gi", lambda: MpcNPLn(MpcConfig(solver=GI))),
    ("no-gi", lambda: MpcNO(MpcConfig(solver=GI))),
):
    ctrl = make()
    assert ctrl.kernel == "compiled" and ctrl.fused is not None
    assert fm.mpc_step.signatures, "not loaded by the constructor"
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
    assert [r[0] for r in rows] == ["npla", "k1", "npln-gi", "no-gi"]
    for label, first, median in rows:
        why = f"{label}: first step {float(first) * 1e3:.1f} ms (median {float(median) * 1e6:.1f} us)"
        assert float(first) < 0.05, why
