"""The peers (controllers/peers/): the CasADi model equals Pinocchio, configs, lockstep with MPC-NO.

The lockstep tests replay one closed-loop run of our MPC-NO (the paper's Euler plant with
Coulomb friction, 0.75 s of the cubic reference) and have every peer solve the same problem (7)
at every sample (same state, reference window and torque history). Converged peers must give our
torque to 1e-4 N m with our cost to 1e-6 relative: the solvers stop at tolerances of about 1e-7 N m
on this problem (their optimality conditions are scaled, see ``Formulation``), and our MPC-NO at
``tol = 1e-10`` about 3e-7 N m from the optimum, so 1e-4 leaves a wide margin while any error in
the formulation (model, delay, reference, weights, limits) would show as O(0.1-10) N m.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

casadi = pytest.importorskip("casadi", reason="the peers need CasADi: pip install -e '.[peers]'")

from controllers.base import Reference  # noqa: E402
from controllers.peers import PEERS, defaults, entries  # noqa: E402
from controllers.peers.casadi_model import (  # noqa: E402
    INSTALL_HINT,
    bias_function,
    euler_step_function,
    mass_matrix_function,
)
from controllers.peers.casadi_mpc import (  # noqa: E402
    CasadiIpopt,
    CasadiRti,
    CasadiSqp,
    DoMpc,
    DoMpcConfig,
    IpoptConfig,
    RtiConfig,
    SqpConfig,
    import_do_mpc,
)
from controllers.peers.lockstep import lockstep, record, windows  # noqa: E402
from controllers.peers.problem import PeerConfig, Solved  # noqa: E402
from models.arms import MENAGERIE_HINT  # noqa: E402
from models.eddm.analytic import EddmAnalytic  # noqa: E402
from models.eddm.params import NOMINAL  # noqa: E402
from models.errors import ConfigError, EddmError  # noqa: E402
from models.fast import eddm as fe  # noqa: E402

TC = 0.005  # [s]
TP = 1e-4  # [s] plant substep
N = 18
PANDA = (
    Path(os.environ.get("MENAGERIE_ROOT") or Path(__file__).resolve().parents[2] / "shared" / "menagerie")
    / "franka_emika_panda"
    / "panda_nohand.xml"
)
"""The Menagerie Panda: under MENAGERIE_ROOT, else beside the checkout (absent in a user's clone: those
tests skip)."""

try:
    import_do_mpc()  # do-mpc warns about its optional features on import; this silences them
    HAVE_DO_MPC = True
except ConfigError:
    HAVE_DO_MPC = False
needs_do_mpc = pytest.mark.skipif(
    not HAVE_DO_MPC, reason="do-mpc is not installed: pip install -e '.[peers]'"
)
CONFIGS = (IpoptConfig, SqpConfig, RtiConfig, DoMpcConfig)


# -- helpers ---------------------------------------------------------------------------------------
def cubic(t: np.ndarray, a=(0.0, 0.0), b=(1.13, 1.10), t0: float = 0.15, T: float = 0.5) -> np.ndarray:
    """The paper's cubic move from a to b starting at t0 over T seconds [rad], (len(t), 2)."""
    s = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
    return np.asarray(a) + (np.asarray(b) - np.asarray(a)) * (3 * s**2 - 2 * s**3)


def constant_ref(q, horizon: int = N) -> Reference:
    Q = np.tile(np.asarray(q, dtype=float), (horizon + 1, 1))
    return Reference(Q, np.zeros_like(Q), np.zeros_like(Q))


def euler_plant(x, u):
    """The paper's plant: 50 explicit-Euler substeps of 0.1 ms with Coulomb friction (35)."""
    return EddmAnalytic().simulate_euler(x, u, round(TC / TP), TP)


