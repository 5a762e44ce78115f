"""Same-task peers on Crocoddyl and mim-solvers: FDDP, BoxFDDP, SQP and CSQP tracking the MPCs' reference.

Registered as ``crocoddyl-fddp``, ``crocoddyl-boxfddp``, ``mim-sqp`` and ``mim-csqp``; optional
(``pip install -e ".[croc]"``). This module is the one import point of ``crocoddyl`` and
``mim_solvers`` (:func:`import_crocoddyl`, :func:`import_mim_solvers`; ``mim_solvers`` only
imports after ``crocoddyl``).

The task is our MPCs' (``controllers/mpc``): from the measured x(k), follow the reference
yref(k+1..k+N) (with the internal reference (39) for steps) over the same horizon N at the same
Tc, with the same weights Psi and Lambda and the torque limits, on the controllers' Pinocchio
model of the arm. The problem is Crocoddyl's optimal control problem, not (7): N controls
u(k+p) (p = 0..N-1), each free, and the state x(k+p) by Crocoddyl's symplectic Euler step.
With ``dt = Tc`` and a least-squares cost ``sum_p dt l_p + l_N``:

- ``l_p`` for p >= 1 and ``l_N``: ``||yref(k+p) - q(k+p)||^2_Psi`` (weights ``2 Psi / dt`` on the
  running nodes and ``2 Psi`` on the terminal one under Crocoddyl's ``0.5 w r^2`` activation, so
  that the cost equals the tracking part of (7));
- ``l_0``: ``||u(k) - u(k-1)||^2_Lambda``, the first move of (7) exactly;
- ``l_p``, p >= 1: ``(hold_weight / N) ||u(k+p) - u(k-1)||^2_Lambda``, a control
  regularisation around u(k-1) in place of the later moves of (7) (the increments
  u(k+p) - u(k+p-1) would need the torque in the state): a torque change held over the whole
  horizon costs ``hold_weight ||du||^2_Lambda``. In (7) it costs one increment, but there move
  blocking holds the torque after Nu moves, a far stronger restraint that Crocoddyl's N free
  controls lack: with hold_weight 1 (one increment, as in (7)) the Panda at Tc = 1 ms, N = 90
  goes unstable, at 4.5 it tracks within 106 mrad and the EDDM (Tc = 5 ms, N = 18) at 1.8
  within 47 mrad; the default 20 tracks within a few mrad on both (measured, docs/peers.md).
- torque limits ``|u| <= u_max``: none for FDDP and SQP (their torque is clipped), control
  bounds for BoxFDDP, inequality constraints for CSQP.

What the controllers' model has and Crocoddyl's forward dynamics (Pinocchio's ``aba``) have not
is brought in as torques held over the horizon: viscous friction ``fv qd(k)`` (at the measured
velocity) and, with ``disturbance_model``, a constant torque disturbance ``w(k) = M(q(k-1))
(qd(k) - qd_pred(k)) / dt`` (the velocity part of v(k) of (9), as a torque; filtered by
``v_smoothing``). Crocoddyl's control is then ``u_c = u - fv qd(k) + w(k)`` and the applied
torque ``u = u_c + ff`` with ``ff = fv qd(k) - w(k)``; the bounds and the references of the
control residuals move with ``ff``. A delay of d samples is handled by predicting x(k+d) with the
committed torques, then solving the N - d nodes from there.

At construction the Crocoddyl model's forward dynamics are compared with the controllers'
model (Pinocchio's ``aba``) at a few states: a mismatch (e.g. ``pin`` 4.1.0 under Crocoddyl
3.2.1, whose dynamics then lack gravity) is a one-line ConfigError naming the installed versions
and the working pin.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult
from controllers.peers.problem import PeerConfig, check_float, check_int, per_joint, reset_inputs
from models.errors import ConfigError, EddmError

INSTALL_HINT = 'pip install -e ".[croc]"'
"""How to install Crocoddyl, mim-solvers and the Pinocchio they need."""
WORKING_PIN = "pin==4.0.0 libpinocchio==4.0.0"
"""The Pinocchio under which Crocoddyl 3.2.1's dynamics equal Pinocchio's aba (pyproject's croc extra)."""
DYNAMICS_TOL = 1e-8
"""Largest accepted |qdd_crocoddyl - qdd_aba| at the probe states, relative to 1 + |qdd| [-]:
both are the same aba, so a working install agrees to rounding (measured: exactly 0)."""
PROBE_SEED = 20260101
"""Seed of the states at which the dynamics are probed."""
PROBE_STATES = 4
SAME_TASK = "same_task"
"""Capability of these peers: our MPCs' task, another problem (no agreement with MPC-NO expected)."""

_now = time.perf_counter_ns


def import_crocoddyl() -> Any:
    """The ``crocoddyl`` module, or a ConfigError with the install hint."""
    try:
        import crocoddyl
    except ImportError as exc:
        raise ConfigError(
            f"crocoddyl: the Crocoddyl peers need Crocoddyl ({exc}); install it with {INSTALL_HINT}"
        ) from None
    return crocoddyl


def import_mim_solvers() -> Any:
    """The ``mim_solvers`` module; Crocoddyl is imported first (mim_solvers needs its libraries loaded)."""
    import_crocoddyl()
    try:
        import mim_solvers
    except ImportError as exc:
        raise ConfigError(
            f"mim_solvers: the mim-solvers peers need mim-solvers ({exc}); install it with {INSTALL_HINT}"
        ) from None
    return mim_solvers


def versions() -> str:
    """'crocoddyl X, mim-solvers Y, pin Z' of what is installed (for messages and reports)."""
    from importlib import metadata

    out = []
    for dist in ("crocoddyl", "mim-solvers", "pin", "libpinocchio"):
        try:
            out.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist} not installed")
    return ", ".join(out)


