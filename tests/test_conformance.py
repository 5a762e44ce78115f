"""Conformance: every registered controller on every robot runs, stays within its torque limits and is deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from controllers.registry import PREDICTIVE, algorithms, entry
from tests.conftest import ARMS, LIGHT_WRIST
from tests.reference import SetpointPrefilter

PAPER = ("mpc-no", "mpc-npln", "mpc-npla", "ctc-pid", "ctc-pid2dof")
ROBOTS = ("eddm", "menagerie:franka_emika_panda", "menagerie:universal_robots_ur5e")


def _short(robot: str, **kw) -> Scenario:
    """A short run that is still checked: it lasts SETTLE_TIME = 0.5 s after its move ends (0.25 s)."""
    if robot == "eddm":
        lv = ((0, 0), (0.3, 0.4))
    else:
        from models.robots import load_robot

        lv = load_robot(robot).default_levels()[:2]
    return Scenario(
        robot=robot, dist="Cf+Zu", t_end=0.75, t_changes=(0.05,), t_move=0.2, levels=lv, zu_time=0.2, **kw
    )


def _algos() -> list[str]:
    return list(algorithms())


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("algo", _algos())
def test_every_controller_runs_within_limits_deterministically(request, robot, algo):
    """Each registered controller × robot: status ok, torques finite and within limits, the same run twice equal."""
    peer = "peer" in entry(algo).capabilities
    if "same_task" in entry(algo).capabilities:  # the Crocoddyl peers
        pytest.importorskip("crocoddyl", reason="the Crocoddyl peers need the 'croc' extra: pip install -e '.[croc]'")
    elif peer:
        pytest.importorskip("casadi", reason="the peers need the 'peers' extra: pip install -e '.[peers]'")
        pytest.importorskip("do_mpc", reason="the peers need the 'peers' extra: pip install -e '.[peers]'")
        if robot != "eddm":
            pytest.skip("peers on 6-7 joint arms take 20-30 ms a step; tests/test_peers.py covers the Panda")
    if robot != "eddm":
        request.getfixturevalue("menagerie")
    spec = RunSpec.make(algo, _short(robot))
    a, b = run(spec), run(spec)
    assert a.status == "ok", a.reason
    u_max = spec.scenario.robot_obj.u_max
    assert np.all(np.isfinite(a.u)) and np.all(np.abs(a.u) <= u_max + 1e-12)
    assert a.u.shape[1] == spec.scenario.n_joints
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    if PREDICTIVE in entry(algo).capabilities:
        assert a.diagnostics[-1].predicted.shape == (spec.controller_options()["N"], spec.scenario.n_joints)


def _prefiltered(result, t_f: float) -> np.ndarray:
    """The reference as CTC-PID2dof's prefilter passes it on, (samples, n)."""
    pf = SetpointPrefilter(t_f, result.spec.scenario.Tc)
    pf.reset(result.q_ref[0])
    return np.array([pf.step(list(r))[0] for r in result.q_ref[:-1]])


@pytest.mark.parametrize("arm", [f"menagerie:{a}" for a in ARMS] + [f"mjcf:{LIGHT_WRIST}"])
def test_new_arm_tracks_with_default_tuning(menagerie, arm):
    """Default reference and tuning: all five paper controllers ok, within limits, max |e| < 10 mrad on the nominal arm
    (the seven shipped arms and the project's own light-wrist arm, which none of the tuning was fitted to).

    CTC-PID2dof shapes the reference with its prefilter (T_F = 0.15 s), by design: its error is
    measured against the prefiltered reference (README, 'Any rigid arm').
    """
    for algo in PAPER:
        res = run(RunSpec.make(algo, Scenario(robot=arm, dist="nominal")))
        assert res.status == "ok", (algo, res.reason)
        assert np.all(np.abs(res.u_applied) <= res.spec.scenario.robot_obj.u_max + 1e-12)
        if algo == "ctc-pid2dof":
            err = np.abs(_prefiltered(res, res.spec.resolved()["controller"]["t_f"]) - res.q[:-1]).max()
        else:
            err = max(res.metrics["max_abs_error"])
        assert err < 0.010, (algo, err)


def test_user_arm_from_mjcf_path(menagerie):
    """An arm given as mjcf:PATH runs like the Menagerie one of the same file, with the same numbers."""
    path = menagerie / "universal_robots_ur5e" / "ur5e.xml"
    a = run(
        RunSpec.make(
            "mpc-npla",
            Scenario(
                robot=f"mjcf:{path}",
                dist="nominal",
                t_end=0.7,
                t_changes=(0.15,),
                t_move=0.05,
                levels=None if False else _levels("menagerie:universal_robots_ur5e"),
            ),
        )
    )
    b = run(
        RunSpec.make(
            "mpc-npla",
            Scenario(
                robot="menagerie:universal_robots_ur5e",
                dist="nominal",
                t_end=0.7,
                t_changes=(0.15,),
                t_move=0.05,
                levels=_levels("menagerie:universal_robots_ur5e"),
            ),
        )
    )
    assert a.status == b.status == "ok"
    np.testing.assert_array_equal(a.u, b.u)


def _levels(robot: str):
    from models.robots import load_robot

    return load_robot(robot).default_levels()[:2]


def test_zu_acts_on_the_chosen_joint(menagerie):
    """An external torque can act on any joint: zu_joint picks it, zu_torque sets it."""
    sc = Scenario(robot="menagerie:franka_emika_panda", dist="Zu", zu_joint=4, zu_torque=2.5)
    tau = sc.external_torque(2.0)
    assert tau.shape == (7,) and tau[4] == 2.5 and np.count_nonzero(tau) == 1
    assert not sc.external_torque(1.0).any()


def test_zu_default_is_a_quarter_of_the_limit_of_its_joint(menagerie):
    """Without zu_torque, Zu is 25 % of the torque limit of the joint it acts on (iiwa14: 80 N m on joint 2, 44 on joint 4)."""
    default = Scenario(robot="menagerie:kuka_iiwa_14", dist="Zu")
    assert default.zu_joint == 1 and default.zu_torque == 80.0
    elbow = Scenario(robot="menagerie:kuka_iiwa_14", dist="Zu", zu_joint=3)
    assert elbow.zu_torque == 44.0 and elbow.external_torque(2.0)[3] == 44.0
    assert Scenario(robot="eddm", dist="Cf+Zu", zu_joint=0).zu_torque == 4.0  # the EDDM keeps the paper's 4 N m
