"""Tests of CTC-PID (40) and CTC-PID2dof: pole placement on the exact model, limits, prefilter, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.integrate import cumulative_trapezoid
from scipy.linalg import expm

from controllers.base import Reference
from controllers.ctc import (
    CtcPid,
    CtcPid2dof,
    CtcPid2dofConfig,
    CtcPidConfig,
    triple_pole_gains,
)
from models.eddm.analytic import (
    coriolis_matrix,
    coulomb_friction,
    forward_dynamics,
    friction,
    gravity,
    mass_matrix,
)
from models.eddm.params import NOMINAL
from models.errors import ConfigError

Q_REF = np.array([0.6, 1.0])  # [rad] a pose with non-trivial gravity and coupling


def _ref(q, qd=(0.0, 0.0), qdd=(0.0, 0.0)) -> Reference:
    """A one-row reference window (horizon 0)."""
    return Reference(
        q=np.array([q], dtype=float), qd=np.array([qd], dtype=float), qdd=np.array([qdd], dtype=float)
    )


def _simulate(controller, x0, ref, Tc, Tp, duration, params=NOMINAL):
    """Closed loop with the analytic model (33)-(36) plus Coulomb friction as an explicit-Euler plant.

    Torque is held over each control period (zero-order hold, no delay). Returns the states at
    the control instants k Tc, k = 0..n, shape (n+1, 4), and whether any torque saturated.
    """
    m = round(Tc / Tp)
    n = round(duration / Tc)
    controller.reset(np.array(x0, dtype=float))
    x = np.array(x0, dtype=float)
    states = [x.copy()]
    saturated = False
    for _ in range(n):
        res = controller.step(x, ref)
        saturated |= bool(res.diagnostics.active)
        for _ in range(m):
            qdd = forward_dynamics(params, x[:2], x[2:], res.u, coulomb=True)
            x = np.concatenate((x[:2] + Tp * x[2:], x[2:] + Tp * qdd))
        states.append(x.copy())
    return np.array(states), saturated


def _triple_pole_error(alpha, e0, ed0, t):
    """Exact error of ``e''' + 3a e'' + 3a^2 e' + a^3 e = 0`` from ``e(0), e'(0)`` and zero integral.

    With ``z = int e`` the state ``(z, z', z'') = (0, e0, ed0)`` at t = 0; returns ``e = z'(t)``.
    """
    a = alpha
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-(a**3), -3.0 * a * a, -3.0 * a]])
    z0 = np.array([0.0, e0, ed0])
    return np.array([(expm(A * tk) @ z0)[1] for tk in t])


def test_gains_are_triple_pole():
    """Gains are kp = 3 alpha^2, kd = 3 alpha, ki = alpha^3, the coefficients of (s + alpha)^3."""
    cfg = CtcPidConfig(alpha=(18.0, 20.0))
    kp, kd, ki = cfg.gains
    assert kp == (3 * 18.0**2, 3 * 20.0**2)
    assert kd == (3 * 18.0, 3 * 20.0)
    assert ki == (18.0**3, 20.0**3)
    for j, a in enumerate(cfg.alpha):
        np.testing.assert_allclose(np.poly([-a, -a, -a]), [1.0, kd[j], kp[j], ki[j]], rtol=1e-12)
    ctrl = CtcPid(cfg)
    assert (ctrl.kp, ctrl.kd, ctrl.ki) == (kp, kd, ki)
    assert CtcPid2dof().kp == triple_pole_gains((16.0, 16.0))[0]


def test_law_matches_equation_40():
    """The scalar law equals (40) written with the model's matrices, with I(k) = I(k-1) + Tc e(k)."""
    Tc = 0.005
    ctrl = CtcPid(CtcPidConfig(alpha=(18.0, 20.0)), Tc=Tc)
    kp, kd, ki = (np.array(g) for g in ctrl.config.gains)
    rng = np.random.default_rng(1)
    ctrl.reset(np.zeros(4))
    integral = np.zeros(2)
    for _ in range(5):
        x = np.concatenate((rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)))
        q_ref, qd_ref, qdd_ref = (
            x[:2] + rng.normal(0, 0.002, 2),
            x[2:] + rng.normal(0, 0.05, 2),
            rng.normal(0, 2, 2),
        )
        e, ed = q_ref - x[:2], qd_ref - x[2:]
        integral = integral + Tc * e
        v = qdd_ref + kp * e + kd * ed + ki * integral
        q, qd = x[:2], x[2:]
        expected = mass_matrix(NOMINAL, q) @ v + coriolis_matrix(NOMINAL, q, qd) @ qd
        expected += friction(NOMINAL, qd, coulomb=True) + gravity(NOMINAL, q)
        assert np.all(np.abs(expected) < NOMINAL.u_max), "test case must not saturate"
        res = ctrl.step(x, _ref(q_ref, qd_ref, qdd_ref))
        np.testing.assert_allclose(res.u, expected, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(ctrl.integral, integral, rtol=1e-14, atol=1e-16)


def test_exact_model_linearises_and_decouples():
    """With Tc = Tp on the exact Euler plant, each joint's error follows the linear PID loop exactly."""
    T = 1e-4
    cfg = CtcPidConfig(alpha=(18.0, 20.0))
    x0 = np.concatenate((Q_REF + [-0.02, 0.03], [0.1, -0.2]))
    states, saturated = _simulate(CtcPid(cfg, Tc=T), x0, _ref(Q_REF), Tc=T, Tp=T, duration=0.3)
    assert not saturated
    kp, kd, ki = cfg.gains
    for j in range(2):
        e, ed, integral = Q_REF[j] - x0[j], -x0[2 + j], 0.0
        expected = [e]
        for _ in range(len(states) - 1):
            integral += T * e
            v = kp[j] * e + kd[j] * ed + ki[j] * integral
            e, ed = e + T * ed, ed - T * v
            expected.append(e)
        np.testing.assert_allclose(Q_REF[j] - states[:, j], expected, rtol=0, atol=1e-10)


def test_exact_model_error_follows_triple_pole():
    """With Tc = 1 ms (zero-order hold) on the exact plant at Tp = 0.1 ms, released errors follow (s + a)^3.

    The reference is constant; the analytic error solves e''' + 3a e'' + 3a^2 e' + a^3 e = 0 from
    the initial e, e' and a zero integral. Sampling at Tc perturbs the loop by O(alpha Tc) = 2 %
    of its poles (about 0.9 % of the largest error here); 2 % of the largest error is allowed.
    """
    Tc, Tp = 1e-3, 1e-4
    cfg = CtcPidConfig(alpha=(18.0, 20.0))
    e0 = np.array([-0.02, 0.03])  # [rad]
    ed0 = np.array([-0.1, 0.2])  # [rad/s], ed = qd_ref - qd
    x0 = np.concatenate((Q_REF - e0, -ed0))
    states, saturated = _simulate(CtcPid(cfg, Tc=Tc), x0, _ref(Q_REF), Tc=Tc, Tp=Tp, duration=0.5)
    assert not saturated
    t = np.arange(len(states)) * Tc
    for j in range(2):
        sub = slice(None, None, 5)
        analytic = _triple_pole_error(cfg.alpha[j], e0[j], ed0[j], t[sub])
        err = Q_REF[j] - states[sub, j]
        assert np.max(np.abs(err - analytic)) < 0.02 * np.max(np.abs(analytic))


def test_identified_characteristic_polynomial():
    """Least squares on the error simulated at Tc = Tp = 0.1 ms identifies (s + a)^3 per joint.

    Integrating the error ODE once gives the linear regression
    ``ed(t) - ed(0) = -c2 (e(t) - e(0)) - c1 int e - c0 int int e`` in the measured e and
    ed = -qd (integrals by the trapezoid rule). The coefficients, not the roots, are compared:
    a triple root moves by the cube root of a coefficient error. Tolerance 1.5 %: the discrete
    loop differs from the continuous one by O(alpha Tc) = 0.2 % per pole.
    """
    T = 1e-4
    cfg = CtcPidConfig(alpha=(18.0, 20.0))
    x0 = np.concatenate((Q_REF - [0.02, -0.03], [0.1, -0.2]))
    states, saturated = _simulate(CtcPid(cfg, Tc=T), x0, _ref(Q_REF), Tc=T, Tp=T, duration=0.5)
    assert not saturated
    t = np.arange(len(states)) * T
    for j, a in enumerate(cfg.alpha):
        e = Q_REF[j] - states[:, j]
        ed = -states[:, 2 + j]
        int_e = cumulative_trapezoid(e, t, initial=0.0)
        int2_e = cumulative_trapezoid(int_e, t, initial=0.0)
        X = np.column_stack((e - e[0], int_e, int2_e))
        c = np.linalg.lstsq(X, -(ed - ed[0]), rcond=None)[0]
        np.testing.assert_allclose(c, [3 * a, 3 * a * a, a**3], rtol=0.015)


@settings(max_examples=200, deadline=None)
@given(
    q=st.tuples(*[st.floats(-math.pi, math.pi)] * 2),
    qd=st.tuples(*[st.floats(-30.0, 30.0)] * 2),
    q_ref=st.tuples(*[st.floats(-4.0, 4.0)] * 2),
    qd_ref=st.tuples(*[st.floats(-10.0, 10.0)] * 2),
    qdd_ref=st.tuples(*[st.floats(-200.0, 200.0)] * 2),
    two_dof=st.booleans(),
    anti_windup=st.booleans(),
    n_steps=st.integers(1, 4),
)
def test_torques_within_limits(q, qd, q_ref, qd_ref, qdd_ref, two_dof, anti_windup, n_steps):
    """Torques never exceed u_max, and 'u_max[j]' is reported exactly when joint j is at its limit."""
    if two_dof:
        ctrl = CtcPid2dof(CtcPid2dofConfig(anti_windup=anti_windup))
    else:
        ctrl = CtcPid(CtcPidConfig(anti_windup=anti_windup))
    x = np.array(q + qd)
    ctrl.reset(x)
    u_max = np.array(NOMINAL.u_max)
    for _ in range(n_steps):
        res = ctrl.step(x, _ref(q_ref, qd_ref, qdd_ref))
        assert res.u.shape == (2,)
        assert np.all(np.abs(res.u) <= u_max)
        at_limit = tuple(f"u_max[{j}]" for j in range(2) if abs(res.u[j]) == u_max[j])
        assert res.diagnostics.active == at_limit


def test_diagnostics_and_protocol():
    """Names, horizon 0, and diagnostics: status 'ok', 0 iterations, no fallback, measured time."""
    for ctrl, name in ((CtcPid(), "ctc-pid"), (CtcPid2dof(), "ctc-pid2dof")):
        assert ctrl.name == name and ctrl.horizon == 0
        x = np.array([0.0, 0.0, 0.0, 0.0])
        ctrl.reset(x)
        res = ctrl.step(x, _ref((0.0, 0.0)))
        d = res.diagnostics
        assert (d.status, d.iterations, d.fallback, d.active) == ("ok", 0, None, ())
        assert d.t_opt_us > 0.0
        np.testing.assert_allclose(res.u, 0.0, atol=1e-12)
    ctrl = CtcPid()
    ctrl.reset(np.zeros(4))
    res = ctrl.step(np.zeros(4), _ref((1.0, 0.0)))  # joint 1 saturates; joint 2 by coupling too
    assert res.diagnostics.active[0] == "u_max[0]"
    ctrl.reset(np.zeros(4))
    res = ctrl.step(np.zeros(4), _ref((0.02, 0.0)))
    assert res.diagnostics.active == ()


def test_coulomb_compensation_signs():
    """Coulomb compensation adds +7.17 / -8.05 / 0 N m on joint 1 for qd1 > / < / = 0, +-fc2 on joint 2."""
    on = CtcPid(CtcPidConfig(coulomb_compensation=True))
    off = CtcPid(CtcPidConfig(coulomb_compensation=False))
    for qd in ((0.5, -0.3), (-0.5, 0.3), (0.0, 0.0), (1e-9, -1e-9)):
        x = np.array([0.3, -0.4, *qd])
        ref = _ref(x[:2], qd)
        on.reset(x)
        off.reset(x)
        diff = on.step(x, ref).u - off.step(x, ref).u
        np.testing.assert_allclose(diff, coulomb_friction(NOMINAL, qd), atol=1e-12)
    x = np.array([0.3, -0.4, 0.5, 0.0])
    on.reset(x)
    off.reset(x)
    assert on.step(x, _ref(x[:2], (0.5, 0.0))).u[0] - off.step(x, _ref(x[:2], (0.5, 0.0))).u[
        0
    ] == pytest.approx(7.17)


class KernelPrefilter:
    """The prefilter kernel of controllers.ctc.kernels on a workspace of its own (2 joints)."""

    def __init__(self, t_f: float, Tc: float) -> None:
        from controllers.ctc import kernels as kc

        self.kc, self.lay = kc, kc.Layout(2)
        self.W = np.zeros(self.lay.size)
        self.a = math.exp(-Tc / t_f)
        self.W[self.lay.scalars + kc.S_POLE] = self.a
        self.W[self.lay.scalars + kc.S_INV_TF] = 1.0 / t_f
        self.W[self.lay.scalars + kc.S_FEEDFORWARD] = 1.0

    def reset(self, r0) -> None:
        self.W[self.lay.block(self.kc.FILTER)] = r0

    def step(self, r):
        f, rd, rdd = np.empty(2), np.empty(2), np.empty(2)
        self.kc.prefilter(self.W, 2, np.asarray(r, dtype=float), f, rd, rdd)
        return f, rd, rdd


def _pf_step(pf, r):
    """The prefilter's (r_f, rd_f, rdd_f) at one sample, flattened to (rf1, rf2, rdf1, rdf2, rddf1, rddf2)."""
    f, fd, fdd = pf.step(list(r))
    return (*(float(v) for v in f), *(float(v) for v in fd), *(float(v) for v in fdd))


