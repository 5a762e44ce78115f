"""The Crocoddyl and mim-solvers peers (controllers/peers/crocoddyl_mpc.py): dynamics check, guards, tracking.

Skipped without the 'croc' extra (pip install -e ".[croc]"), except the install-hint tests.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.base import Reference
from controllers.peers import crocoddyl_mpc as cm
from models.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
TC = 0.005  # [s]

try:
    cm.import_mim_solvers()
    SKIP = None
except ConfigError as exc:
    SKIP = str(exc)
needs_croc = pytest.mark.skipif(SKIP is not None, reason=f"the 'croc' extra is not installed: {SKIP}")
NAMES = ("crocoddyl-fddp", "crocoddyl-boxfddp", "mim-sqp", "mim-csqp")


def _eddm():
    from models.eddm.analytic import EddmAnalytic

    return EddmAnalytic()


def _ref(q, N: int) -> Reference:
    Q = np.tile(np.asarray(q, dtype=float), (N + 1, 1))
    return Reference(Q, np.zeros_like(Q), np.zeros_like(Q))


# -- without the extra -------------------------------------------------------------------------------
def test_missing_crocoddyl_gives_the_install_hint(monkeypatch):
    """Without Crocoddyl, building any of the four peers is a ConfigError naming pip install -e ".[croc]"."""
    monkeypatch.setitem(sys.modules, "crocoddyl", None)
    for name in NAMES:
        cls = cm.CROC_PEERS[name][0]
        with pytest.raises(ConfigError, match=r'pip install -e "\.\[croc\]"'):
            cls(cls.config_cls(), TC, _eddm())


def test_entries_register_the_four_names():
    """The registry knows the four peers under their names, each with its config class, tagged 'peer'."""
    from controllers.registry import entries

    got = entries()
    for name in NAMES:
        assert got[name].factory is cm.CROC_PEERS[name][0] and "peer" in got[name].capabilities


def test_rate_limits_and_bad_options_are_refused():
    """du_max (needs the torque in the state) and out-of-range options are one-line ConfigErrors."""
    with pytest.raises(ConfigError, match="^du_max: "):
        cm.CrocConfig(du_max=(1.0,))
    with pytest.raises(ConfigError, match="^max_iter: "):
        cm.CrocConfig(max_iter=0)
    with pytest.raises(ConfigError, match="^hold_weight: "):
        cm.CrocConfig(hold_weight=-1.0)
    with pytest.raises(ConfigError, match="^qp_tol: "):
        cm.CsqpConfig(qp_tol=0.0)
    with pytest.raises(ConfigError, match="valid: "):
        cm.CrocConfig.from_dict({"solver": "x"})


# -- with the extra ----------------------------------------------------------------------------------
@needs_croc
def test_dynamics_check_passes_on_the_eddm_and_the_panda(menagerie):
    """With the pinned Pinocchio, Crocoddyl's dynamics equal the model's aba (EDDM by eddm.xml, Panda)."""
    from models.robots import load_robot

    eddm = cm.CrocoddylFddp(cm.CrocConfig(N=18), TC, _eddm())
    panda = cm.CrocoddylFddp(
        cm.CrocConfig(N=5, psi=(10.0,), lam=(1e-4,)),
        0.001,
        load_robot("menagerie:franka_emika_panda").controller_model(),
    )
    assert eddm.dynamics_error <= 1e-12 and panda.dynamics_error <= 1e-12
    assert cm.install_problem() is None


@needs_croc
def test_dynamics_check_refuses_a_wrong_model(monkeypatch):
    """Crocoddyl dynamics without gravity (what pin 4.1.0 gives) are refused, naming versions and the pin."""
    real = cm.croc_pinocchio_model

    def without_gravity(robot):
        model, perm = real(robot)
        model.gravity.linear = np.zeros(3)
        return model, perm

    monkeypatch.setattr(cm, "croc_pinocchio_model", without_gravity)
    with pytest.raises(ConfigError) as info:
        cm.CrocoddylFddp(cm.CrocConfig(N=18), TC, _eddm())
    msg = str(info.value)
    assert "\n" not in msg and "crocoddyl 3" in msg and "pin==4.0.0 libpinocchio==4.0.0" in msg
    assert cm.install_problem() == msg  # what bench perf --peers reports as the rows' reason to skip


@needs_croc
def test_cost_is_the_stated_least_squares():
    """Any trajectory costs sum |yref - q|^2_Psi + |u0 - u(k-1)|^2_Lam + hold/N sum_p |u_p - u(k-1)|^2_Lam."""
    cfg = cm.CrocConfig(N=18, psi=(10.0, 20.0), lam=(1e-4, 1e-3), hold_weight=5.0, disturbance_model=False)
    c = cm.CrocoddylFddp(cfg, TC, _eddm())
    rng = np.random.default_rng(3)
    Q = rng.uniform(-1.0, 1.0, (19, 2))
    x = np.array([0.2, -0.1, 0.0, 0.0])  # at rest: no viscous feedforward, u_c = u
    c.reset(x, np.array([3.0, -2.0]))
    c.step(x, Reference(Q, np.zeros_like(Q), np.zeros_like(Q)))
    xs = [rng.uniform(-1.0, 1.0, 4) for _ in range(19)]
    us = [rng.uniform(-5.0, 5.0, 2) for _ in range(18)]
    got = c.problem.calc(xs, us)
    psi, lam, u_prev = np.array([10.0, 20.0]), np.array([1e-4, 1e-3]), np.array([3.0, -2.0])
    want = sum(psi @ (Q[p] - xs[p][:2]) ** 2 for p in range(1, 19))
    want += lam @ (us[0] - u_prev) ** 2 + 5.0 / 18 * sum(lam @ (u - u_prev) ** 2 for u in us[1:])
    assert got == pytest.approx(want, rel=1e-12)


@needs_croc
def test_non_nominal_eddm_is_refused():
    """An EDDM model with other parameters than eddm.xml's is refused, not silently replaced."""
    import dataclasses

    from models.eddm.analytic import EddmAnalytic
    from models.eddm.params import NOMINAL

    other = EddmAnalytic(dataclasses.replace(NOMINAL, p1=NOMINAL.p1 * 1.1))
    with pytest.raises(ConfigError, match="^robot: .*nominal"):
        cm.CrocoddylFddp(cm.CrocConfig(N=18), TC, other)


