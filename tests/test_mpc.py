"""Properties of the MPC controllers (controllers/mpc/) against analytic truth and tests/reference.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, minimize

from controllers.base import Reference
from controllers.mpc import MpcConfig, MpcNO, MpcNPLa, MpcNPLn
from controllers.qp import QpSolution, QpSolveError
from models.eddm.params import NOMINAL
from models.errors import ConfigError
from models.fast import eddm as fe
from tests import reference

TC = 0.005  # [s]
TP = 1e-4  # [s] plant integration step (§3.1)
U_MAX = np.array(NOMINAL.u_max)  # [N m]
P = fe.params_array(NOMINAL)
"""The EDDM's kernel constants."""


def model_step(x, u, T: float = TC):
    """The kernels' Euler model (3) of period T (viscous friction only): the state one period later."""
    return np.array(fe.step(P, T, x[0], x[1], x[2], x[3], u[0], u[1]))


def jacobians(x, u, T: float = TC):
    """The kernels' Jacobians (20) of (3): A (4, 4), B (4, 2)."""
    A, B = np.empty((4, 4)), np.empty((4, 2))
    fe.jacobians_into(P, T, x[0], x[1], x[2], x[3], u[0], u[1], A, B)
    return A, B


# -- helpers ---------------------------------------------------------------------------------------
def constant_ref(q: tuple[float, float], N: int) -> Reference:
    """A constant position reference window of N + 1 samples."""
    Q = np.tile(np.asarray(q, dtype=float), (N + 1, 1))
    return Reference(Q, np.zeros_like(Q), np.zeros_like(Q))


def cubic(t: np.ndarray, a=(0.0, 0.0), b=(1.13, 1.10), t0: float = 0.15, T: float = 0.5) -> np.ndarray:
    """The paper's cubic transition from a to b starting at t0 over T seconds [rad], (len(t), 2)."""
    s = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
    return np.asarray(a) + (np.asarray(b) - np.asarray(a)) * (3 * s**2 - 2 * s**3)


class EulerPlant:
    """The analytic model integrated at Tp = 0.1 ms with an optional constant extra torque [N m]."""

    def __init__(self, x0, tau=(0.0, 0.0)) -> None:
        self.x = tuple(float(a) for a in x0)
        self.tau = tau

    def step(self, u) -> np.ndarray:
        q1, q2, w1, w2 = self.x
        u1, u2 = float(u[0]) + self.tau[0], float(u[1]) + self.tau[1]
        for _ in range(round(TC / TP)):
            q1, q2, w1, w2 = fe.step(P, TP, q1, q2, w1, w2, u1, u2)
        self.x = (q1, q2, w1, w2)
        return np.array(self.x)


def closed_loop(ctrl, q_ref: np.ndarray, tau=(0.0, 0.0), loop_delay: int = 0, x0=(0.0, 0.0, 0.0, 0.0)):
    """Run ctrl on EulerPlant over len(q_ref) - N - 1 samples; returns (ISE [rad^2 s], states, torques)."""
    N = ctrl.horizon
    n = len(q_ref) - N - 1
    plant = EulerPlant(x0, tau)
    x = np.array(x0, dtype=float)
    ctrl.reset(x, np.zeros(2))
    pending = [np.zeros(2)] * loop_delay
    ise, xs, us = 0.0, [], []
    for k in range(n):
        Q = q_ref[k : k + N + 1]
        res = ctrl.step(x, Reference(Q, np.zeros_like(Q), np.zeros_like(Q)))
        us.append(res.u)
        pending.append(res.u)
        x = plant.step(pending.pop(0))
        xs.append(x)
        e = x[:2] - q_ref[k + 1]
        ise += float(e @ e) * TC
    return ise, np.array(xs), np.array(us)