# -- the model ---------------------------------------------------------------------------------------
def _eddm_pinocchio(robot: Any) -> Any:
    """The EDDM as a PinocchioModel of models/eddm.xml (its inertials equal (33)-(36) for the nominal set)."""
    from models.eddm.params import NOMINAL
    from models.pinocchio_model import PinocchioModel

    if getattr(robot, "params", NOMINAL) != NOMINAL:
        raise ConfigError(
            "robot: the Crocoddyl peers model the EDDM by models/eddm.xml, the nominal parameter set; "
            "this EDDM model has other parameters"
        )
    path = Path(__file__).resolve().parents[2] / "models" / "eddm.xml"
    return PinocchioModel(path, robot.joint_names, robot.u_max, name="eddm")


def croc_pinocchio_model(robot: Any) -> tuple[Any, np.ndarray]:
    """(a copy of the pinocchio.Model for Crocoddyl, Pinocchio's velocity index of each of our joints (n,)).

    A :class:`models.pinocchio_model.PinocchioModel` (any MJCF arm) gives its own model; the EDDM
    (:class:`models.eddm.analytic.EddmAnalytic`) the model of ``models/eddm.xml``, which the
    dynamics check then holds to the analytic model (a non-nominal parameter set is refused there).
    """
    import pinocchio

    from controllers.peers.casadi_model import _is_eddm, joint_index, pin_model_of

    source = _eddm_pinocchio(robot) if _is_eddm(robot) else robot
    model = pin_model_of(source)
    return pinocchio.Model(model), joint_index(source, model)