@needs_croc
def test_csqp_guard_keeps_the_process_alive():
    """A non-finite warm start or state never reaches CSQP (which would SIGABRT): fresh interpreter, exit 0.

    After a non-finite measurement the next finite one is solved again. Also checks that
    ``import_mim_solvers`` works in an interpreter that has not imported Crocoddyl.
    """
    code = (
        "import numpy as np\n"
        "from controllers.peers import crocoddyl_mpc as cm\n"
        "from controllers.base import Reference\n"
        "c = cm.MimCsqp(cm.CsqpConfig(N=18), 0.005)\n"
        "Q = np.zeros((19, 2)); ref = Reference(Q, Q, Q)\n"
        "c.step(np.zeros(4), ref)\n"
        "xs, us, ff = c._plan\n"
        "xs[3, 1] = np.nan\n"
        "r = c.step(np.zeros(4), ref)\n"
        "assert r.diagnostics.fallback is None and np.all(np.isfinite(r.u)), r.diagnostics\n"
        "solved, why = c._solve([np.full(4, np.nan)] * 19, [np.zeros(2)] * 18)\n"
        "assert why is not None and 'non-finite' in why\n"
        "r = c.step(np.array([np.nan, 0, 0, 0]), ref)\n"
        "assert r.diagnostics.status == 'hold' and r.diagnostics.degraded, r.diagnostics\n"
        "r = c.step(np.zeros(4), ref)\n"
        "assert r.diagnostics.fallback is None, r.diagnostics\n"
        "print('alive')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "alive", (proc.returncode, proc.stderr[-2000:])


@needs_croc
def test_fddp_failure_holds_the_last_torque():
    """FDDP's False at the largest regularisation is a counted hold of u(k-1); the next step solves again."""
    c = cm.CrocoddylFddp(cm.CrocConfig(N=18), TC, _eddm())
    x = np.array([0.1, -0.2, 0.0, 0.0])
    c.reset(x, np.array([5.0, -1.0]))

    class Failing:
        iter, preg, reg_max, cost = 0, 1e9, 1e9, np.nan
        xs = us = ()

        def solve(self, *args):
            return False

    real, c.solver = c.solver, Failing()
    r = c.step(x, _ref([0.3, 0.1], 18))
    assert r.diagnostics.status == "hold" and r.diagnostics.degraded
    assert "largest regularisation" in r.diagnostics.fallback
    np.testing.assert_array_equal(r.u, [5.0, -1.0])
    c.solver = real
    r = c.step(x, _ref([0.3, 0.1], 18))
    assert r.diagnostics.fallback is None and r.diagnostics.status in ("ok", "max_iter")


@needs_croc
def test_kept_plan_is_a_copy_of_the_solver_memory():
    """The plan kept for the warm start does not change when the solver runs again (xs/us are views)."""
    c = cm.CrocoddylFddp(cm.CrocConfig(N=18), TC, _eddm())
    c.step(np.zeros(4), _ref([0.3, 0.1], 18))
    xs, us, _ = c._plan
    before = (xs.copy(), us.copy())
    c.step(np.array([0.01, 0.0, 0.1, 0.0]), _ref([0.5, 0.2], 18))
    np.testing.assert_array_equal(xs, before[0])
    np.testing.assert_array_equal(us, before[1])


@needs_croc
@pytest.mark.parametrize("name", NAMES)
def test_one_iteration_or_to_convergence(name):
    """max_iter = 1 makes one iteration from a cold start; max_iter = 100 runs to the stopping rule (ok)."""
    cls = cm.CROC_PEERS[name][0]
    ref = _ref([0.3, 0.1], 18)
    one = cls(cls.config_cls(N=18), TC, _eddm())
    r1 = one.step(np.zeros(4), ref)
    many = cls(cls.config_cls(N=18, max_iter=100), TC, _eddm())
    r2 = many.step(np.zeros(4), ref)
    assert r1.diagnostics.iterations == 1 and r1.diagnostics.status == "max_iter"
    assert r2.diagnostics.status == "ok" and r2.diagnostics.iterations > 1
    assert r2.diagnostics.cost <= r1.diagnostics.cost
    assert np.all(np.abs(r2.u) <= _eddm().u_max)


@needs_croc
def test_box_peers_keep_the_plan_within_the_torque_limits():
    """BoxFDDP's bounds and CSQP's constraints hold the planned torques within u_max (FDDP's exceed it)."""
    ref = _ref([1.5, 1.0], 18)  # far: the unconstrained plan saturates
    u_max = _eddm().u_max
    for name, within in (("crocoddyl-fddp", False), ("crocoddyl-boxfddp", True), ("mim-csqp", True)):
        cls = cm.CROC_PEERS[name][0]
        c = cls(cls.config_cls(N=18, max_iter=50), TC, _eddm())
        c.step(np.zeros(4), ref)
        xs, us, ff = c._plan
        excess = float(np.max(np.abs(us + ff) - u_max))
        assert (excess <= 1e-4) == within, (name, excess)


@needs_croc
def test_joint_order_is_mapped_by_name(menagerie):
    """A model whose q lists the joints in another order gives the same torques, permuted."""
    from models.pinocchio_model import PinocchioModel

    path = menagerie / "franka_emika_panda" / "panda_nohand.xml"
    names = [f"joint{i}" for i in range(1, 8)]
    u_max = [87.0] * 4 + [12.0] * 3
    order = [6, 0, 5, 1, 4, 2, 3]
    a = PinocchioModel(path, names, u_max)
    b = PinocchioModel(path, [names[i] for i in order], [u_max[i] for i in order])
    cfg = {"N": 8, "psi": (10.0,), "lam": (1e-4,)}
    ca = cm.CrocoddylBoxFddp(cm.CrocConfig(**cfg), 0.001, a)
    cb = cm.CrocoddylBoxFddp(cm.CrocConfig(**cfg), 0.001, b)
    q0 = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0])
    x = np.concatenate([q0, np.full(7, 0.1)])
    for c, idx in ((ca, list(range(7))), (cb, order)):
        c.reset(x[np.r_[idx, np.add(idx, 7)]])
    for _ in range(3):
        ra = ca.step(x, _ref(q0 + 0.1, 8))
        rb = cb.step(x[np.r_[order, np.add(order, 7)]], _ref((q0 + 0.1)[order], 8))
        np.testing.assert_allclose(rb.u, ra.u[order], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rb.diagnostics.predicted, ra.diagnostics.predicted[:, order], atol=1e-12)
        x = x + 0.001


