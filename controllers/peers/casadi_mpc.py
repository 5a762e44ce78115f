"""Peer MPC-NO controllers: problem (7) of our MPC-NO solved by CasADi (IPOPT, SQP, RTI) and by do-mpc.

Each peer poses exactly the problem of :mod:`controllers.peers.problem` (the one our MPC-NO
solves, without output limits) and follows :class:`controllers.base.Controller`. The solver is
built once in ``__init__``; a step only fills the parameter vector and the initial guess.

- ``casadi-ipopt`` (:class:`CasadiIpopt`): ``nlpsol`` with IPOPT (exact Hessian), warm-started
  with the shifted previous primal and dual solution;
- ``casadi-sqp`` (:class:`CasadiSqp`): ``sqpmethod`` with qrqp, exact Hessian of the Lagrangian or
  the Gauss-Newton Hessian ``2 J'J`` of the least-squares cost (given as ``hess_lag``);
- ``casadi-rti`` (:class:`CasadiRti`): the real-time iteration: one Gauss-Newton QP per sample,
  linearised at the shifted previous solution (a ``casadi.conic`` QP: qpOASES, osqp, qrqp...);
- ``do-mpc`` (:class:`DoMpc`): a discrete do-mpc model of the same Euler model, solved by do-mpc's
  IPOPT; v(k), the reference, the committed torques and the control-horizon masks are
  time-varying parameters (see :class:`DoMpc`).

Solver failure, a non-finite answer or one that violates a limit (by more than
``problem.FEASIBILITY_TOL``) holds u(k-1) with ``Diagnostics.fallback`` set; a solver that stops
without converging (e.g. at max_iter) returns its last iterate with that status.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controllers.peers.casadi_model import INSTALL_HINT, import_casadi
from controllers.peers.problem import (
    BufferedFunction,
    PeerConfig,
    PeerController,
    Solved,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_jit,
    jit_options,
)
from models.errors import ConfigError

SQP_HESSIANS = ("exact", "gauss-newton")
"""Hessians of casadi-sqp: the exact Hessian of the Lagrangian, or Gauss-Newton 2 J'J."""
CONVEXIFY = ("none", "regularize", "eigen-clip", "eigen-reflect")
"""sqpmethod's convexification of an exact Hessian before the QP (qrqp needs a convex QP)."""
QP_SOLVERS = ("qrqp", "osqp", "proxqp", "qpoases")
"""casadi.conic QP solvers the RTI (and casadi-sqp) may use."""

_IPOPT_STATUS = {
    "Solve_Succeeded": "ok",
    "Solved_To_Acceptable_Level": "acceptable",
    "Search_Direction_Becomes_Too_Small": "small_step",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_CpuTime_Exceeded": "max_time",
    "Maximum_WallTime_Exceeded": "max_time",
}
"""IPOPT return statuses whose iterate is used; any other is a failure (hold u(k-1))."""
_SQP_STATUS = {
    "Solve_Succeeded": "ok",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Search_Direction_Becomes_Too_Small": "small_step",
}
"""sqpmethod return statuses whose iterate is used; any other is a failure (hold u(k-1))."""


def _check_tol(tol: Any) -> float:
    return check_float("tol", tol, 0.0, 1e-2, True, False, " [-]")


def _status(stats: dict[str, Any], table: dict[str, str]) -> tuple[str, str | None]:
    """(status, failure reason or None) from an nlpsol's stats."""
    ret = str(stats.get("return_status", "unknown"))
    if ret in table:
        return table[ret], None
    if stats.get("success", False):
        return "ok", None
    return ret, f"return status {ret}"


def _qp_options(qpsol: str, tol: float, verbose: bool) -> dict[str, Any]:
    """Options of a casadi.conic QP solver: quiet, errors reported as stats (not exceptions)."""
    if qpsol == "qrqp":
        return {"print_iter": verbose, "print_header": verbose, "print_info": verbose, "error_on_fail": False}
    if qpsol == "osqp":
        return {
            # No polish: OSQP prints "Polishing not needed" even when not verbose.
            "osqp": {"verbose": verbose, "eps_abs": tol, "eps_rel": tol, "max_iter": 100000, "polish": False},
            "warm_start_primal": True,
            "warm_start_dual": True,
            "error_on_fail": False,
        }
    if qpsol == "proxqp":
        return {"proxqp": {"eps_abs": tol, "eps_rel": 0.0, "verbose": verbose}, "error_on_fail": False}
    return {"printLevel": "high" if verbose else "none", "error_on_fail": False}