def our_mpc_no(options: dict):
    """Our MPC-NO through the registry (or, while the refactor is in flight, controllers.mpc directly)."""
    try:
        from controllers.registry import make_controller

        return make_controller("mpc-no", TC, options, EddmAnalytic())
    except ImportError:
        from controllers.mpc import MpcConfig, MpcNO

        return MpcNO(MpcConfig(**options), TC, NOMINAL)


def pinocchio_or_skip():
    return pytest.importorskip("pinocchio", reason="Pinocchio ('pin') is not installed")


class PinStandIn:
    """The least a Pinocchio-backed robot must offer the peers: pin_model, n, u_max, fv."""

    def __init__(self, model, joint_names=None, u_max=50.0) -> None:
        self.pin_model = model
        self.n = model.nv
        self.u_max = np.full(model.nv, u_max)
        self.fv = np.asarray(model.damping, dtype=float).copy()
        if joint_names is not None:
            self.joint_names = tuple(joint_names)


# -- the CasADi model ------------------------------------------------------------------------------
def test_eddm_euler_step_equals_the_analytic_model():
    """The CasADi Euler step of the EDDM equals the kernel's (3) at random states and torques."""
    f = euler_step_function(EddmAnalytic(), TC)
    P = fe.params_array(NOMINAL)
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform([-np.pi, -np.pi, -5, -5], [np.pi, np.pi, 5, 5])
        u = rng.uniform(-200, 200, 2)
        want = np.array(fe.step(P, TC, *x, *u))
        np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), want, rtol=0, atol=1e-12)


def test_panda_model_equals_pinocchio():
    """On the Menagerie Panda, M (with armature), C qd + g and the Euler step equal Pinocchio to 1e-10."""
    pin = pinocchio_or_skip()
    if not PANDA.is_file():
        pytest.skip(f"{PANDA} is not available: {MENAGERIE_HINT}")
    model = pin.buildModelFromMJCF(str(PANDA))
    data = model.createData()
    robot = PinStandIn(model)
    M_fn, b_fn, f = mass_matrix_function(robot), bias_function(robot), euler_step_function(robot, TC)
    rng = np.random.default_rng(1)
    for _ in range(100):
        q = pin.randomConfiguration(model)
        qd = rng.normal(0.0, 2.0, model.nv)
        u = rng.normal(0.0, 20.0, model.nv)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(np.asarray(M_fn(q)), M, rtol=0, atol=1e-10)
        np.testing.assert_allclose(
            np.asarray(b_fn(q, qd)).ravel(), pin.nonLinearEffects(model, data, q, qd), atol=1e-10
        )
        qdd = pin.aba(model, data, q, qd, u - robot.fv * qd)
        x_next = np.concatenate([q + TC * qd, qd + TC * qdd])
        np.testing.assert_allclose(np.asarray(f(np.concatenate([q, qd]), u)).ravel(), x_next, atol=1e-10)


def random_tree_model(pin, joint_models, seed: int = 3):
    """A chain of random placements and inertias with the given joint models."""
    pin.seed(seed)
    model = pin.Model()
    parent = 0
    for i, jm in enumerate(joint_models):
        parent = model.addJoint(parent, jm, pin.SE3.Random(), f"j{i}")
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
    model.armature = np.linspace(0.01, 0.05, model.nv)
    return model


def test_unaligned_revolute_and_prismatic_joints_equal_pinocchio():
    """Unaligned revolute, prismatic and axis-aligned joints in one chain: M and C qd + g equal Pinocchio."""
    pin = pinocchio_or_skip()
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    joints = [
        pin.JointModelRevoluteUnaligned(axis),
        pin.JointModelRY(),
        pin.JointModelPrismaticUnaligned(axis[::-1] / np.linalg.norm(axis)),
        pin.JointModelPZ(),
        pin.JointModelRX(),
    ]
    model = random_tree_model(pin, joints)
    data = model.createData()
    robot = PinStandIn(model)
    M_fn, b_fn = mass_matrix_function(robot), bias_function(robot)
    rng = np.random.default_rng(2)
    for _ in range(50):
        q, qd = rng.normal(size=model.nq), rng.normal(size=model.nv)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(np.asarray(M_fn(q)), M, atol=1e-10)
        np.testing.assert_allclose(
            np.asarray(b_fn(q, qd)).ravel(), pin.nonLinearEffects(model, data, q, qd), atol=1e-10
        )