def true_cost(x, u_prev, dU, ref_q, cfg: MpcConfig, v=(0.0, 0.0, 0.0, 0.0)) -> float:
    """The cost (7) of increments dU with the nonlinear prediction (11)-(12) of tests/reference.py, delay 0."""
    N, Nu = cfg.N, cfg.Nu
    U = np.asarray(u_prev) + np.cumsum(np.asarray(dU).reshape(Nu, 2), axis=0)
    U_full = np.vstack([U, np.repeat(U[-1:], N - Nu, axis=0)])
    xs, Y = np.asarray(x, dtype=float), []
    for u in U_full:
        xs = reference.eddm_f(xs, u, TC) + np.asarray(v)
        Y.append(xs[:2])
    e = (ref_q[1 : N + 1] - np.array(Y)).ravel()
    return float(e @ (np.tile(cfg.psi, N) * e) + np.asarray(dU) @ (np.tile(cfg.lam, Nu) * np.asarray(dU)))


def random_instance(rng: np.random.Generator):
    """A random state [rad, rad/s], previous torque inside the limits [N m] and constant reference [rad]."""
    x = np.concatenate([rng.uniform(-1.5, 1.5, 2), rng.uniform(-2.0, 2.0, 2)])
    u_prev = rng.uniform(-0.6, 0.6, 2) * U_MAX
    target = x[:2] + rng.uniform(-0.3, 0.3, 2)
    return x, u_prev, target


# -- configuration ---------------------------------------------------------------------------------
def test_unknown_config_key_is_rejected():
    """from_dict rejects an unknown key with a ConfigError naming it and listing the valid ones."""
    with pytest.raises(ConfigError, match=r"^Nx: unknown option .*valid: .*Nu"):
        MpcConfig.from_dict({"N": 18, "Nx": 2})
    assert MpcConfig.from_dict({"N": 20, "psi": [1, 2]}) == MpcConfig(N=20, psi=(1.0, 2.0))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("N", 0),
        ("N", 2.5),
        ("Nu", 0),
        ("Nu", 19),
        ("psi", (1.0, -1.0)),
        ("lam", 0.0),
        ("t_ref", 1.0),
        ("t_ref", -0.1),
        ("disturbance_model", 1),
        ("delay", -1),
        ("delay", 17),
        ("nrlin", 0),
        ("npla_gain", "inverse"),
        ("solver", "no-such-solver"),
        ("du_max", (1.0, 0.0)),
        ("y_min", (0.0, math.nan)),
        ("slack_penalty", 0.0),
        ("qp_eps_abs", 1.0),
        ("tol", 0.0),
        ("max_iter", 0),
        ("warm_start", "yes"),
    ],
)
def test_bad_config_value_names_the_field(field, value):
    """Every out-of-range value raises a one-line ConfigError that starts with the field's name."""
    with pytest.raises(ConfigError, match=rf"^{field}: ") as info:
        MpcConfig(**{field: value})
    assert "\n" not in str(info.value)


def test_unknown_solver_lists_the_installed_ones():
    """Asking for a QP solver that is not installed names the installed ones."""
    with pytest.raises(ConfigError, match=r"solver: .*installed: proxsuite"):
        MpcConfig(solver="gurobi-not-here")


def test_output_limits_must_be_ordered():
    """y_max must exceed y_min on each joint."""
    with pytest.raises(ConfigError, match=r"^y_max: "):
        MpcConfig(y_min=(0.0, 0.0), y_max=(1.0, -1.0))


# -- the dynamic matrix ----------------------------------------------------------------------------
def _workspace_M(ctrl):
    """The dynamic matrix M (21) of the controller's last linearisation (its workspace)."""
    pb = ctrl.problem
    return ctrl.engine.workspace.view("M", (pb.n * pb.N, pb.nv)).copy()