@contextlib.contextmanager
def _quiet_c_stdout(active: bool = True):
    """Silence what C code prints to file descriptor 1 (qpOASES prints its banner when built)."""
    if not active:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:  # no file descriptor 1 to silence
        yield
        return
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


# -- configs ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IpoptConfig(PeerConfig):
    """casadi-ipopt: problem (7) by CasADi's ``nlpsol`` with IPOPT (exact Hessian)."""

    tol: float = 1e-8
    """IPOPT's ``tol`` on the optimality error of the scaled problem (unit curvature, see
    ``Formulation``), in (0, 1e-2] [-]; bounds are exact (bound_relax_factor 0)."""
    max_iter: int = 100
    """IPOPT's maximum number of iterations, >= 1."""
    print_level: int = 0
    """IPOPT's print level, 0 (silent) to 12."""
    warm_start_duals: bool = True
    """With warm_start, also start from the shifted multipliers (IPOPT's warm_start_init_point)."""
    jit: bool = False
    """JIT-compile the NLP's functions with the C compiler on PATH (gcc or cc)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "tol", _check_tol(self.tol))
        object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, 1))
        object.__setattr__(self, "print_level", check_int("print_level", self.print_level, 0, 12))
        check_bool("warm_start_duals", self.warm_start_duals)
        check_jit(self.jit)


@dataclass(frozen=True)
class SqpConfig(PeerConfig):
    """casadi-sqp: problem (7) by CasADi's ``sqpmethod`` with a QP solver (qrqp)."""

    hessian: str = "gauss-newton"
    """'exact' (Hessian of the Lagrangian) or 'gauss-newton' (2 J'J of the least-squares cost (7))."""
    convexify: str = "eigen-clip"
    """With the exact Hessian: sqpmethod's convexify_strategy, one of CONVEXIFY ('none' = off)."""
    qpsol: str = "qrqp"
    """QP solver of the subproblems, one of QP_SOLVERS."""
    tol: float = 1e-8
    """sqpmethod's tol_pr and tol_du (primal and dual infeasibility of the scaled problem), in (0, 1e-2]."""
    max_iter: int = 50
    """Maximum number of SQP iterations, >= 1."""
    print_level: int = 0
    """0 = silent, 1 = print the iterations."""
    jit: bool = False
    """JIT-compile the NLP's functions with the C compiler on PATH (gcc or cc)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("hessian", self.hessian, SQP_HESSIANS)
        check_choice("convexify", self.convexify, CONVEXIFY)
        check_choice("qpsol", self.qpsol, QP_SOLVERS)
        object.__setattr__(self, "tol", _check_tol(self.tol))
        object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, 1))
        object.__setattr__(self, "print_level", check_int("print_level", self.print_level, 0, 1))
        check_jit(self.jit)


@dataclass(frozen=True)
class RtiConfig(PeerConfig):
    """casadi-rti: one Gauss-Newton QP per sample at the shifted previous solution."""

    qpsol: str = "qpoases"
    """QP solver, one of QP_SOLVERS (through casadi.conic). Not qrqp by default: on a cold start
    far from the reference (a step) qrqp 3.8.2 reports success at points violating the torque
    limits by several N m, which the feasibility check turns into holds of u(k-1)."""
    qp_tol: float = 1e-10
    """Tolerance of an iterative QP solver (osqp/proxqp eps_abs and eps_rel), in (0, 1e-2]; qrqp is exact."""
    print_level: int = 0
    """0 = silent, 1 = the QP solver prints its iterations."""
    jit: bool = False
    """JIT-compile the linearisation (the QP data) with the C compiler on PATH (gcc or cc)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("qpsol", self.qpsol, QP_SOLVERS)
        object.__setattr__(self, "qp_tol", check_float("qp_tol", self.qp_tol, 0.0, 1e-2, True, False))
        object.__setattr__(self, "print_level", check_int("print_level", self.print_level, 0, 1))
        check_jit(self.jit)