def test_prefilter_matches_exact_discretisation():
    """The prefilter kernel equals the zero-order-hold equivalent of 1/(T_F s + 1) and the continuous
    response."""
    t_f, Tc = 0.15, 0.005
    pf = KernelPrefilter(t_f, Tc)
    num, den, _ = signal.cont2discrete(([1.0], [t_f, 1.0]), Tc, method="zoh")
    # The zero-order-hold equivalent is (1 - a) / (z - a).
    np.testing.assert_allclose(den, [1.0, -pf.a], rtol=1e-12)
    np.testing.assert_allclose(np.ravel(num), [0.0, 1.0 - pf.a], rtol=1e-12, atol=1e-15)
    assert pf.a == math.exp(-Tc / t_f)
    rng = np.random.default_rng(2)
    n = 120
    r = np.repeat(rng.uniform(-2, 2, size=(n // 20, 2)), 20, axis=0)  # piecewise constant [rad]
    r0 = np.array([0.3, -0.1])
    pf.reset(r0)
    out = np.array([_pf_step(pf, rk) for rk in r])  # (n, 6)
    # Continuous filter, input held over each period, on a fine grid of 50 points per period.
    fine = 50
    t = np.arange(n * fine + 1) * (Tc / fine)
    u = np.vstack((np.repeat(r, fine, axis=0), r[-1:]))
    for j in range(2):
        _, y, _ = signal.lsim(([1.0], [t_f, 1.0]), u[:, j], t, X0=[r0[j] * t_f], interp=False)
        np.testing.assert_allclose(out[:, j], y[:-1:fine], rtol=0, atol=1e-10)
        # One-sided differences just after k Tc (inside the period where r(k) is held).
        dt = Tc / fine
        y0, y1, y2 = y[:-1:fine], y[1::fine], y[2::fine]
        np.testing.assert_allclose(out[:, 2 + j], (y1 - y0) / dt - 0.5 * out[:, 4 + j] * dt, atol=1e-3)
        np.testing.assert_allclose(out[:, 4 + j], (y2 - 2 * y1 + y0) / dt**2, rtol=0.02, atol=1e-6)


def test_prefilter_feedforward_is_consistent():
    """rdd_f = -rd_f / T_F, and the filtered position advances by the integral of the velocity."""
    t_f, Tc = 0.15, 0.005
    pf = KernelPrefilter(t_f, Tc)
    pf.reset((0.0, 0.0))
    rows = [_pf_step(pf, (1.13, 1.10)) for _ in range(200)]
    a = math.exp(-Tc / t_f)
    for k in range(len(rows) - 1):
        f1, f2, d1, d2, dd1, dd2 = rows[k]
        assert dd1 == pytest.approx(-d1 / t_f, rel=1e-14) and dd2 == pytest.approx(-d2 / t_f, rel=1e-14)
        # r_f' decays as exp(-t/T_F) over the period, so r_f(k+1) - r_f(k) = T_F (1 - a) r_f'(k).
        assert rows[k + 1][0] - f1 == pytest.approx(t_f * (1 - a) * d1, rel=1e-12)
        assert rows[k + 1][1] - f2 == pytest.approx(t_f * (1 - a) * d2, rel=1e-12)
    # The step enters the velocity at once and the position one sample later.
    assert rows[0][:2] == (0.0, 0.0) and rows[0][2] == pytest.approx(1.13 / t_f)
    assert rows[1][0] == pytest.approx((1 - a) * 1.13)


def test_2dof_is_ctcpid_on_filtered_reference():
    """CTC-PID2dof is CTC-PID fed with the prefilter's r_f, rd_f, rdd_f, bit for bit; filter starts at q0."""
    cfg2 = CtcPid2dofConfig(alpha=(16.0, 16.0), t_f=0.15)
    two = CtcPid2dof(cfg2, Tc=0.005)
    one = CtcPid(CtcPidConfig(alpha=cfg2.alpha), Tc=0.005)
    pf = KernelPrefilter(cfg2.t_f, 0.005)
    x0 = np.array([0.2, -0.3, 0.0, 0.0])
    two.reset(x0)
    one.reset(x0)
    pf.reset(x0[:2])
    assert tuple(two.prefilter_state) == (0.2, -0.3)
    rng = np.random.default_rng(3)
    for _ in range(30):
        x = x0 + rng.normal(0, 0.01, 4)
        step_ref = (0.25, -0.28)
        f1, f2, d1, d2, dd1, dd2 = _pf_step(pf, step_ref)
        u_two = two.step(x, _ref(step_ref, (9.0, 9.0), (99.0, 99.0))).u  # qd, qdd rows are ignored
        u_one = one.step(x, _ref((f1, f2), (d1, d2), (dd1, dd2))).u
        assert np.array_equal(u_two, u_one)


def _overshoot(states, target):
    """Largest excursion beyond the target per joint, relative to the step from 0 [-], (2,)."""
    return np.max((states[:, :2] - target) * np.sign(target), axis=0) / np.abs(target)


def test_anti_windup_reduces_overshoot():
    """After a saturating step, conditional integration cuts the overshoot and the arm still settles."""
    target = np.array([0.3, 0.3])
    results = {}
    for aw in (False, True):
        ctrl = CtcPid(CtcPidConfig(anti_windup=aw), Tc=0.005)
        states, saturated = _simulate(ctrl, np.zeros(4), _ref(target), Tc=0.005, Tp=1e-4, duration=1.5)
        assert saturated
        np.testing.assert_allclose(states[-1, :2], target, atol=2e-3)
        results[aw] = _overshoot(states, target)
    assert np.all(results[True] < 0.5 * results[False])


def test_non_finite_state_gives_failed_status():
    """A NaN state yields zero torque, status 'failed' with a fallback reason, and keeps the integral."""
    ctrl = CtcPid()
    ctrl.reset(np.zeros(4))
    ctrl.step(np.zeros(4), _ref((0.01, 0.01)))
    before = ctrl.integral
    res = ctrl.step(np.array([np.nan, 0.0, 0.0, 0.0]), _ref((0.01, 0.01)))
    assert res.diagnostics.status == "failed" and res.diagnostics.fallback
    assert np.array_equal(res.u, np.zeros(2))
    assert ctrl.integral == before


@pytest.mark.parametrize("cls", [CtcPidConfig, CtcPid2dofConfig])
def test_unknown_config_key_is_rejected(cls):
    """from_dict rejects an unknown key, naming it and listing the valid ones."""
    with pytest.raises(ConfigError, match=r"^alpah: unknown option .*valid: .*alpha"):
        cls.from_dict({"alpah": 10.0})
    cfg = cls.from_dict({"alpha": [10, 12], "anti_windup": True})
    assert cfg.alpha == (10.0, 12.0) and cfg.anti_windup is True


@pytest.mark.parametrize("cls", [CtcPidConfig, CtcPid2dofConfig])
@pytest.mark.parametrize("alpha", [0.0, -1.0, (18.0, 0.0), (math.nan, 20.0), (), "fast", True])
def test_bad_alpha_is_rejected(cls, alpha):
    """alpha <= 0, non-finite or not numbers raises ConfigError naming 'alpha'."""
    with pytest.raises(ConfigError, match=r"^alpha: "):
        cls(alpha=alpha)


@pytest.mark.parametrize("ctrl_cls,cfg_cls", [(CtcPid, CtcPidConfig), (CtcPid2dof, CtcPid2dofConfig)])
def test_alpha_of_the_wrong_length_is_rejected_by_the_arm(ctrl_cls, cfg_cls):
    """Three alphas are a valid config but not for the two-joint arm: the controller names 'alpha' and n."""
    with pytest.raises(ConfigError, match=r"^alpha: needs 1 or 2 values"):
        ctrl_cls(cfg_cls(alpha=(1.0, 2.0, 3.0)), 0.005)


@pytest.mark.parametrize("t_f", [0.0, -0.15, math.inf, math.nan, "0.15", True])
def test_bad_prefilter_time_constant_is_rejected(t_f):
    """t_f <= 0 or not a finite number raises ConfigError naming 't_f'."""
    with pytest.raises(ConfigError, match=r"^t_f: "):
        CtcPid2dofConfig(t_f=t_f)


def test_bad_flags_and_period_are_rejected():
    """Non-boolean flags, Tc <= 0 and a config of the wrong class raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=r"^anti_windup: "):
        CtcPidConfig(anti_windup=1)
    with pytest.raises(ConfigError, match=r"^coulomb_compensation: "):
        CtcPid2dofConfig(coulomb_compensation="yes")
    for Tc in (0.0, -0.005, math.nan):
        with pytest.raises(ConfigError, match=r"^Tc: "):
            CtcPid(Tc=Tc)
        with pytest.raises(ConfigError, match=r"^Tc: "):
            CtcPid2dof(Tc=Tc)
    with pytest.raises(ConfigError, match=r"^config: "):
        CtcPid(CtcPid2dofConfig())


def test_coulomb_deadband_switches_compensation_off_near_rest():
    """With coulomb_deadband the Coulomb term is dropped where |qd| is below it, and kept above."""
    from controllers.base import Reference
    from controllers.ctc import CtcPid, CtcPidConfig

    ref = Reference(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    plain, banded = CtcPid(CtcPidConfig()), CtcPid(CtcPidConfig(coulomb_deadband=1e-3))
    for c in (plain, banded):
        c.reset(np.zeros(4))
    slow = np.array([0.0, 0.0, 1e-6, -1e-6])
    du = plain.step(slow, ref).u - banded.step(slow, ref).u
    np.testing.assert_allclose(du, [7.17, -1.734], atol=1e-3)
    for c in (plain, banded):
        c.reset(np.zeros(4))
    fast = np.array([0.0, 0.0, 0.1, -0.1])
    np.testing.assert_array_equal(plain.step(fast, ref).u, banded.step(fast, ref).u)
    with pytest.raises(ConfigError, match="coulomb_deadband"):
        CtcPidConfig(coulomb_deadband=-1.0)
