"""Tests of the default tuning of arms other than the EDDM: CTC poles per joint, MPC weights, the EDDM's stay."""

from __future__ import annotations

import numpy as np
import pytest

from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from controllers import defaults as D  # noqa: N812 - as in controllers/paper_entries.py
from controllers.base import Reference
from controllers.ctc import CtcPid, CtcPidConfig
from models.robot import RobotModel
from tests.conftest import ARMS, LIGHT_WRIST


def _closed_loop_matrix(alpha_tc: float, delay: int) -> np.ndarray:
    """The CTC-PID loop on an exact model (one double integrator, torque held over Tc = 1, acting
    ``delay`` samples late) as x(k+1) = A x(k), x = [q, qd, I(k-1), v(k-1), ..., v(k-delay)]."""
    a = alpha_tc
    kp, kd, ki = 3 * a * a, 3 * a, a**3
    v_row = np.array([-(kp + ki), -kd, ki])  # v(k) with e = -q, I(k) = I(k-1) - q
    A = np.zeros((3 + delay, 3 + delay))
    A[2, :3] = [-1.0, 0.0, 1.0]
    if delay == 0:
        A[0, :3] = np.array([1.0, 1.0, 0.0]) + 0.5 * v_row
        A[1, :3] = np.array([0.0, 1.0, 0.0]) + v_row
        return A
    A[0, :2], A[0, 2 + delay] = [1.0, 1.0], 0.5
    A[1, 1], A[1, 2 + delay] = 1.0, 1.0
    A[3, :3] = v_row
    for i in range(1, delay):
        A[3 + i, 2 + i] = 1.0
    return A


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_sampling_bound_keeps_the_sampled_loop_stable_with_margin(delay):
    """At alpha = ALPHA_TC / ((1 + d) Tc) the sampled exact loop is stable, and 3.5 times faster it is not."""
    bound = D.ALPHA_TC / (1 + delay)
    rho = max(abs(np.linalg.eigvals(_closed_loop_matrix(bound, delay))))
    assert rho < 0.97
    assert max(abs(np.linalg.eigvals(_closed_loop_matrix(2.3 * bound, delay)))) < 1.0
    assert max(abs(np.linalg.eigvals(_closed_loop_matrix(3.5 * bound, delay)))) > 1.0


class _UnitInertia(RobotModel):
    """n decoupled unit inertias, no gravity or friction: CTC-PID's u is then its commanded acceleration."""

    def __init__(self, n: int) -> None:
        self.name, self.n, self.joint_names = "unit", n, tuple(f"j{i}" for i in range(n))
        self.u_max = np.full(n, 1e9)
        self.q_min, self.q_max = np.full(n, -np.inf), np.full(n, np.inf)
        self.fv = self.fc_pos = self.fc_neg = np.zeros(n)

    def mass_matrix(self, q):  # noqa: ANN001, ANN201
        return np.eye(self.n)

    def bias(self, q, qd):  # noqa: ANN001, ANN201
        return np.zeros(self.n)

    def accel_derivatives(self, q, qd, u):  # noqa: ANN001, ANN201
        raise NotImplementedError


def test_ideal_loop_is_the_ctc_law_on_an_exact_model():
    """ideal_ctc_accelerations gives, per candidate pole, CtcPid's own torques on unit inertias held over Tc."""
    Tc, n, K = 0.005, 2, 160
    sc = Scenario(robot="eddm", t_end=K * Tc, t_changes=(0.1,), levels=((0.0, 0.0), (0.3, -0.2)), dist="Cf")
    q_r, qd_r, qdd_r = sc.reference(np.arange(K) * Tc)
    alphas = np.array([20.0, 37.0])
    V = D.ideal_ctc_accelerations(q_r, qd_r, qdd_r, Tc, alphas)
    for c, alpha in enumerate(alphas):
        ctrl = CtcPid(CtcPidConfig(alpha=(alpha, alpha), kernel="python"), Tc, _UnitInertia(n))
        ctrl.reset(np.zeros(2 * n))
        q, qd = q_r[0].copy(), np.zeros(n)
        for k in range(K):
            ref = Reference(q_r[k : k + 1], qd_r[k : k + 1], qdd_r[k : k + 1])
            u = ctrl.step(np.concatenate([q, qd]), ref).u
            np.testing.assert_allclose(V[k, :, c], u, rtol=1e-12, atol=1e-9)
            q, qd = q + Tc * qd + 0.5 * Tc * Tc * u, qd + Tc * u


def _tuning(robot: str, Tc: float, algo: str = "ctc-pid", **scenario) -> tuple[D.CtcTuning, RunSpec]:
    spec = RunSpec.make(algo, Scenario(robot=robot, dist="nominal", Tc=Tc, **scenario))
    ctx = spec.context()
    two_dof = algo == "ctc-pid2dof"
    tuning = D.ctc_tuning(
        ctx.robot, Tc, tuple(a[:-1] for a in ctx.reference), D.ALPHA_2DOF if two_dof else D.ALPHA,
        delay=ctx.delay, prefilter_t_f=0.15 if two_dof else None,
    )  # fmt: skip
    return tuning, spec