@dataclass(frozen=True)
class DoMpcConfig(PeerConfig):
    """do-mpc: problem (7) as a discrete do-mpc model and MPC, solved by IPOPT."""

    tol: float = 1e-8
    """IPOPT's ``tol`` on the optimality error of the scaled problem (as casadi-ipopt), in (0, 1e-2] [-]."""
    max_iter: int = 100
    """IPOPT's maximum number of iterations, >= 1."""
    print_level: int = 0
    """IPOPT's print level, 0 (silent) to 12."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "tol", _check_tol(self.tol))
        object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, 1))
        object.__setattr__(self, "print_level", check_int("print_level", self.print_level, 0, 12))


# -- CasADi nlpsol peers ---------------------------------------------------------------------------
class _NlpsolPeer(PeerController):
    """A peer whose solver is one CasADi ``nlpsol`` over z with parameters P."""

    _status_table: ClassVar[dict[str, str]] = _IPOPT_STATUS

    def _nlp(self) -> dict[str, Any]:
        pr = self.problem
        return {"x": pr.w, "p": pr.P, "f": pr.f_w, "g": pr.g_w}

    def _forget(self) -> None:
        self._have_duals = False

    def _warm_up(self) -> None:
        with _quiet_c_stdout(getattr(self.config, "qpsol", "") == "qpoases"):
            self._solve(np.zeros(self.problem.n_p), None)

    def _bind(self, solver: Any) -> None:
        """Evaluate ``solver`` through a buffer, with its constant bounds set once."""
        pr = self.problem
        self._solver = solver
        self._call = call = BufferedFunction(solver)
        call.arg["lbx"][:] = pr.lbx_w
        call.arg["ubx"][:] = pr.ubx_w
        call.arg["lbg"][:] = pr.lbg
        call.arg["ubg"][:] = pr.ubg

    def _solve(self, P: np.ndarray, z0: np.ndarray | None) -> Solved:
        call, n, pr = self._call, self._n, self.problem
        arg, res = call.arg, call.res
        arg["p"][:] = P
        if z0 is None:
            arg["x0"][:] = 0.0
            arg["lam_x0"][:] = 0.0
            arg["lam_g0"][:] = 0.0
        else:
            np.multiply(z0, pr.scale, out=arg["x0"])
            if self._have_duals:  # the multipliers shifted like the increments
                pr.shift_bound_duals(res["lam_x"], arg["lam_x0"])
                arg["lam_g0"][:-n] = res["lam_g"][n:]
                arg["lam_g0"][-n:] = 0.0
        call()
        stats = call.stats()
        status, failure = _status(stats, self._status_table)
        self._have_duals = True
        return Solved(res["x"] / pr.scale, status, int(stats.get("iter_count", 0)), failure)


class CasadiIpopt(_NlpsolPeer):
    """casadi-ipopt: problem (7) by IPOPT through CasADi's ``nlpsol`` (exact Hessian, MUMPS)."""

    name: ClassVar[str] = "casadi-ipopt"
    config_cls: ClassVar[type] = IpoptConfig

    def _build(self) -> None:
        ca = import_casadi()
        cfg = self.config
        opts: dict[str, Any] = {
            "print_time": False,
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.print_level": cfg.print_level,
            "ipopt.sb": "yes",
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.nlp_scaling_method": "none",
        }
        if cfg.warm_start and cfg.warm_start_duals:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_bound_frac": 1e-9,
                    "ipopt.warm_start_slack_bound_frac": 1e-9,
                    "ipopt.warm_start_slack_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9,
                }
            )
        opts.update(jit_options(cfg.jit))
        self._bind(ca.nlpsol("casadi_ipopt", "ipopt", self._nlp(), opts))