def test_jacobians_equal_finite_differences_of_the_reference_model():
    """The kernels' A, B (20) of the Euler model (3) equal central differences of tests/reference.py's."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, u, _ = random_instance(rng)
        A, B = jacobians(x, u)
        Af, Bf = reference.jacobians_fd(lambda xx, uu: reference.eddm_f(xx, uu, TC), x, u)
        np.testing.assert_allclose(A, Af, rtol=0, atol=1e-7)
        np.testing.assert_allclose(B, Bf, rtol=0, atol=1e-9)


@pytest.mark.parametrize("d", [0, 1, 3])
@pytest.mark.parametrize("Nu", [1, 3])
def test_controller_dynamic_matrix_is_the_definition(d, Nu):
    """The controller's M equals (21)-(22) built from matrix powers of the delay-augmented (32) A, B at
    (x(k), the torque acting now), to 1e-12; and a simulated unit step of each move gives its column."""
    ctrl = MpcNPLa(MpcConfig(Nu=Nu, delay=d))
    x = np.array([0.4, 1.2, 0.5, -1.0])
    ctrl.reset(x, np.array([20.0, 3.0]))
    ctrl.step(x, constant_ref((0.5, 1.0), ctrl.horizon))
    A, B = reference.augment_delay(*jacobians(x, (20.0, 3.0)), d)
    M = reference.dynamic_matrix(reference.step_response(A, B, 18, 2), Nu)
    np.testing.assert_allclose(_workspace_M(ctrl), M, rtol=1e-12, atol=1e-18)
    for j in range(Nu):  # column block j: a unit increment of input i at move j, held to the end
        for i in range(2):
            dx = np.zeros(len(A))
            du = np.zeros(2)
            y = []
            for p in range(18):
                if p == j:
                    du[i] = 1.0
                dx = A @ dx + B @ du
                y.append(dx[:2].copy())
            np.testing.assert_allclose(M[:, 2 * j + i], np.ravel(y), rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_delay_augmented_dynamic_matrix_is_the_shifted_one(d):
    """With delay d the first d + 1 output blocks of the controller's M (32) are zero and the rest is the
    undelayed M shifted by d (same state and torque history)."""
    Ms = []
    for delay in (0, d):
        ctrl = MpcNPLa(MpcConfig(delay=delay))
        x = np.array([0.3, 0.9, 0.2, -0.4])
        ctrl.reset(x, np.array([15.0, 1.0]))
        ctrl.step(x, constant_ref((0.3, 0.9), ctrl.horizon))
        Ms.append(_workspace_M(ctrl)[:, :2].reshape(18, 2, 2))
    S0, Sd = Ms
    assert np.all(Sd[: d + 1] == 0.0)  # C B = 0 for Euler, plus d samples of delay
    assert np.abs(Sd[d + 1]).min() > 0.0
    np.testing.assert_allclose(Sd[d + 1 :], S0[1 : 18 - d], rtol=1e-12, atol=1e-18)


# -- NPLa vs NPLn vs NO ----------------------------------------------------------------------------
def test_npla_equals_npln_without_active_constraints():
    """On a closed loop where no constraint binds, MPC-NPLa and MPC-NPLn give the same torque to 1e-8."""
    t = np.arange(200) * TC
    q_ref = cubic(t, b=(0.3, 0.3))
    ise_a, _, u_a = closed_loop(MpcNPLa(), q_ref)
    ise_n, _, u_n = closed_loop(MpcNPLn(), q_ref)
    assert np.abs(u_a).max(axis=0)[1] < U_MAX[1]  # unconstrained
    np.testing.assert_allclose(u_n, u_a, rtol=0, atol=1e-8)
    assert ise_a == pytest.approx(ise_n, rel=1e-6)


def test_npla_differs_from_npln_when_an_output_limit_binds():
    """An output limit binds in MPC-NPLn's QP (which respects it) and not in MPC-NPLa (which ignores it)."""
    x = np.zeros(4)
    cfg = MpcConfig(y_max=(0.05, 0.05))
    ref = constant_ref((0.3, 0.3), cfg.N)
    results = []
    for cls in (MpcNPLa, MpcNPLn):
        ctrl = cls(cfg)
        ctrl.reset(x)
        results.append(ctrl.step(x, ref))
    ra, rn = results
    assert "y_max[0]" in rn.diagnostics.active or "y_max[1]" in rn.diagnostics.active
    assert np.abs(ra.u - rn.u).max() > 1e-3
    assert rn.diagnostics.predicted.max() <= 0.05 + 1e-9
    assert ra.diagnostics.predicted.max() > 0.05


def test_npla_differs_from_npln_when_a_rate_limit_binds_on_a_later_move():
    """With a rate limit MPC-NPLa trims only du(k), MPC-NPLn plans both moves within it: different u(k)."""
    x = np.zeros(4)
    cfg = MpcConfig(du_max=(40.0, 1.5))
    ref = constant_ref((0.2, 0.2), cfg.N)
    us = []
    for cls in (MpcNPLa, MpcNPLn):
        ctrl = cls(cfg)
        ctrl.reset(x)
        us.append(ctrl.step(x, ref).u)
        plan = ctrl.last_plan
        assert np.all(np.abs(plan) <= np.tile(cfg.du_max, cfg.Nu) + 1e-9)
    assert np.abs(us[0] - us[1]).max() > 1e-6