@needs_croc
@pytest.mark.parametrize("name", NAMES)
def test_delay_and_step_reference_on_the_eddm(name):
    """A delay of one sample and a step (internal reference): every peer's run is ok, predictions (N, n)."""
    from bench.runner import RunSpec, run
    from bench.scenarios import Scenario

    sc = Scenario(
        dist="Cf+Zu", ref="step", delay=1, t_end=0.6, t_changes=(0.05,), levels=((0, 0), (0.4, 0.3)), zu_time=0.3
    )
    res = run(RunSpec.make(name, sc))
    assert res.status == "ok", res.reason
    assert res.spec.controller_options()["delay"] == 1 and res.spec.controller_options()["t_ref"] == 0.95
    assert res.diagnostics[-1].predicted.shape == (18, 2)
    assert max(res.metrics["max_abs_error"][k] for k in range(2)) < 0.45  # the step itself is 0.4 rad


@needs_croc
@pytest.mark.parametrize("name", ["crocoddyl-fddp", "crocoddyl-boxfddp"])
def test_closed_loop_on_the_panda_at_1khz_tracks(menagerie, name):
    """The Panda at Tc = 1 ms, N = 90, default weights and reference (first move): ok, max |e| < 10 mrad."""
    from bench.runner import RunSpec, run
    from bench.scenarios import Scenario
    from models.robots import load_robot

    levels = load_robot("menagerie:franka_emika_panda").default_levels()[:2]
    sc = Scenario(
        robot="menagerie:franka_emika_panda",
        dist="nominal",
        Tc=0.001,
        t_end=1.15,
        t_changes=(0.15,),
        levels=levels,
    )
    res = run(RunSpec.make(name, sc))
    assert res.status == "ok", res.reason
    assert res.spec.controller_options()["N"] == 90
    assert max(res.metrics["max_abs_error"]) < 0.010, res.metrics["max_abs_error"]
    assert np.all(np.abs(res.u) <= sc.robot_obj.u_max + 1e-12)


@needs_croc
def test_perf_peers_rows_carry_the_algo_names(menagerie, capsys):
    """`bench perf --peers --robot menagerie:franka_emika_panda --json`: a row per peer, by algo name."""
    from bench.cli import main

    argv = [
        "perf", "--peers", "--robot", "menagerie:franka_emika_panda", "--tc", "0.005", "--t-end", "1.2",
        "--refs", "cubic", "--no-arms", "--json", "--timed-runs", "2",
        "--only", "mpc-npln,crocoddyl-fddp,crocoddyl-boxfddp,mim-sqp,mim-csqp",
    ]  # fmt: skip
    assert main(argv) == 0
    rows = json.loads(capsys.readouterr().out)["peers"]
    got = {r["label"]: r for r in rows}
    for name in NAMES:
        assert got[name]["algo"] == name and got[name]["status"] == "ok", got[name]
        assert got[name]["median_us"] > 0 and len(got[name]["round_medians_us"]) == 2
        assert len(got[name]["max_abs_error"]) == 7