def check_dynamics(dam: Any, robot: Any, perm: np.ndarray, fv: np.ndarray) -> float:
    """Compare Crocoddyl's forward dynamics with the controllers' model at PROBE_STATES states.

    ``dam`` is a DifferentialActionModelFreeFwdDynamics without costs; at each random state and
    torque its ``xout`` must equal ``robot.forward_dynamics(q, qd, u + fv qd)`` (the model's
    ``aba`` at torque u: its own viscous term cancelled). Returns the largest relative
    difference; a ConfigError (one line, the versions and the working pin) beyond DYNAMICS_TOL.
    """
    n = len(perm)
    data = dam.createData()
    rng = np.random.default_rng(PROBE_SEED)
    u_max = np.asarray(robot.u_max, dtype=float)
    worst = 0.0
    for _ in range(PROBE_STATES):
        q = rng.uniform(-1.0, 1.0, n)
        qd = rng.uniform(-1.0, 1.0, n)
        u = rng.uniform(-0.5, 0.5, n) * u_max
        xp = np.empty(2 * n)
        xp[perm], xp[n + perm] = q, qd
        up = np.empty(n)
        up[perm] = u
        dam.calc(data, xp, up)
        a_croc = np.array(data.xout)[perm]
        a_ref = np.asarray(robot.forward_dynamics(q, qd, u + fv * qd), dtype=float)
        err = float(np.max(np.abs(a_croc - a_ref)) / (1.0 + np.max(np.abs(a_ref))))
        worst = max(worst, err if math.isfinite(err) else math.inf)
    if not worst <= DYNAMICS_TOL:
        name = getattr(robot, "name", "the arm")
        raise ConfigError(
            f"crocoddyl: its forward dynamics differ from Pinocchio's aba on {name} "
            f"by {worst:.3g} (relative; {versions()}); install the working pin: pip install {WORKING_PIN}"
        )
    return worst


def install_problem() -> str | None:
    """None when the peers can be built here, else why not (not installed, or wrong dynamics: one line).

    Imports both packages and checks Crocoddyl's forward dynamics on the EDDM's Pinocchio model
    (with gravity, which the known bad pin drops); a few milliseconds.
    """
    try:
        croc = import_crocoddyl()
        import_mim_solvers()
        from models.eddm.analytic import EddmAnalytic

        robot = EddmAnalytic()
        model, perm = croc_pinocchio_model(robot)
        state = croc.StateMultibody(model)
        actuation = croc.ActuationModelFull(state)
        dam = croc.DifferentialActionModelFreeFwdDynamics(state, actuation, croc.CostModelSum(state, 2))
        check_dynamics(dam, robot, np.asarray(perm, dtype=np.intp), robot.fv)
    except ConfigError as exc:
        return str(exc)
    return None


# -- configs -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CrocConfig(PeerConfig):
    """A Crocoddyl/mim-solvers peer: our MPCs' task (N, Psi, Lambda, t_ref, delay, v(k)) in Crocoddyl.

    ``Nu`` is accepted for the harness's common options and not used: Crocoddyl optimises every
    control of the horizon (no move blocking). ``du_max`` (rate limits) cannot be posed (it needs
    the torque in the state) and must stay None.
    """

    max_iter: int = 1
    """Solver iterations per sample: 1 = one iteration (RTI-like, warm-started with the shifted
    previous solution); more = up to max_iter iterations, stopping at ``tol`` (to convergence)."""
    tol: float = 1e-9
    """Stopping threshold (FDDP's ``th_stop``, mim-solvers' ``termination_tolerance``), in (0, 1]."""
    hold_weight: float = 20.0
    """Weight of the control regularisation ``||u(k+p) - u(k-1)||^2_Lambda`` summed over the nodes
    p >= 1 (each node has hold_weight / N), relative to Lambda, >= 0 (see the module docstring)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.du_max is not None:
            raise ConfigError(
                "du_max: rate limits need the torque in the state, which Crocoddyl's peers do not "
                "model; leave du_max unset (None)"
            )
        object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, 1, 1000))
        object.__setattr__(self, "tol", check_float("tol", self.tol, 0.0, 1.0, True, False))
        object.__setattr__(
            self, "hold_weight", check_float("hold_weight", self.hold_weight, 0.0, 1e6, False, False)
        )


@dataclass(frozen=True)
class CsqpConfig(CrocConfig):
    """mim-csqp: the torque box as inequality constraints, solved by mim-solvers' CSQP (ADMM QPs)."""

    tol: float = 1e-6
    """CSQP's ``termination_tolerance`` on its KKT residual, in (0, 1]."""
    max_qp_iters: int = 1000
    """Maximum ADMM iterations of each QP, >= 1."""
    qp_tol: float = 1e-4
    """ADMM absolute and relative tolerances (``eps_abs``, ``eps_rel``), in (0, 1]."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max_qp_iters", check_int("max_qp_iters", self.max_qp_iters, 1))
        object.__setattr__(self, "qp_tol", check_float("qp_tol", self.qp_tol, 0.0, 1.0, True, False))


@dataclass(frozen=True)
class MimSqpConfig(CrocConfig):
    """mim-sqp: mim-solvers' SQP without constraints (the torque clipped), stopping on its KKT residual."""

    tol: float = 1e-6
    """SQP's ``termination_tolerance`` on its KKT residual, in (0, 1]."""