def test_k1_path_with_nrlin_1_equals_the_solve_path():
    """MPC-NPLa by K1 (30)-(31) refreshed every sample equals the linear solve of (24) to 1e-12."""
    t = np.arange(160) * TC
    q_ref = cubic(t)
    solve = MpcNPLa(MpcConfig(npla_gain="solve"))
    k1 = MpcNPLa(MpcConfig(npla_gain="k1", nrlin=1))
    plant = EulerPlant((0.0, 0.0, 0.0, 0.0), tau=(2.0, 0.5))
    x = np.zeros(4)
    for c in (solve, k1):
        c.reset(x)
    N = solve.horizon
    worst = 0.0
    for k in range(len(t) - N - 1):
        Q = q_ref[k : k + N + 1]
        ref = Reference(Q, np.zeros_like(Q), np.zeros_like(Q))
        ua = solve.step(x, ref).u
        ub = k1.step(x, ref).u
        worst = max(worst, float(np.max(np.abs(ua - ub) / (1.0 + np.abs(ua)))))
        x = plant.step(ua)
    assert worst <= 1e-12


def test_k1_with_nrlin_10_tracks_like_every_sample_linearisation():
    """Refreshing the linearisation every 10 samples changes the ISE of a cubic move by < 5 %."""
    q_ref = cubic(np.arange(200) * TC)
    ise_1, _, _ = closed_loop(MpcNPLa(), q_ref)
    ise_10, _, _ = closed_loop(MpcNPLa(MpcConfig(nrlin=10)), q_ref)
    assert ise_10 == pytest.approx(ise_1, rel=0.05)


def _slsqp_cost(x, u_prev, ref, cfg) -> float:
    """The optimum of (7) under the torque and rate limits by SLSQP (test-only), best of two starts."""
    Nu = cfg.Nu
    L = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(2))
    up = np.tile(u_prev, Nu)
    um = np.tile(U_MAX, Nu)
    f0 = true_cost(x, u_prev, np.zeros(2 * Nu), ref.q, cfg)
    scale = 10.0  # [N m] per decision unit

    def fun(w):
        return true_cost(x, u_prev, scale * w, ref.q, cfg) / f0

    cons = [
        {"type": "ineq", "fun": lambda w: um - up - L @ (scale * w)},
        {"type": "ineq", "fun": lambda w: um + up + L @ (scale * w)},
    ]
    bounds = None if cfg.du_max is None else [(-b / scale, b / scale) for b in np.tile(cfg.du_max, Nu)]
    best = math.inf
    for w0 in (np.zeros(2 * Nu), np.full(2 * Nu, 0.01)):
        res = minimize(
            fun, w0, method="SLSQP", constraints=cons, bounds=bounds, options={"ftol": 1e-15, "maxiter": 500}
        )
        if np.all(cons[0]["fun"](res.x) >= -1e-9) and np.all(cons[1]["fun"](res.x) >= -1e-9):
            best = min(best, res.fun * f0)
    return best


def test_no_matches_slsqp_and_is_never_worse_than_npln():
    """On 60 random instances MPC-NO's cost (7) is SLSQP's within 1e-6 and never above MPC-NPLn's."""
    rng = np.random.default_rng(12345)
    n_active = 0
    for i in range(60):
        x, u_prev, target = random_instance(rng)
        cfg = MpcConfig(du_max=(30.0, 3.0)) if i % 3 == 0 else MpcConfig()
        ref = constant_ref(tuple(target), cfg.N)
        plans = {}
        for cls in (MpcNO, MpcNPLn):
            ctrl = cls(cfg)
            ctrl.reset(x, u_prev)
            res = ctrl.step(x, ref)
            assert res.diagnostics.fallback is None
            plans[cls.name] = ctrl.last_plan
            if cls is MpcNO:
                assert res.diagnostics.status == "ok"
                n_active += bool(res.diagnostics.active)
        j_no = true_cost(x, u_prev, plans["mpc-no"], ref.q, cfg)
        j_npln = true_cost(x, u_prev, plans["mpc-npln"], ref.q, cfg)
        j_slsqp = _slsqp_cost(x, u_prev, ref, cfg)
        assert j_no <= j_slsqp * (1.0 + 1e-6), (i, j_no, j_slsqp)
        assert j_no == pytest.approx(j_slsqp, rel=1e-6), (i, j_no, j_slsqp)
        assert j_no <= j_npln * (1.0 + 1e-12), (i, j_no, j_npln)
    assert n_active >= 5  # the sample includes instances with active constraints