def test_joint_order_is_mapped_by_name():
    """A robot whose q lists the joints in another order than Pinocchio gets M and the bias permuted."""
    pin = pinocchio_or_skip()
    model = random_tree_model(pin, [pin.JointModelRZ(), pin.JointModelRY(), pin.JointModelRX()])
    data = model.createData()
    perm = [2, 0, 1]
    robot = PinStandIn(model, joint_names=[f"j{i}" for i in perm])
    q, qd = np.array([0.3, -0.7, 1.1]), np.array([0.5, 2.0, -1.0])
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(
        np.asarray(mass_matrix_function(robot)(q[perm])), M[np.ix_(perm, perm)], atol=1e-12
    )
    bias = pin.nonLinearEffects(model, data, q, qd)[perm]
    np.testing.assert_allclose(np.asarray(bias_function(robot)(q[perm], qd[perm])).ravel(), bias, atol=1e-12)


def test_unsupported_joint_is_a_clear_error():
    """A continuous (RUBX) or spherical joint is a ConfigError naming the joint and the supported types."""
    pin = pinocchio_or_skip()
    model = random_tree_model(pin, [pin.JointModelRZ(), pin.JointModelRUBX()])
    with pytest.raises(ConfigError, match=r"^joint 'j1': type JointModelRUBX .* supported: JointModelRX"):
        euler_step_function(PinStandIn(model), TC)
    model = random_tree_model(pin, [pin.JointModelRZ(), pin.JointModelSpherical()])
    with pytest.raises(ConfigError, match=r"^joint 'j1': type JointModelSpherical"):
        euler_step_function(PinStandIn(model), TC)


def test_robot_without_model_is_rejected():
    """Anything neither an EddmAnalytic nor carrying pin_model is a ConfigError naming robot."""
    with pytest.raises(ConfigError, match=r"^robot: "):
        euler_step_function(object(), TC)


# -- configuration ---------------------------------------------------------------------------------
BAD_COMMON = [
    ("N", 0),
    ("N", 2.5),
    ("Nu", 0),
    ("Nu", 19),
    ("psi", -1.0),
    ("psi", "ten"),
    ("lam", (1e-4, 0.0)),
    ("t_ref", 1.0),
    ("t_ref", -0.1),
    ("disturbance_model", 1),
    ("v_smoothing", 1.0),
    ("delay", 17),
    ("delay", -1),
    ("du_max", (1.0, -2.0)),
    ("warm_start", "yes"),
]
BAD_SPECIFIC = [
    (IpoptConfig, "tol", 0.0),
    (IpoptConfig, "tol", 0.1),
    (IpoptConfig, "max_iter", 0),
    (IpoptConfig, "print_level", 13),
    (IpoptConfig, "warm_start_duals", None),
    (IpoptConfig, "jit", "no"),
    (SqpConfig, "hessian", "bfgs"),
    (SqpConfig, "convexify", "clip"),
    (SqpConfig, "qpsol", "gurobi"),
    (SqpConfig, "tol", float("nan")),
    (SqpConfig, "max_iter", -3),
    (SqpConfig, "print_level", 2),
    (RtiConfig, "qpsol", "cplex"),
    (RtiConfig, "qp_tol", 1.0),
    (RtiConfig, "print_level", -1),
    (DoMpcConfig, "tol", -1e-8),
    (DoMpcConfig, "max_iter", 1.5),
    (DoMpcConfig, "print_level", 99),
]