# -- the controllers -----------------------------------------------------------------------------------
class CrocPeer:
    """The common loop: the problem built once, references and bounds refreshed per sample, one solve.

    Subclasses choose the solver (:meth:`_make_solver`) and how the torque box is posed
    (``box``: None, 'bounds' or 'constraints').

    Parameters
    ----------
    config : a :class:`CrocConfig` (or the subclass' config).
    Tc : sampling period, also Crocoddyl's step dt [s].
    robot : the controllers' model: a :class:`models.pinocchio_model.PinocchioModel` (any MJCF arm)
        or the EDDM's :class:`models.eddm.analytic.EddmAnalytic` (nominal parameters).
    """

    name: ClassVar[str] = "croc"
    config_cls: ClassVar[type] = CrocConfig
    box: ClassVar[str | None] = None

    def __init__(self, config: CrocConfig | None = None, Tc: float = 0.005, robot: Any = None) -> None:
        croc = import_crocoddyl()
        if config is None:
            config = self.config_cls()
        if not isinstance(config, self.config_cls):
            raise ConfigError(f"config: must be a {self.config_cls.__name__}, got {type(config).__name__}")
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        if robot is None:
            from models.eddm.analytic import EddmAnalytic

            robot = EddmAnalytic()
        self.config, self.robot, self.Tc = config, robot, float(Tc)
        self.horizon = config.N
        model, perm = croc_pinocchio_model(robot)
        n = int(model.nv)
        self._n, self._N, self._d = n, config.N, config.delay
        self._perm = np.asarray(perm, dtype=np.intp)
        self._identity = bool(np.array_equal(self._perm, np.arange(n)))
        # Everything below is in Pinocchio's joint order.
        fv = np.asarray(getattr(robot, "fv", np.zeros(n)), dtype=float)
        u_max = np.asarray(robot.u_max, dtype=float).reshape(-1)
        if u_max.shape != (n,) or not np.all(u_max > 0.0):
            raise ConfigError(
                f"u_max: the robot's torque limits must be {n} numbers > 0 [N m], got {u_max!r}"
            )
        psi = per_joint(config.psi, n, "psi")
        lam = per_joint(config.lam, n, "lam")
        self._fv_ours, self._u_max_ours = fv, u_max
        self._fv, self._u_max = self._pin(fv), self._pin(u_max)
        psi_p, lam_p = self._pin(psi), self._pin(lam)
        lam_h = config.hold_weight / config.N

        self._croc = croc
        state = croc.StateMultibody(model)
        actuation = croc.ActuationModelFull(state)
        bare = croc.DifferentialActionModelFreeFwdDynamics(state, actuation, croc.CostModelSum(state, n))
        self.dynamics_error = check_dynamics(bare, robot, self._perm, fv)
        """Largest relative difference of Crocoddyl's forward dynamics from the model's at the probes."""
        self._sim = croc.IntegratedActionModelEuler(bare, self.Tc)
        self._sim_data = self._sim.createData()

        dt = self.Tc
        n_nodes = config.N - config.delay  # nodes p = 0..n_nodes-1 start at x(k+d)
        self._n_nodes = n_nodes
        w_track = np.concatenate([2.0 * psi_p, np.zeros(n)])
        # One control residual shared by every node (one reference update per sample).
        self._u_res = croc.ResidualModelControl(state, np.zeros(n))
        self._box_res = croc.ResidualModelControl(state, np.zeros(n)) if self.box == "constraints" else None
        self._track: list[Any] = []
        running = []
        for p in range(n_nodes):
            costs = croc.CostModelSum(state, n)
            if p >= 1:
                res = croc.ResidualModelState(state, np.zeros(2 * n), n)
                act = croc.ActivationModelWeightedQuad(w_track / dt)
                costs.addCost("track", croc.CostModelResidual(state, act, res), 1.0)
                self._track.append(res)
            w_u = 2.0 * lam_p / dt * (1.0 if p == 0 else lam_h)
            costs.addCost(
                "du", croc.CostModelResidual(state, croc.ActivationModelWeightedQuad(w_u), self._u_res), 1.0
            )
            if self._box_res is not None:
                cons = croc.ConstraintModelManager(state, n)
                cons.addConstraint(
                    "torque", croc.ConstraintModelResidual(state, self._box_res, -self._u_max, self._u_max)
                )
                dam = croc.DifferentialActionModelFreeFwdDynamics(state, actuation, costs, cons)
            else:
                dam = croc.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
            running.append(croc.IntegratedActionModelEuler(dam, dt))
        term_costs = croc.CostModelSum(state, n)
        res = croc.ResidualModelState(state, np.zeros(2 * n), n)
        term_costs.addCost(
            "track", croc.CostModelResidual(state, croc.ActivationModelWeightedQuad(w_track), res), 1.0
        )
        self._track.append(res)
        terminal = croc.IntegratedActionModelEuler(
            croc.DifferentialActionModelFreeFwdDynamics(state, actuation, term_costs), 0.0
        )
        self._running = running
        self.problem = croc.ShootingProblem(np.zeros(2 * n), running, terminal)
        # One thread, as our MPCs: with Crocoddyl's default (all cores) a loaded 2-core machine takes
        # 16 ms instead of 3 ms per FDDP iteration on the Panda (OpenMP threads waiting on each other).
        self.problem.nthreads = 1
        self.solver = self._make_solver(self.problem)
        self._tpow = None if config.t_ref is None else config.t_ref ** np.arange(1.0, config.N + 1.0)
        self._x_ref = np.zeros(2 * n)
        self.reset(np.zeros(2 * n))
        # Warm-up: one solve at rest, so that lazy allocations happen here and not in the first step.
        self.step(np.zeros(2 * n), Reference(*(np.zeros((config.N + 1, n)),) * 3))
        self.reset(np.zeros(2 * n))

    # -- to choose -------------------------------------------------------------------------------
    def _make_solver(self, problem: Any) -> Any:
        raise NotImplementedError

    def _solve(self, xs: list[np.ndarray], us: list[np.ndarray]) -> tuple[bool, str | None]:
        """Run the solver from (xs, us); (converged, failure reason or None)."""
        cfg = self.config
        converged = bool(self.solver.solve(xs, us, cfg.max_iter, False))
        return converged, None

    def _iterations(self, converged: bool) -> int:
        """Steps the solver took: mim-solvers test convergence before a step, so ``iter`` counts them."""
        return int(self.solver.iter)

    # -- helpers ---------------------------------------------------------------------------------
    def _pin(self, v: np.ndarray) -> np.ndarray:
        """A per-joint vector in Pinocchio's order."""
        if self._identity:
            return np.array(v, dtype=float)
        out = np.empty(self._n)
        out[self._perm] = v
        return out

    def _ours(self, v: np.ndarray) -> np.ndarray:
        """A per-joint vector (or the last axis of an array) from Pinocchio's order to ours."""
        return np.array(v, dtype=float) if self._identity else np.asarray(v)[..., self._perm]

    def _predict(self, x: np.ndarray, u_c: np.ndarray) -> np.ndarray:
        """One Crocoddyl step from x (Pinocchio's order) under Crocoddyl's control u_c [N m]."""
        self._sim.calc(self._sim_data, x, u_c)
        return np.array(self._sim_data.xnext)

    # -- verbs -----------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Forget the past: the arm is at ``x0`` (2n,) and every earlier torque was ``u_prev`` (n,) [N m]."""
        n = self._n
        _, u = reset_inputs(x0, u_prev, self._u_max_ours)
        up = self._pin(u)
        self._hist = [up.copy() for _ in range(self._d + 1)]  # u(k-d-1..k-1) applied, Pinocchio's order
        self._x_prev: np.ndarray | None = None
        self._w = np.zeros(n)  # torque disturbance estimate w(k) [N m]
        self._plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (xs, us, ff) of the last solve

    def _disturbance(self, xp: np.ndarray) -> np.ndarray:
        """w(k): the torque that explains the velocity Crocoddyl's model missed over [k-1, k) [N m]."""
        cfg, n = self.config, self._n
        if self._x_prev is None or not cfg.disturbance_model:
            return np.zeros(n)
        xq = self._x_prev
        u_c = self._hist[0] - self._fv * xq[n:] + self._w  # what acted, in Crocoddyl's model
        pred = self._predict(xq, u_c)
        M = self._mass_pin(xq[:n])
        w = self._w + M @ (xp[n:] - pred[n:]) / self.Tc
        s = cfg.v_smoothing
        return s * self._w + (1.0 - s) * w if s else w

    def _mass_pin(self, q_pin: np.ndarray) -> np.ndarray:
        q = q_pin[self._perm] if not self._identity else q_pin
        M = np.asarray(self.robot.mass_matrix(q), dtype=float)
        if self._identity:
            return M
        out = np.empty_like(M)
        out[np.ix_(self._perm, self._perm)] = M
        return out

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k)`` (2n,) and the reference window (rows k..k+N) -> torque u(k) [N m]."""
        t0 = _now()
        n, N, d = self._n, self._N, self._d
        x = np.asarray(x, dtype=float)
        if x.shape != (2 * n,):
            raise EddmError(f"x: must be a state [q; qd] of shape ({2 * n},), got {x!r}")
        q_ref = np.asarray(ref.q, dtype=float)
        if len(q_ref) <= N:
            raise EddmError(
                f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q_ref)}"
            )
        xp = np.concatenate([self._pin(x[:n]), self._pin(x[n:])])
        finite_x = bool(np.all(np.isfinite(xp)))
        w = self._disturbance(xp) if finite_x else self._w
        if not np.all(np.isfinite(w)):  # a diverged estimate is dropped, not carried on
            w = np.zeros(n)
        # The committed torques move the state to x(k+d); the solve starts there.
        x0 = xp
        predicted_head = []
        for p in range(d):
            x0 = self._predict(x0, self._hist[p + 1] - self._fv * x0[n:] + w)
            predicted_head.append(x0[:n])
        ff = self._fv * x0[n:] - w  # u = u_c + ff
        up = self._hist[-1]
        u_hold = up - ff  # u(k+d-1) in Crocoddyl's control
        if self._tpow is None:
            yref = q_ref[1 : N + 1]
        else:
            r0 = q_ref[0]
            yref = r0 + self._tpow[:, None] * (x[:n] - r0)
        if not self._identity:
            yref = self._pin_rows(yref)
        # References and bounds of this sample.
        xr = self._x_ref
        for i, res in enumerate(self._track):
            xr[:n] = yref[d + i]
            res.reference = xr
        self._u_res.reference = u_hold
        if self.box == "bounds":
            lb, ub = -self._u_max - ff, self._u_max - ff
            for m in self._running:
                m.u_lb, m.u_ub = lb, ub
        elif self.box == "constraints":
            self._box_res.reference = -ff
        self.problem.x0 = x0
        # The initial guess: the shifted previous solution (the applied torques shifted), else hold u(k-1).
        xs0, us0 = self._guess(x0, u_hold, ff)
        finite = bool(np.all(np.isfinite(x0)) and np.all(np.isfinite(yref)) and np.all(np.isfinite(ff)))
        t1 = _now()
        fallback, status, iterations, converged = None, "ok", 0, False
        if not finite:
            fallback = f"hold u(k-1): {self.name} was given a non-finite state or reference"
        else:
            try:
                converged, failure = self._solve(xs0, us0)
                iterations = self._iterations(converged)
                if failure is not None:
                    fallback = f"hold u(k-1): {self.name} failed ({failure})"
            except Exception as exc:  # any solver failure falls back, never stops the loop
                fallback = f"hold u(k-1): {self.name} failed ({type(exc).__name__}: {exc})"
        t2 = _now()
        if fallback is None:
            # Copies: solver.xs / solver.us are views of the solver's memory.
            xs = np.array(self.solver.xs, dtype=float)
            us = np.array(self.solver.us, dtype=float)
            if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us))):
                fallback = f"hold u(k-1): {self.name} returned a non-finite trajectory"
        if fallback is None:
            u_raw = us[0] + ff
            u_pin = np.clip(u_raw, -self._u_max, self._u_max)
            status = "ok" if converged else "max_iter"
            cost = float(self.solver.cost)
            pred = np.concatenate([np.reshape(predicted_head, (d, n)), xs[1:, :n]]) if d else xs[1:, :n]
            predicted = self._ours(pred)
            active = self._active(u_raw)
            self._plan = (xs, us, ff)
            degraded = False
        else:
            u_pin = up.copy()
            status, cost, predicted, active = "hold", math.nan, None, ()
            self._plan = None
            degraded = True
        self._hist.append(u_pin)
        del self._hist[0]
        self._x_prev = xp if finite_x else None  # no v(k) from a non-finite measurement
        self._w = w
        diag = Diagnostics(
            status,
            iterations,
            active,
            (t1 - t0) * 1e-3,
            0.0,
            (t2 - t1) * 1e-3,
            predicted,
            fallback,
            cost,
            degraded,
        )
        return StepResult(self._ours(u_pin), diag)

    def _pin_rows(self, Y: np.ndarray) -> np.ndarray:
        out = np.empty_like(Y)
        out[:, self._perm] = Y
        return out

    def _guess(self, x0: np.ndarray, u_hold: np.ndarray, ff: np.ndarray) -> tuple[list, list]:
        """(xs, us) to start from: the previous solution shifted by one node, else x0 and u(k-1) held."""
        T = self._n_nodes
        if self.config.warm_start and self._plan is not None:
            xs_prev, us_prev, ff_prev = self._plan
            shift = ff_prev - ff  # keep the applied torques of the plan
            us = [us_prev[min(p + 1, T - 1)] + shift for p in range(T)]
            xs = [x0] + [xs_prev[min(p + 1, T)] for p in range(1, T + 1)]
            if all(np.all(np.isfinite(v)) for v in us) and all(np.all(np.isfinite(v)) for v in xs):
                return xs, us
        return [x0] * (T + 1), [u_hold] * T

    def _active(self, u_raw: np.ndarray) -> tuple[str, ...]:
        """Names of the torque limits the first torque reaches (ours order)."""
        u = self._ours(u_raw)
        tol = 1e-7 * (1.0 + self._u_max_ours)
        names = []
        for j in range(self._n):
            if u[j] >= self._u_max_ours[j] - tol[j]:
                names.append(f"u_max[{j}]")
            elif u[j] <= -self._u_max_ours[j] + tol[j]:
                names.append(f"u_min[{j}]")
        return tuple(names)


class CrocoddylFddp(CrocPeer):
    """crocoddyl-fddp: Crocoddyl's feasibility-driven DDP, no torque box (the torque is clipped)."""

    name: ClassVar[str] = "crocoddyl-fddp"

    def _make_solver(self, problem: Any) -> Any:
        solver = self._croc.SolverFDDP(problem)
        solver.th_stop = self.config.tol
        return solver

    def _iterations(self, converged: bool) -> int:
        """Steps taken: FDDP tests its stopping rule after the step of an iteration, at index ``iter``."""
        return int(self.solver.iter) + (1 if converged else 0)

    def _solve(self, xs: list[np.ndarray], us: list[np.ndarray]) -> tuple[bool, str | None]:
        s = self.solver
        converged = bool(s.solve(xs, us, self.config.max_iter, False))
        if not converged and s.preg >= s.reg_max:
            return False, f"no descent direction at the largest regularisation {s.reg_max:g}"
        return converged, None