def test_no_sensitivities_equal_finite_differences():
    """MPC-NO's sensitivity kernel dY/dU equals central finite differences of its nonlinear prediction."""
    from controllers.mpc import prediction as kp

    for d, Nu in ((0, 2), (1, 3), (3, 1)):
        ctrl = MpcNO(MpcConfig(delay=d, Nu=Nu))
        x = np.array([0.3, 0.8, 1.0, -2.0])
        ctrl.reset(x, np.array([30.0, 2.0]))
        ctrl.step(x, constant_ref((0.4, 0.9), ctrl.horizon))
        e = ctrl.engine
        e.workspace.view("v")[:] = (1e-4, 2e-4, -1e-3, 3e-3)
        z = np.random.default_rng(1).standard_normal(2 * Nu) * 5.0

        def outputs(zz, e=e):
            Y = np.empty(2 * 18)
            kp.outputs(e.P, TC, e.F, e.I, zz, Y)
            return Y

        Y, J = np.empty(2 * 18), np.empty((2 * 18, 2 * Nu))
        kp.outputs_sens(e.P, TC, e.F, e.I, z, Y, J)
        np.testing.assert_allclose(Y, outputs(z), rtol=0, atol=1e-14)
        h = 1e-4
        Jf = np.column_stack([(outputs(z + h * c) - outputs(z - h * c)) / (2 * h) for c in np.eye(2 * Nu)])
        np.testing.assert_allclose(J, Jf, rtol=0, atol=1e-9 * np.abs(J).max())


def test_no_warm_start_reaches_the_same_optimum():
    """Warm-starting MPC-NO from the shifted previous plan changes its closed-loop torques by < 1e-5 N m."""
    q_ref = cubic(np.arange(120) * TC)
    _, _, u_cold = closed_loop(MpcNO(), q_ref)
    _, _, u_warm = closed_loop(MpcNO(MpcConfig(warm_start=True)), q_ref)
    np.testing.assert_allclose(u_warm, u_cold, rtol=0, atol=1e-5)


# -- disturbance model, delay ----------------------------------------------------------------------
@pytest.mark.parametrize("cls", [MpcNPLa, MpcNPLn, MpcNO])
def test_disturbance_model_gives_offset_free_control(cls):
    """With v(k) a constant unmodelled torque leaves < 1e-6 rad of error; without v(k) an offset remains."""
    N = 18
    q_ref = np.tile([0.6, 0.9], (400 + N + 1, 1))
    tau = (6.0, 1.5)  # [N m] unmodelled
    _, xs, _ = closed_loop(cls(), q_ref, tau=tau)
    _, xs_off, _ = closed_loop(cls(MpcConfig(disturbance_model=False)), q_ref, tau=tau)
    assert np.abs(xs[-1, :2] - q_ref[0]).max() < 1e-6
    assert np.abs(xs_off[-1, :2] - q_ref[0]).max() > 1e-3