@pytest.mark.parametrize("Tc", [0.005, 0.001])
@pytest.mark.parametrize("arm", [f"menagerie:{a}" for a in ARMS] + [f"mjcf:{LIGHT_WRIST}"])
def test_every_joint_keeps_its_torque_demand_within_its_share(menagerie, arm, Tc):
    """Each joint's pole lies between the floor and the sampling bound, its predicted demand within TORQUE_SHARE of
    its limit (or the pole is at the floor), and the run's resolved config uses exactly these poles."""
    tuning, spec = _tuning(arm, Tc)
    alpha, demand, u_max = (np.array(v) for v in (tuning.alpha, tuning.demand, tuning.u_max))
    assert np.all(alpha >= D.ALPHA - 1e-9) and np.all(alpha * Tc <= D.ALPHA_TC + 1e-12)
    for j, bound in enumerate(tuning.bound):
        assert demand[j] <= D.TORQUE_SHARE * u_max[j] or bound == "floor", (j, demand[j] / u_max[j])
        assert (bound == "sampling") == (abs(alpha[j] * Tc - D.ALPHA_TC) < 1e-12)
    assert spec.resolved()["controller"]["alpha"] == list(tuning.alpha)


@pytest.mark.parametrize("arm", [a for a in ARMS if a != "ufactory_xarm7"])
def test_ideal_loop_predicts_the_peak_torque_of_the_mujoco_run(menagerie, arm):
    """On a frictionless shipped arm the demand of the ideal sampled loop is the MuJoCo run's peak torque within 1 %
    of each limit (the model is exact but for MuJoCo's integration and the arm's deviations from its reference)."""
    tuning, spec = _tuning(f"menagerie:{arm}", 0.005)
    result = run(spec)
    assert result.status == "ok", result.reason
    measured = np.abs(result.u).max(axis=0)
    margin = D.FRICTION_MARGIN * np.asarray(spec.scenario.robot_obj.controller_model().fc_pos)
    predicted = np.array(tuning.demand) - margin
    assert np.all(np.abs(measured - predicted) <= 0.01 * np.array(tuning.u_max)), (measured, predicted)


def test_new_arm_tracks_within_10_mrad_where_the_uniform_pole_did_not(menagerie):
    """The light-wrist arm: the per-joint poles track within 10 mrad on every joint; the former 20 rad/s on every
    joint exceeds 10 mrad at the wrist, as the predicted friction error says (0.27 (M^-1 fc)_j / alpha_j^2)."""
    robot = f"mjcf:{LIGHT_WRIST}"
    tuning, spec = _tuning(robot, 0.005)
    new = run(spec)
    old = run(RunSpec.make("ctc-pid", spec.scenario, alpha=(D.ALPHA,) * 6))
    assert new.status == old.status == "ok"
    assert max(new.metrics["max_abs_error"]) < 0.010
    assert max(old.metrics["max_abs_error"]) > 0.010
    predicted = np.array(tuning.friction_error)
    measured = np.array(new.metrics["max_abs_error"])
    wrist = slice(3, 6)
    assert np.all(measured[wrist] < 1.5 * predicted[wrist]) and np.all(measured[wrist] > 0.5 * predicted[wrist])


def test_eddm_keeps_the_papers_poles():
    """On the EDDM the defaults are the paper's Table 3 and 4 poles (the paper grid's ISE does not move)."""
    for algo, alpha in (("ctc-pid", [18.0, 20.0]), ("ctc-pid2dof", [16.0, 16.0])):
        for Tc in (0.005, 0.001):
            spec = RunSpec.make(algo, Scenario(robot="eddm", dist="Cf+Zu", Tc=Tc))
            assert spec.resolved()["controller"]["alpha"] == alpha


def test_user_alpha_wins_over_the_rule(menagerie):
    """An alpha given by the user is kept as given on an arm."""
    sc = Scenario(robot="menagerie:universal_robots_ur5e", dist="nominal")
    spec = RunSpec.make("ctc-pid", sc, alpha=(11.0,) * 6)
    assert spec.resolved()["controller"]["alpha"] == [11.0] * 6


def test_step_reference_keeps_the_floor(menagerie):
    """With steps the PID sees a whole move as error at once: no joint goes above the floor within its share."""
    tuning, _ = _tuning("menagerie:universal_robots_ur5e", 0.005, ref="step")
    assert tuning.alpha == (D.ALPHA,) * 6 and set(tuning.bound) == {"floor"}


def test_move_weight_scales_with_one_over_tc(menagerie):
    """lam is the 5 ms rule times (0.005 / Tc)^2 at the same horizon in seconds; psi does not change."""
    from models.robots import load_robot

    model = load_robot("menagerie:kinova_gen3").controller_model()
    psi5, lam5 = D.mpc_weights(model, 0.005, 18)
    psi1, lam1 = D.mpc_weights(model, 0.001, 90)
    assert psi1 == psi5
    np.testing.assert_allclose(np.array(lam1), 25.0 * np.array(lam5), rtol=1e-12)