class CasadiSqp(_NlpsolPeer):
    """casadi-sqp: problem (7) by CasADi's ``sqpmethod`` (line-search SQP) with qrqp subproblems.

    ``hessian='gauss-newton'`` passes ``hess_lag = 2 lam_f J'J`` (J the Jacobian of the residual
    ``[sqrt(Psi)(Yref - Y); sqrt(Lam) z]``; the constraints are linear), the same Hessian our
    MPC-NO's SQP uses; ``'exact'`` lets CasADi build the exact Hessian of the Lagrangian,
    convexified by ``convexify`` when it is not positive definite.
    """

    name: ClassVar[str] = "casadi-sqp"
    config_cls: ClassVar[type] = SqpConfig
    _status_table: ClassVar[dict[str, str]] = _SQP_STATUS

    def _build(self) -> None:
        ca = import_casadi()
        cfg = self.config
        if not ca.has_conic(cfg.qpsol):
            raise ConfigError(f"qpsol: CasADi has no QP solver plugin {cfg.qpsol!r} here; use qrqp")
        verbose = cfg.print_level > 0
        opts: dict[str, Any] = {
            "qpsol": cfg.qpsol,
            "qpsol_options": _qp_options(cfg.qpsol, 1e-12, verbose=False),
            "tol_pr": cfg.tol,
            "tol_du": cfg.tol,
            "max_iter": cfg.max_iter,
            "print_header": verbose,
            "print_iteration": verbose,
            "print_status": verbose,
            "print_time": False,
        }
        if cfg.hessian == "gauss-newton":
            opts["hess_lag"] = self.problem.gauss_newton_hessian()
        elif cfg.convexify != "none":
            opts["convexify_strategy"] = cfg.convexify
        opts.update(jit_options(cfg.jit))
        with _quiet_c_stdout(cfg.qpsol == "qpoases"):
            self._bind(ca.nlpsol("casadi_sqp", "sqpmethod", self._nlp(), opts))


class CasadiRti(PeerController):
    """casadi-rti: the real-time iteration, one Gauss-Newton SQP step per sample.

    At sample k the prediction is linearised at the shifted previous solution z_bar (0 at the
    first sample, after a reset or a fallback): ``r(z) ~ r_bar + J (z - z_bar)`` with
    ``r = [sqrt(Psi)(Yref - Y); sqrt(Lam) z]``, and the QP
    ``min ||r_bar + J (z - z_bar)||^2`` under the torque and rate limits gives z. One CasADi
    function does linearisation and QP. Not a converged solution of (7): the iterate tracks the
    optimum over the samples. ``iterations`` = 1 (one QP); status 'ok' when the QP succeeded.
    """

    name: ClassVar[str] = "casadi-rti"
    config_cls: ClassVar[type] = RtiConfig

    def _build(self) -> None:
        ca = import_casadi()
        cfg, pr = self.config, self.problem
        if not ca.has_conic(cfg.qpsol):
            raise ConfigError(f"qpsol: CasADi has no QP solver plugin {cfg.qpsol!r} here; use qrqp")
        J = ca.jacobian(pr.residual_w, pr.w)
        lin = ca.Function("rti_lin", [pr.w, pr.P], [pr.residual_w, J], jit_options(cfg.jit))
        nz = pr.n_z
        A = pr.A_w  # u(k+j|k) = u(k-1) + A w
        Hsp = ca.Sparsity.dense(nz, nz)
        with _quiet_c_stdout(cfg.qpsol == "qpoases"):
            self._qp = ca.conic(
                "rti_qp",
                cfg.qpsol,
                {"h": Hsp, "a": ca.DM(A).sparsity()},
                _qp_options(cfg.qpsol, cfg.qp_tol, cfg.print_level > 0),
            )
        zb, P = ca.MX.sym("w_bar", nz), ca.MX.sym("P", pr.n_p)
        lam_x0, lam_a0 = ca.MX.sym("lam_x0", nz), ca.MX.sym("lam_a0", nz)
        r, Jm = lin(zb, P)
        H = 2.0 * (Jm.T @ Jm)
        g = 2.0 * (Jm.T @ (r - Jm @ zb))
        up_t = ca.repmat(P[pr.sl_up], self._Nu, 1)
        sol = self._qp(
            h=H,
            g=g,
            a=ca.DM(A),
            lba=pr.lbg - up_t,
            uba=pr.ubg - up_t,
            lbx=pr.lbx_w,
            ubx=pr.ubx_w,
            x0=zb,
            lam_x0=lam_x0,
            lam_a0=lam_a0,
        )
        self._rti = BufferedFunction(
            ca.Function(
                "rti",
                [zb, P, lam_x0, lam_a0],
                [sol["x"], sol["lam_x"], sol["lam_a"]],
                ["w_bar", "P", "lam_x0", "lam_a0"],
                ["w", "lam_x", "lam_a"],
            )
        )

    def _warm_up(self) -> None:
        with _quiet_c_stdout(self.config.qpsol == "qpoases"):
            self._solve(np.zeros(self.problem.n_p), None)

    def _forget(self) -> None:
        self._rti.arg["lam_x0"][:] = 0.0
        self._rti.arg["lam_a0"][:] = 0.0
        self._rti.res["lam_x"][:] = 0.0
        self._rti.res["lam_a"][:] = 0.0

    def _solve(self, P: np.ndarray, z0: np.ndarray | None) -> Solved:
        n, rti, pr = self._n, self._rti, self.problem
        arg, res = rti.arg, rti.res
        arg["P"][:] = P
        if z0 is None:
            arg["w_bar"][:] = 0.0
        else:
            np.multiply(z0, pr.scale, out=arg["w_bar"])
        pr.shift_bound_duals(res["lam_x"], arg["lam_x0"])
        arg["lam_a0"][:-n] = res["lam_a"][n:]
        arg["lam_a0"][-n:] = 0.0
        rti()
        stats = rti.stats()
        z = res["w"] / pr.scale
        if not stats.get("success", True):
            return Solved(z, str(stats.get("return_status", "qp_failed")), 1, "QP failed")
        return Solved(z, "ok", 1)