def test_delay_aware_mpc_beats_delay_unaware_with_one_sample_delay():
    """With tau_u = Tc in the loop, the MPC modelling the delay (32) has a lower ISE than one without."""
    q_ref = cubic(np.arange(260) * TC)
    ise_aware, _, _ = closed_loop(MpcNPLn(MpcConfig(delay=1)), q_ref, tau=(0.0, 2.0), loop_delay=1)
    ise_unaware, _, _ = closed_loop(MpcNPLn(MpcConfig(delay=0)), q_ref, tau=(0.0, 2.0), loop_delay=1)
    assert ise_aware < ise_unaware


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("cls", [MpcNPLa, MpcNPLn, MpcNO])
def test_delay_aware_prediction_is_exact_on_the_model_plant(cls, d):
    """With plant = model (3) and a d-sample loop delay, v(k) = 0 and y(k+1..k+d+1|k) equal q exactly."""
    # Those outputs depend only on x(k) and the committed torques: any timing slip (ASSUMPTIONS.md
    # §4) between the controller's torque history and the loop would show here.
    q_ref = cubic(np.arange(120) * TC)
    ctrl = cls(MpcConfig(delay=d))
    N = ctrl.horizon
    x = (0.1, 0.2, 0.0, 0.0)
    u0 = np.array([3.0, 1.0])
    ctrl.reset(np.array(x), u0)
    pending = [u0] * d
    preds, qs = [], []
    for k in range(len(q_ref) - N - 1):
        res = ctrl.step(np.array(x), _window(q_ref, k, N))
        assert k == 0 or max(map(abs, ctrl.last_problem.v)) == 0.0
        preds.append(res.diagnostics.predicted[: d + 1])
        pending.append(res.u)
        x = model_step(x, pending.pop(0))
        qs.append(x[:2])
    qs = np.array(qs)
    for k in range(len(preds) - d):
        np.testing.assert_array_equal(preds[k], qs[k : k + d + 1])


def _window(q_ref: np.ndarray, k: int, N: int) -> Reference:
    """The reference window of samples k..k+N of a position trajectory."""
    Q = q_ref[k : k + N + 1]
    return Reference(Q, np.zeros_like(Q), np.zeros_like(Q))


def test_delay_aware_free_trajectory_uses_the_committed_torques():
    """With delay d the free trajectory applies the d committed torques before u(k-1) is held."""
    d = 3
    ctrl = MpcNPLa(MpcConfig(delay=d))
    x = np.array([0.2, 0.5, 0.3, -0.6])
    ctrl.reset(x, np.zeros(2))
    ctrl.engine.hist[:] = [(0.0, 0.0), (10.0, 1.0), (20.0, -1.0), (30.0, 2.0)]  # acted, committed..., u(k-1)
    ctrl.step(x, constant_ref((0.2, 0.5), ctrl.horizon))
    U = np.array([(10.0, 1.0), (20.0, -1.0)] + [(30.0, 2.0)] * (ctrl.horizon - 2))
    xs, Y = x, []
    for u in U:
        xs = model_step(xs, u)
        Y.append(xs[:2])
    Y = np.ravel(Y)
    np.testing.assert_allclose(ctrl.last_problem.Y0, Y, rtol=0, atol=1e-14)


def test_internal_reference_follows_eq_39():
    """With T_ref the predicted reference is (1 - T_ref^p) y_ref(k) + T_ref^p y(k), p = 1..N (39)."""
    ctrl = MpcNPLn(MpcConfig(t_ref=0.9))
    x = np.array([0.1, -0.2, 0.0, 0.0])
    ctrl.reset(x)
    ctrl.step(x, constant_ref((1.0, 1.0), ctrl.horizon))
    p = np.arange(1, 19)[:, None]
    expected = (1 - 0.9**p) * np.array([1.0, 1.0]) + 0.9**p * x[:2]
    np.testing.assert_allclose(ctrl.last_problem.Yref.reshape(18, 2), expected, rtol=1e-14)