@pytest.mark.parametrize("config_cls", CONFIGS)
@pytest.mark.parametrize(("field", "value"), BAD_COMMON)
def test_bad_common_option_names_the_field(config_cls, field, value):
    """Every shared option out of range is a one-line ConfigError that starts with the field's name."""
    with pytest.raises(ConfigError, match=rf"^{field}: ") as err:
        config_cls(**{field: value})
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("config_cls", "field", "value"), BAD_SPECIFIC)
def test_bad_solver_option_names_the_field(config_cls, field, value):
    """Every solver option out of range is a one-line ConfigError that starts with the field's name."""
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        config_cls(**{field: value})


@pytest.mark.parametrize("config_cls", CONFIGS)
def test_unknown_key_lists_the_valid_ones(config_cls):
    """from_dict with an unknown key names it and lists the valid options."""
    with pytest.raises(ConfigError, match=r"^nrlin: unknown option .* valid: .*Nu"):
        config_cls.from_dict({"nrlin": 2})


@pytest.mark.parametrize("config_cls", CONFIGS)
def test_defaults_are_the_papers(config_cls):
    """The defaults are MpcConfig's: N = 18, Nu = 2, Psi = 10 I, Lambda = diag(1e-4, 1e-3), no delay."""
    cfg = config_cls()
    assert (cfg.N, cfg.Nu, cfg.psi, cfg.lam, cfg.t_ref, cfg.delay, cfg.du_max) == (
        18,
        2,
        (10.0, 10.0),
        (1e-4, 1e-3),
        None,
        0,
        None,
    )
    assert isinstance(cfg, PeerConfig)


def test_weights_of_the_wrong_length_for_the_robot():
    """psi with 3 values on the 2-joint EDDM is a ConfigError naming psi when the controller is built."""
    with pytest.raises(ConfigError, match=r"^psi: needs 1 or n = 2 values"):
        CasadiSqp(SqpConfig(psi=(1.0, 2.0, 3.0)), TC)


@pytest.mark.parametrize("config_cls", (IpoptConfig, SqpConfig, RtiConfig))
def test_jit_without_a_compiler_is_a_clear_error(config_cls, monkeypatch):
    """jit=True with neither gcc nor cc on PATH is a ConfigError saying what is needed."""
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    with pytest.raises(ConfigError, match=r"^jit: needs a C compiler \(cc/gcc\) on PATH"):
        config_cls(jit=True)
    config_cls(jit=False)  # without jit no compiler is needed


@pytest.mark.skipif(
    shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler on PATH"
)
def test_jit_gives_the_same_answer():
    """casadi-sqp compiled with jit gives the torque of the uncompiled one (to round-off)."""
    ref = constant_ref((0.3, 0.2))
    answers = []
    for jit in (False, True):
        c = CasadiSqp(SqpConfig(jit=jit), TC)
        c.reset(np.zeros(4))
        answers.append(c.step(np.zeros(4), ref).u)
    np.testing.assert_allclose(answers[1], answers[0], atol=1e-9)


# -- registry --------------------------------------------------------------------------------------
def test_entries_name_the_four_peers():
    """entries() gives casadi-ipopt, casadi-sqp, casadi-rti and do-mpc with their config classes."""
    got = {e.name: e for e in entries() if e.name in PEERS}  # the Crocoddyl peers: tests/test_croc_peers.py
    assert set(got) == {"casadi-ipopt", "casadi-sqp", "casadi-rti", "do-mpc"} == set(PEERS)
    for e in got.values():
        assert e.factory.config_cls is e.config_cls
        assert "delay_aware" in e.extra_options and "peer" in e.capabilities


def test_registry_builds_a_peer():
    """make_controller('casadi-sqp', ...) builds the peer with the resolved options."""
    registry = pytest.importorskip("controllers.registry")
    c = registry.make_controller("casadi-sqp", TC, {"N": 12, "hessian": "exact"}, EddmAnalytic())
    assert isinstance(c, CasadiSqp) and c.horizon == 12 and c.config.hessian == "exact"