class CrocoddylBoxFddp(CrocoddylFddp):
    """crocoddyl-boxfddp: Crocoddyl's box-FDDP, the torque limits as control bounds."""

    name: ClassVar[str] = "crocoddyl-boxfddp"
    box: ClassVar[str | None] = "bounds"

    def _make_solver(self, problem: Any) -> Any:
        solver = self._croc.SolverBoxFDDP(problem)
        solver.th_stop = self.config.tol
        return solver


class MimSqp(CrocPeer):
    """mim-sqp: mim-solvers' SQP (Gauss-Newton, filter line search), no torque box (the torque is clipped)."""

    name: ClassVar[str] = "mim-sqp"
    config_cls: ClassVar[type] = MimSqpConfig

    def _make_solver(self, problem: Any) -> Any:
        solver = import_mim_solvers().SolverSQP(problem)
        solver.termination_tolerance = self.config.tol
        return solver


class MimCsqp(CrocPeer):
    """mim-csqp: mim-solvers' constrained SQP, the torque box as inequality constraints (ADMM QPs).

    CSQP aborts the whole process (SIGABRT) when started from a non-finite guess: every guess is
    checked finite before the call (:meth:`CrocPeer._guess`, and the state and reference in
    :meth:`CrocPeer.step`), a non-finite one is replaced by the cold start or the step holds u(k-1).
    """

    name: ClassVar[str] = "mim-csqp"
    config_cls: ClassVar[type] = CsqpConfig
    box: ClassVar[str | None] = "constraints"

    def _make_solver(self, problem: Any) -> Any:
        cfg = self.config
        solver = import_mim_solvers().SolverCSQP(problem)
        solver.termination_tolerance = cfg.tol
        solver.max_qp_iters = cfg.max_qp_iters
        solver.eps_abs = cfg.qp_tol
        solver.eps_rel = cfg.qp_tol
        return solver

    def _solve(self, xs: list[np.ndarray], us: list[np.ndarray]) -> tuple[bool, str | None]:
        if not (all(np.all(np.isfinite(v)) for v in xs) and all(np.all(np.isfinite(v)) for v in us)):
            return False, "non-finite initial guess (CSQP would abort the process)"
        return bool(self.solver.solve(xs, us, self.config.max_iter, False)), None


CROC_PEERS = {
    "crocoddyl-fddp": (
        CrocoddylFddp,
        "Crocoddyl FDDP on the MPCs' task (same N, Tc, weights, reference); torque clipped",
    ),
    "crocoddyl-boxfddp": (
        CrocoddylBoxFddp,
        "Crocoddyl box-FDDP on the MPCs' task, torque limits as control bounds",
    ),
    "mim-sqp": (MimSqp, "mim-solvers SQP on the MPCs' task; torque clipped"),
    "mim-csqp": (MimCsqp, "mim-solvers CSQP on the MPCs' task, torque limits as constraints"),
}
"""Registry name -> (controller class, description) of the same-task peers."""