# -- constraints -----------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    q=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    qd=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    u_frac=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    dq_ref=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    du_max=st.one_of(st.none(), st.tuples(st.floats(1.0, 100.0), st.floats(0.1, 10.0))),
    y_margin=st.one_of(st.none(), st.floats(1e-12, 0.05)),
)
def test_constraints_hold(q, qd, u_frac, dq_ref, du_max, y_margin):
    """Every torque is within its limits; active rate and (feasible) output limits hold to 1e-9."""
    x = np.array(q + qd)
    u_prev = np.array(u_frac) * U_MAX
    target = (q[0] + dq_ref[0], q[1] + dq_ref[1])
    N = 18
    kw = {"du_max": du_max}
    if y_margin is not None:
        # Limits around the free response keep the output constraints feasible (dU = 0 meets them).
        xs, Y0 = x, []
        for _ in range(N):
            xs = model_step(xs, u_prev)
            Y0.append(xs[:2])
        Y0 = np.array(Y0)
        kw["y_max"] = tuple(Y0.max(axis=0) + y_margin)
        kw["y_min"] = tuple(Y0.min(axis=0) - y_margin)
    cfg = MpcConfig(**kw)
    ref = constant_ref(target, N)
    for cls in (MpcNPLa, MpcNPLn, MpcNO):
        ctrl = cls(cfg)
        ctrl.reset(x, u_prev)
        res = ctrl.step(x, ref)
        u = res.u
        assert np.all(np.isfinite(u))
        assert np.all(np.abs(u) <= U_MAX)
        # A QP solved again at the looser retry tolerance (reported in the diagnostics) meets its
        # limits to that tolerance (1e-9 in the Jacobi-scaled variables), not to the last bit.
        retried = "solved again" in (res.diagnostics.fallback or "")
        tol = 1e-8 if retried else 1e-9
        if du_max is not None:
            assert np.all(np.abs(u - u_prev) <= np.array(du_max) + tol)
        if cls is MpcNPLa:
            continue
        # A QP-level retry (degenerate, near-zero-width bands) is allowed; a controller fallback is not.
        assert res.diagnostics.fallback is None or res.diagnostics.fallback.startswith(cls.name)
        plan = ctrl.last_plan
        U = u_prev + np.cumsum(plan.reshape(cfg.Nu, 2), axis=0)
        assert np.all(np.abs(U) <= U_MAX + 1e-9)
        if du_max is not None:
            assert np.all(np.abs(plan) <= np.tile(du_max, cfg.Nu) + tol)
        if y_margin is not None and cls is MpcNPLn:
            Y = res.diagnostics.predicted
            assert np.all(Y <= np.array(cfg.y_max) + 1e-9)
            assert np.all(Y >= np.array(cfg.y_min) - 1e-9)


def test_output_limit_feasibility_check_agrees_with_linprog():
    """When linprog finds the linearised output limits feasible, MPC-NPLn's predicted output meets them."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(20):
        x, u_prev, target = random_instance(rng)
        y_max = tuple(x[:2] + rng.uniform(0.0, 0.1, 2))
        cfg = MpcConfig(y_max=y_max)
        ctrl = MpcNPLn(cfg)
        ctrl.reset(x, u_prev)
        res = ctrl.step(x, constant_ref(tuple(target), cfg.N))
        M, Y0 = _workspace_M(ctrl), ctrl.last_problem.Y0
        L = np.kron(np.tril(np.ones((cfg.Nu, cfg.Nu))), np.eye(2))
        um, up = np.tile(U_MAX, cfg.Nu), np.tile(u_prev, cfg.Nu)
        A_ub = np.vstack([M, L, -L])
        b_ub = np.concatenate([np.tile(y_max, cfg.N) - Y0, um - up, um + up])
        lp = linprog(np.zeros(2 * cfg.Nu), A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * (2 * cfg.Nu))
        if lp.status == 0:
            checked += 1
            assert np.all(res.diagnostics.predicted <= np.array(y_max) + 1e-9)
    assert checked >= 5


# -- fallbacks -------------------------------------------------------------------------------------
def _raise(*args, **kwargs):
    raise QpSolveError("forced failure")


def _nan(self, H, *args, **kwargs):
    return QpSolution(np.full(H.shape[0], np.nan), "forced-nan", 0)


@pytest.mark.parametrize("broken", [_raise, _nan])
def test_npln_falls_back_to_npla_when_the_qp_fails(monkeypatch, broken):
    """A QP that raises or returns NaN makes MPC-NPLn record a fallback and return MPC-NPLa's torque."""
    x = np.array([0.2, 0.3, 0.0, 0.0])
    ref = constant_ref((1.5, 1.5), 18)
    ctrl = MpcNPLn(MpcConfig(solver="proxsuite"))
    ctrl.reset(x)
    backend = ctrl.engine.backend
    monkeypatch.setattr(type(backend), "solve", broken if broken is _nan else staticmethod(broken))
    res = ctrl.step(x, ref)
    expected = MpcNPLa()
    expected.reset(x)
    assert res.diagnostics.fallback.startswith("mpc-npla: mpc-npln")
    np.testing.assert_allclose(res.u, expected.step(x, ref).u, rtol=0, atol=1e-12)
    assert np.all(np.abs(res.u) <= U_MAX)