@pytest.mark.parametrize(
    ("ref", "delay", "extra"),
    [("cubic", 0, {}), ("step", 1, {}), ("step", 1, {"delay_aware": False}), ("cubic", 0, {"N": 7})],
)
@pytest.mark.parametrize("Tc", [0.01, 0.005, 0.0025, 0.004])
def test_defaults_are_those_of_our_mpc(ref, delay, extra, Tc):
    """The peers resolve N, t_ref and delay exactly as MPC-NO does for the same scenario."""
    registry = pytest.importorskip("controllers.registry")
    ctx = registry.Context(Tc, ref, delay, EddmAnalytic())
    ours = registry.resolve_options("mpc-no", ctx, dict(extra))
    peer = defaults(ctx, dict(extra))
    assert peer == {k: v for k, v in ours.items() if k in PeerConfig.field_names()}
    assert peer["delay"] == (0 if extra.get("delay_aware") is False else delay)


def test_missing_casadi_gives_the_install_hint(monkeypatch):
    """Without CasADi the entries still exist; building one is a ConfigError with the install hint."""
    monkeypatch.setitem(sys.modules, "casadi", None)
    for e in (e for e in entries() if e.name in PEERS):
        with pytest.raises(ConfigError, match=r'pip install -e "\.\[peers\]"'):
            e.factory(e.config_cls(), TC, EddmAnalytic())
    assert 'pip install -e ".[peers]"' == INSTALL_HINT


def test_missing_do_mpc_gives_the_install_hint(monkeypatch):
    """Without do-mpc the do-mpc entry's factory is a ConfigError with the install hint."""
    monkeypatch.setitem(sys.modules, "do_mpc", None)
    with pytest.raises(ConfigError, match=r'^do_mpc: .*pip install -e "\.\[peers\]"'):
        DoMpc(DoMpcConfig(), TC)


# -- the controller verbs --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sqp():
    return CasadiSqp(SqpConfig(), TC)


def test_step_returns_limited_torque_and_diagnostics(sqp):
    """A step returns a torque within the limits, status, iterations, predictions (N, 2) and the cost."""
    sqp.reset(np.zeros(4))
    res = sqp.step(np.zeros(4), constant_ref((1.0, 1.0)))
    d = res.diagnostics
    assert res.u.shape == (2,) and np.all(np.abs(res.u) <= np.array(NOMINAL.u_max))
    assert d.status == "ok" and d.iterations >= 1 and d.fallback is None
    assert d.predicted.shape == (N, 2) and np.isfinite(d.cost)
    assert "u_max[1]" in d.active  # 15 N m on joint 2 is hit for a 1 rad step


def test_bad_inputs_are_errors(sqp):
    """A state of the wrong shape or a reference window shorter than N + 1 rows is an EddmError."""
    sqp.reset(np.zeros(4))
    with pytest.raises(EddmError, match=r"^x: "):
        sqp.step(np.zeros(3), constant_ref((0.0, 0.0)))
    with pytest.raises(EddmError, match=r"^ref: "):
        sqp.step(np.zeros(4), constant_ref((0.0, 0.0), horizon=N - 1))
    with pytest.raises(EddmError, match=r"^x0: "):
        sqp.reset(np.full(4, np.nan))