# -- do-mpc ----------------------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet():
    """Silence do-mpc's prints and the warnings it triggers (optional features, CasADi's numpy notice)."""
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", FutureWarning)
        yield


def import_do_mpc() -> Any:
    """The ``do_mpc`` module (its import-time warnings silenced), or a ConfigError with the install hint."""
    try:
        with _quiet():
            import do_mpc
    except ImportError:
        raise ConfigError(f"do_mpc: the do-mpc peer needs do-mpc; install it with {INSTALL_HINT}") from None
    return do_mpc


class DoMpc(PeerController):
    """do-mpc: problem (7) as a discrete do-mpc model and MPC (IPOPT), with n_horizon = N.

    do-mpc's decision inputs are one per stage, with no control horizon, so the model's input is
    an increment ``du`` and its state is ``[x; s]`` with ``s`` the current torque level
    (``s(0) = u(k-1)``). Time-varying parameters per stage j carry v(k), yref(k+j), the committed
    torque ``uc`` for j < d and two masks: ``move = 1`` for d <= j < d + Nu (the stages whose
    increment is a decision of (7); elsewhere ``du`` has no effect and its cost drives it to 0) and
    ``commit = 1`` for j < d. Dynamics: ``s+ = s + move du``, ``x+ = f(x, commit uc + (1 - commit)
    s+) + v``. Stage cost ``track ||yref - q||^2_Psi + ||du||^2_Lambda`` with ``track = 0`` at
    j = 0 (q(k) is fixed), terminal cost ``||yref(k+N) - q(k+N)||^2_Psi``: the same cost (7).
    Torque limits are bounds on s (s(k+j+1) is u(k+j|k)), rate limits bounds on du. The initial
    guess is the previous solution shifted by one stage.
    """

    name: ClassVar[str] = "do-mpc"
    config_cls: ClassVar[type] = DoMpcConfig

    def _build(self) -> None:
        with _quiet():
            self._build_quietly()

    def _build_quietly(self) -> None:
        ca = import_casadi()
        do_mpc = import_do_mpc()
        cfg, pr = self.config, self.problem
        n, N, Nu, d = self._n, self._N, self._Nu, self._d
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(2 * n, 1))
        s = model.set_variable("_x", "s", shape=(n, 1))
        du = model.set_variable("_u", "du", shape=(n, 1))
        v = model.set_variable("_tvp", "v", shape=(2 * n, 1))
        yref = model.set_variable("_tvp", "yref", shape=(n, 1))
        uc = model.set_variable("_tvp", "uc", shape=(n, 1))
        move = model.set_variable("_tvp", "move")
        commit = model.set_variable("_tvp", "commit")
        track = model.set_variable("_tvp", "track")
        s_next = s + move * du
        u_act = commit * uc + (1.0 - commit) * s_next
        model.set_rhs("x", pr.F(x, u_act) + v)
        model.set_rhs("s", s_next)
        model.setup()
        psi, lam, c = pr.psi, pr.lam, pr.cost_scale
        e = yref - x[:n]
        lterm = c * (track * ca.dot(psi * e, e) + ca.dot(lam * du, du))
        mterm = c * ca.dot(psi * e, e)
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = self.Tc
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.print_level": cfg.print_level,
            "ipopt.sb": "yes",
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.nlp_scaling_method": "none",
            "print_time": False,
        }
        # The scaling of Formulation (cost c f, increments s z) for the first move, per joint.
        mpc.scaling["_u", "du"] = 1.0 / pr.scale[:n]
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(rterm=ca.DM(0.0))
        mpc.bounds["lower", "_x", "s"] = -pr.u_max
        mpc.bounds["upper", "_x", "s"] = pr.u_max
        if pr.du_max is not None:
            mpc.bounds["lower", "_u", "du"] = -pr.du_max
            mpc.bounds["upper", "_u", "du"] = pr.du_max
        # Fill the structs through flat index arrays: struct indexing costs ~50 us a call.
        tvp = mpc.get_tvp_template()
        self._tvp = tvp

        def flat(struct: Any, *key: Any) -> list[int]:
            return list(struct.f[key])

        vec = np.zeros(tvp.master.numel())
        for j in range(N + 1):
            vec[flat(tvp, "_tvp", j, "move")] = 1.0 if d <= j < d + Nu else 0.0
            vec[flat(tvp, "_tvp", j, "commit")] = 1.0 if j < d else 0.0
            vec[flat(tvp, "_tvp", j, "track")] = 0.0 if j == 0 else 1.0
        self._tvp_vec = vec
        self._i_v = np.array([flat(tvp, "_tvp", j, "v") for j in range(N + 1)])  # (N+1, 2n)
        self._i_yref = np.array([flat(tvp, "_tvp", j, "yref") for j in range(1, N + 1)])  # (N, n)
        self._i_uc = np.array([flat(tvp, "_tvp", j, "uc") for j in range(d)], dtype=int).reshape(d, n)
        mpc.set_tvp_fun(lambda t_now: self._tvp)
        mpc.setup()
        opt = mpc.opt_x_num
        self._i_x = np.array([flat(opt, "_x", j, 0, -1) for j in range(N + 1)])  # (N+1, 3n)
        self._i_u = np.array([flat(opt, "_u", j, 0) for j in range(N)])  # (N, n)
        self._mpc = mpc

    def _forget(self) -> None:
        self._guess_valid = False

    def _solve(self, P: np.ndarray, z0: np.ndarray | None) -> Solved:
        ca = import_casadi()
        pr, mpc = self.problem, self._mpc
        n, N, d, Nu = self._n, self._N, self._d, self._Nu
        vec = self._tvp_vec
        vec[self._i_v] = P[pr.sl_v]
        vec[self._i_yref] = P[pr.sl_yref].reshape(N, n)
        if d:
            vec[self._i_uc] = P[pr.sl_hist].reshape(d, n)
        self._tvp.master = ca.DM(vec)
        x0 = np.concatenate([P[pr.sl_x], P[pr.sl_up]])
        if z0 is not None and self._guess_valid:
            # The previous solution shifted by one stage, the last increment 0, the new x(k).
            opt = mpc.opt_x_num
            m = np.asarray(opt.master).ravel()
            shifted = m.copy()
            ix, iu = self._i_x, self._i_u
            shifted[ix[:-1]] = m[ix[1:]]
            shifted[iu[:-1]] = m[iu[1:]]
            shifted[iu[-1]] = 0.0
            shifted[ix[0]] = x0  # the states are not scaled
            opt.master = ca.DM(shifted)
        else:
            mpc.x0 = x0
            mpc.u0 = np.zeros(n)
            with _quiet():
                mpc.set_initial_guess()
        with _quiet():
            mpc.make_step(x0)
            mpc.reset_history()  # do-mpc logs every step by appending to arrays: O(k) per step
        stats = mpc.solver_stats
        status, failure = _status(stats, _IPOPT_STATUS)
        m = np.asarray(mpc.opt_x_num_unscaled.master).ravel()  # opt_x_num holds the scaled du
        z = m[self._i_u[d : d + Nu]].ravel()
        self._guess_valid = True
        return Solved(z, status, int(stats.get("iter_count", 0)), failure)