def test_no_falls_back_through_npln_npla_to_hold(monkeypatch):
    """MPC-NO's chain NO -> NPLn -> NPLa -> hold u(k-1) ends with a finite, in-limit torque."""
    x = np.array([0.2, 0.3, 0.0, 0.0])
    ref = constant_ref((1.5, 1.5), 18)
    ctrl = MpcNO(MpcConfig(solver="proxsuite"))
    ctrl.reset(x, np.array([250.0, -20.0]))  # clipped to the limits
    monkeypatch.setattr(type(ctrl.engine.backend), "solve", staticmethod(_raise))
    res = ctrl.step(x, ref)
    assert res.diagnostics.fallback.startswith("mpc-npla: mpc-no failed")
    assert "mpc-npln failed" in res.diagnostics.fallback
    import importlib

    from tests.conftest import MPC_KERNELS, as_python

    as_python(monkeypatch, *(importlib.import_module(m) for m in MPC_KERNELS))
    monkeypatch.setattr("controllers.mpc.sample.npla", lambda F, I: 30)  # a non-finite NPLa
    ctrl = MpcNO(MpcConfig(solver="proxsuite"))  # built on the Python kernels
    ctrl.reset(x, np.array([250.0, -20.0]))
    last = ctrl.engine.hist[-1].copy()
    res = ctrl.step(x, ref)
    assert res.diagnostics.fallback.startswith("hold u(k-1)")
    assert "mpc-npla returned a non-finite torque" in res.diagnostics.fallback
    assert res.diagnostics.status == "hold" and res.diagnostics.degraded
    np.testing.assert_array_equal(res.u, last)
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= U_MAX)


def test_non_finite_state_holds_the_last_torque():
    """A NaN measurement does not crash MPC-NPLn: it holds u(k-1) and says so."""
    ctrl = MpcNPLn()
    ctrl.reset(np.zeros(4), np.array([5.0, 1.0]))
    res = ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), constant_ref((0.1, 0.1), 18))
    assert res.diagnostics.fallback.startswith("hold u(k-1)")
    np.testing.assert_array_equal(res.u, [5.0, 1.0])


# -- other solvers, determinism --------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["daqp", "quadprog", "goldfarb-idnani"])
def test_qp_backends_agree_with_proxsuite(solver):
    """MPC-NPLn on another QP backend (a qpsolvers one, or the compiled default) gives proxsuite's torque
    to 1e-7 N m, constraints active or not."""
    if solver != "goldfarb-idnani":
        pytest.importorskip(solver)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, u_prev, target = random_instance(rng)
        target = target * 3.0
        ref = constant_ref(tuple(target), 18)
        us = []
        for name in ("proxsuite", solver):
            ctrl = MpcNPLn(MpcConfig(solver=name, du_max=(50.0, 5.0), y_max=(3.0, 3.0)))
            ctrl.reset(x, u_prev)
            res = ctrl.step(x, ref)
            assert res.diagnostics.fallback is None
            us.append(res.u)
        np.testing.assert_allclose(us[1], us[0], rtol=0, atol=1e-7)


def test_reset_makes_runs_repeatable():
    """Two runs of the same controller object after reset() give bit-identical torques."""
    q_ref = cubic(np.arange(80) * TC)
    ctrl = MpcNPLn()
    _, _, u1 = closed_loop(ctrl, q_ref)
    _, _, u2 = closed_loop(ctrl, q_ref)
    np.testing.assert_array_equal(u1, u2)


def test_diagnostics_are_complete():
    """Each step reports status, iterations, phase times, the (N, 2) prediction and the cost."""
    x = np.zeros(4)
    for cls in (MpcNPLa, MpcNPLn, MpcNO):
        ctrl = cls()
        assert ctrl.horizon == 18
        ctrl.reset(x)
        dg = ctrl.step(x, constant_ref((0.3, 0.2), 18)).diagnostics
        assert dg.predicted.shape == (18, 2)
        assert math.isfinite(dg.cost) and dg.cost >= 0.0
        assert dg.t_opt_us > 0.0 and dg.fallback is None
        assert dg.iterations >= (0 if cls is MpcNPLa else 1)