@pytest.mark.parametrize(
    ("answer", "reason"),
    [
        (RuntimeError("solver exploded"), "failed (RuntimeError: solver exploded)"),
        (Solved(np.full(4, np.nan), "ok", 3), "non-finite torque"),
        (Solved(np.array([250.0, 0.0, 0.0, 0.0]), "ok", 3), "infeasible answer"),
        (Solved(np.zeros(4), "Infeasible_Problem_Detected", 7, "return status ..."), "failed (return status"),
    ],
)
def test_solver_failure_holds_the_last_torque(answer, reason, monkeypatch):
    """A solver that raises, returns NaN, violates a limit or fails holds u(k-1), with the reason."""
    c = CasadiSqp(SqpConfig(), TC)
    c.reset(np.zeros(4), np.array([5.0, -1.0]))

    def solve(P, z0):
        if isinstance(answer, Exception):
            raise answer
        return answer

    monkeypatch.setattr(c, "_solve", solve)
    res = c.step(np.zeros(4), constant_ref((0.2, 0.1)))
    np.testing.assert_array_equal(res.u, [5.0, -1.0])
    assert res.diagnostics.status == "hold"
    assert (
        res.diagnostics.fallback.startswith("hold u(k-1): casadi-sqp") and reason in res.diagnostics.fallback
    )
    assert c.last_plan is None


# -- lockstep with our MPC-NO ----------------------------------------------------------------------
def record_run(options: dict, samples: int = 150, step: bool = False):
    """(our MPC-NO, states, reference windows) of a closed-loop run on the Euler plant."""
    ours = our_mpc_no({"N": N, "tol": 1e-10, "max_iter": 200, **options})
    t = np.arange(samples + N + 1) * TC
    q = cubic(t) if not step else np.where((t >= 0.15)[:, None], [1.13, 1.10], [0.0, 0.0])
    refs = windows(q, N, samples)
    xs = record(ours, euler_plant, np.zeros(4), refs)
    return ours, xs, refs


@pytest.fixture(scope="module")
def paper_run():
    return record_run({})


CONVERGED = {
    "casadi-ipopt": lambda o: CasadiIpopt(IpoptConfig(tol=1e-10, **o), TC),
    "casadi-sqp exact": lambda o: CasadiSqp(SqpConfig(hessian="exact", tol=1e-10, **o), TC),
    "casadi-sqp gauss-newton": lambda o: CasadiSqp(SqpConfig(hessian="gauss-newton", tol=1e-10, **o), TC),
}
if HAVE_DO_MPC:
    CONVERGED["do-mpc"] = lambda o: DoMpc(DoMpcConfig(tol=1e-10, **o), TC)


def test_converged_peers_agree_with_mpc_no(paper_run):
    """On the paper's setting (N = 18, Nu = 2, cubic, Tc = 5 ms) every converged peer gives our u and cost."""
    ours, xs, refs = paper_run
    peers = {name: build({"N": N}) for name, build in CONVERGED.items()}
    report = lockstep(ours, peers, xs, refs)
    assert report.ref_statuses == {"ok": len(refs)}
    for p in report.peers.values():
        assert p.fallbacks == 0, p.name
        assert p.max_du < 1e-4, (p.name, p.max_du)
        assert p.max_cost_rel < 1e-6, (p.name, p.max_cost_rel)


@pytest.mark.parametrize(
    "options",
    [
        {"delay": 1},
        {"delay": 2, "t_ref": 0.95, "du_max": (3.0, 0.5), "Nu": 3},
        {"disturbance_model": False, "Nu": 1},
    ],
    ids=["delay1", "delay2-tref-dumax-Nu3", "no-disturbance-Nu1"],
)
def test_peers_agree_with_mpc_no_on_variants(options):
    """With a delay, the internal reference, rate limits, other horizons the peers still give our answer."""
    ours, xs, refs = record_run(options, samples=100)
    peers = {
        "casadi-ipopt": CONVERGED["casadi-ipopt"](options),
        "casadi-sqp gauss-newton": CONVERGED["casadi-sqp gauss-newton"](options),
    }
    report = lockstep(ours, peers, xs, refs)
    for p in report.peers.values():
        assert p.fallbacks == 0, p.name
        assert p.max_du < 1e-4, (p.name, p.max_du)
        assert p.max_cost_rel < 1e-6, (p.name, p.max_cost_rel)


@needs_do_mpc
def test_do_mpc_agrees_with_a_delay_and_rate_limits():
    """do-mpc's masked formulation of the control horizon and the delay gives our answer too."""
    options = {"delay": 2, "du_max": (3.0, 0.5), "Nu": 3}
    ours, xs, refs = record_run(options, samples=60)
    report = lockstep(ours, {"do-mpc": CONVERGED["do-mpc"](options)}, xs, refs)
    p = report.peers["do-mpc"]
    assert p.fallbacks == 0 and p.max_du < 1e-4 and p.max_cost_rel < 1e-6, (p.max_du, p.max_cost_rel)


@pytest.mark.parametrize("qpsol", ["qpoases", "osqp"])
def test_rti_tracks_the_optimum(paper_run, qpsol):
    """One Gauss-Newton QP per sample stays within 0.05 N m of the converged answer on the cubic run."""
    ours, xs, refs = paper_run
    report = lockstep(ours, {"rti": CasadiRti(RtiConfig(qpsol=qpsol), TC)}, xs, refs)
    p = report.peers["rti"]
    assert p.fallbacks == 0 and p.max_du < 0.05 and p.max_cost_rel < 1e-4, (p.max_du, p.max_cost_rel)


def test_rti_on_a_step_does_not_fall_back():
    """On a 1.1 rad step (torque limits active at once) the RTI's default QP gives feasible answers."""
    ours, xs, refs = record_run({"t_ref": 0.95}, samples=60, step=True)
    report = lockstep(ours, {"rti": CasadiRti(RtiConfig(t_ref=0.95), TC)}, xs, refs)
    assert report.peers["rti"].fallbacks == 0


def test_without_history_sync_differences_accumulate_but_stay_small(paper_run):
    """Each peer on its own torques (sync_history=False) drifts through v(k) and u(k-1), still < 1e-4 N m."""
    ours, xs, refs = paper_run
    peer = CONVERGED["casadi-sqp gauss-newton"]({"N": N})
    report = lockstep(ours, {"sqp": peer}, xs, refs, sync_history=False)
    assert report.peers["sqp"].max_du < 1e-4


def test_panda_lockstep():
    """On the Menagerie Panda (7 joints, Pinocchio model) casadi-sqp gives MPC-NO's torques."""
    pytest.importorskip("pinocchio", reason="Pinocchio ('pin') is not installed")
    if not PANDA.is_file():
        pytest.skip(f"{PANDA} is not available: {MENAGERIE_HINT}")
    try:
        from controllers.registry import make_controller
        from models.pinocchio_model import PinocchioModel
    except ImportError as exc:
        pytest.skip(f"no PinocchioModel or registry yet ({exc})")
    names = [f"joint{i}" for i in range(1, 8)]
    robot = PinocchioModel(PANDA, names, u_max=[87.0] * 4 + [12.0] * 3)
    opts = {"N": 10, "Nu": 2, "psi": (10.0,) * 7, "lam": (1e-4,) * 7}
    ours = make_controller("mpc-no", TC, {**opts, "tol": 1e-10}, robot)
    peer = CasadiSqp(SqpConfig(**opts, tol=1e-10), TC, robot)
    q0 = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0])
    x0 = np.concatenate([q0, np.zeros(7)])
    q = np.tile(q0 + 0.2, (20 + 11, 1))
    refs = windows(q, 10, 20)
    from models.fast import model as km

    P = robot.kernel_constants()

    def plant(x, u):  # the controllers' own Euler model (3) as the plant
        out = np.empty(14)
        km.f_into(P, 7, TC, np.asarray(x, dtype=float), np.asarray(u, dtype=float), out)
        return out

    xs = record(ours, plant, x0, refs)
    report = lockstep(ours, {"sqp": peer}, xs, refs)
    p = report.peers["sqp"]
    assert p.fallbacks == 0 and p.max_du < 1e-4 and p.max_cost_rel < 1e-6, (p.max_du, p.max_cost_rel)
