"""Nonlinear MPC of the EDDM arm (§2): MPC-NO (7), MPC-NPLn (23), MPC-NPLa (24)/(31), delay model (32).

All three controllers share one prediction model, the Euler model (3) with viscous friction only,
and the constant state disturbance model (9)-(11). Decision variables are the control increments
``dU = [du(k|k); ...; du(k+Nu-1|k)]`` [N m] of (16), so ``u(k+p|k) = u(k-1) + sum_{j<=p} du(k+j|k)``
and inputs beyond ``Nu`` are held.

Timing (ASSUMPTIONS.md §4): with a computational delay of ``d`` samples the torque computed at
sample k acts over ``[k+d, k+d+1)``. Each controller keeps its own history of computed torques:
the torque that acted over ``[k-1, k)`` (used for v(k) in (9)), the ``d`` torques already
committed for ``[k, k+d)`` and ``u(k-1)``, the last computed torque (the reference for du).

Conventions: state ``x = [q1, q2, qd1, qd2]`` ([rad], [rad/s]), torque ``u`` [N m], output
``y = q`` [rad]. Stacked trajectories over the horizon are flat, sample-major:
``Y = [y1(k+1), y2(k+1), y1(k+2), ...]`` (2N,). No MuJoCo here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult, check_config_keys, pair
from controllers.qp import check_solver, make_backend
from models.dynamics import EddmModel, augment_delay
from models.errors import ConfigError, EddmError
from models.params import NOMINAL, LumpedParams

NPLA_GAINS = ("auto", "solve", "k1")
"""How MPC-NPLa computes du(k): 'solve' = linear solve of (24) each sample, 'k1' = (31) with K1 of
(30) refreshed with the linearisation, 'auto' = 'solve' when nrlin == 1 else 'k1'."""

_now = time.perf_counter_ns
_INF = math.inf


# -- configuration ---------------------------------------------------------------------------------
def _check_int(name: str, value: Any, lo: int, hi: int | None = None, what: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name}: must be an integer{what}, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name}: must be {rng}{what}, got {value!r}")


def _check_float(
    name: str, value: Any, lo: float, hi: float, lo_open: bool, hi_open: bool, unit: str = ""
) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if isinstance(value, bool) or not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ConfigError(f"{name}: must be a finite number in {rng}{unit}, got {value!r}")
    return v


@dataclass(frozen=True)
class MpcConfig:
    """Settings of the MPC controllers (§2, §3.1); the defaults are the paper's (N=18, Nu=2 at Tc=5 ms)."""

    N: int = 18
    """Prediction horizon N [samples], N >= Nu and N >= delay + 2."""
    Nu: int = 2
    """Control horizon Nu [samples], 1 <= Nu <= N."""
    psi: tuple[float, float] = (10.0, 10.0)
    """Diagonal of the output weight Psi, per joint, > 0 [1/rad^2]."""
    lam: tuple[float, float] = (1e-4, 1e-3)
    """Diagonal of the move weight Lambda, per joint, > 0 [1/(N m)^2]."""
    t_ref: float | None = None
    """Internal exponential reference (38)-(39) with 0 <= T_ref < 1; None = the known future reference."""
    disturbance_model: bool = True
    """Use the constant state disturbance v(k) of (9)-(11); False sets v = 0."""
    delay: int = 0
    """Computational delay d the MPC models via the augmented state (32) [samples], 0 <= d <= N - 2."""
    nrlin: int = 1
    """Linearisation (M, K1) refreshed every nrlin >= 1 samples (MPC-NPLa and MPC-NPLn; MPC-NO ignores it)."""
    npla_gain: str = "auto"
    """MPC-NPLa law: 'solve' = (24) each sample, 'k1' = (30)-(31), 'auto' = solve if nrlin == 1 else k1."""
    solver: str = "proxsuite"
    """QP backend: 'proxsuite' (dense API, warm-started) or any installed qpsolvers name."""
    du_max: tuple[float, float] | None = None
    """Rate limits |du_i| <= du_max_i per sample, > 0 [N m]; None = no rate limit."""
    y_min: tuple[float, float] | None = None
    """Soft lower output limits [rad]; None = none (MPC-NPLa does not enforce output limits)."""
    y_max: tuple[float, float] | None = None
    """Soft upper output limits [rad]; None = none (MPC-NPLa does not enforce output limits)."""
    slack_penalty: float = 1e6
    """Penalty rho of the soft output limits, cost rho (sum(eps) + sum(eps^2)), > 0 [1/rad, 1/rad^2]."""
    qp_eps_abs: float = 1e-11
    """Absolute tolerance of the (Jacobi-scaled) QP, in (0, 1e-3]."""
    tol: float = 1e-8
    """MPC-NO: stop when the SQP step satisfies max|d| <= tol (1 + max u_max) [N m], in (0, 1e-2]."""
    max_iter: int = 50
    """MPC-NO: maximum number of SQP iterations (QP subproblems), >= 1."""
    warm_start: bool = False
    """MPC-NO: start from the shifted previous optimum instead of the constant U0 = u(k-1)."""

    def __post_init__(self) -> None:
        _check_int("N", self.N, 1)
        _check_int("Nu", self.Nu, 1, int(self.N), " (1 <= Nu <= N)")
        object.__setattr__(self, "N", int(self.N))
        object.__setattr__(self, "Nu", int(self.Nu))
        object.__setattr__(self, "psi", pair(self.psi, "psi"))
        object.__setattr__(self, "lam", pair(self.lam, "lam"))
        if self.t_ref is not None:
            object.__setattr__(self, "t_ref", _check_float("t_ref", self.t_ref, 0.0, 1.0, False, True))
        if not isinstance(self.disturbance_model, bool):
            raise ConfigError(f"disturbance_model: must be True or False, got {self.disturbance_model!r}")
        _check_int("delay", self.delay, 0, self.N - 2, " samples (0 <= delay <= N - 2)")
        object.__setattr__(self, "delay", int(self.delay))
        _check_int("nrlin", self.nrlin, 1)
        object.__setattr__(self, "nrlin", int(self.nrlin))
        if self.npla_gain not in NPLA_GAINS:
            raise ConfigError(f"npla_gain: must be one of {', '.join(NPLA_GAINS)}, got {self.npla_gain!r}")
        check_solver(self.solver)
        if self.du_max is not None:
            object.__setattr__(self, "du_max", pair(self.du_max, "du_max"))
        for name in ("y_min", "y_max"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, pair(getattr(self, name), name, positive=False))
        if self.y_min is not None and self.y_max is not None:
            if not all(a < b for a, b in zip(self.y_min, self.y_max, strict=True)):
                raise ConfigError(
                    f"y_max: must exceed y_min per joint, got y_min={self.y_min}, y_max={self.y_max}"
                )
        unit = " [1/rad]"
        object.__setattr__(
            self,
            "slack_penalty",
            _check_float("slack_penalty", self.slack_penalty, 0.0, 1e12, True, False, unit),
        )
        object.__setattr__(
            self, "qp_eps_abs", _check_float("qp_eps_abs", self.qp_eps_abs, 0.0, 1e-3, True, False)
        )
        object.__setattr__(self, "tol", _check_float("tol", self.tol, 0.0, 1e-2, True, False, " [-]"))
        _check_int("max_iter", self.max_iter, 1)
        object.__setattr__(self, "max_iter", int(self.max_iter))
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"warm_start: must be True or False, got {self.warm_start!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MpcConfig:
        """Build from a mapping; unknown keys raise a ConfigError listing the valid ones."""
        check_config_keys(cls, values)
        return cls(**values)


# -- the dynamic matrix ----------------------------------------------------------------------------
class StepResponse:
    """Step-response blocks ``M_i = C (I + A + ... + A^(i-1)) B`` of (22), i = 1..N, for fixed sizes.

    The recursion (29), ``P_i = B + A P_(i-1)`` with ``P_0 = 0``, is ``[P_i; I] = Abar [P_(i-1); I]``
    with ``Abar = [[A, B], [0, I]]``, so ``M_i = [C 0] Abar^i [0; I]``. The row blocks
    ``R_i = [C 0] Abar^i`` are built by doubling, ``R_(m+j) = R_j Abar^m``: O(log N) small matrix
    products into preallocated buffers instead of N - 1 (about 9 us instead of 30 us for N = 18).
    Equal to ``step_response_recursive`` up to rounding. ``C`` selects the first ``n_out`` states.

    Parameters
    ----------
    nx, nu : sizes of A (nx, nx) and B (nx, nu).
    N : number of blocks.
    n_out : number of outputs (rows of C).
    """

    def __init__(self, nx: int, nu: int, N: int, n_out: int = 2) -> None:
        n = nx + nu
        self.nx, self.nu, self.N, self.n_out = nx, nu, N, n_out
        self._Ab = np.zeros((n, n))
        self._Ab[nx:, nx:] = np.eye(nu)
        self._R = np.zeros((n_out * (N + 1), n))
        self._R[:n_out, :n_out] = np.eye(n_out)
        schedule = []
        m = 1
        while m < N + 1:
            k = min(m, N + 1 - m)
            schedule.append((n_out * k, n_out * m, n_out * (m + k), m + k < N + 1))
            m += k
        self._schedule = tuple(schedule)
        self._out = self._R[n_out:, nx:]

    def __call__(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``[M_1; ...; M_N]`` stacked, (N n_out, nu); a view into an internal buffer (copy to keep)."""
        nx = self.nx
        Ab = self._Ab
        Ab[:nx, :nx] = A
        Ab[:nx, nx:] = B
        R = self._R
        Ap = Ab
        matmul = np.matmul
        for rows, lo, hi, square in self._schedule:
            matmul(R[:rows], Ap, out=R[lo:hi])
            if square:
                Ap = Ap @ Ap
        return self._out


def step_response(A: np.ndarray, B: np.ndarray, N: int, n_out: int = 2) -> np.ndarray:
    """Step-response blocks ``M_i`` of (22), i = 1..N, as (N, n_out, nu) (see ``StepResponse``)."""
    nx, nu = B.shape
    return StepResponse(nx, nu, N, n_out)(A, B).reshape(N, n_out, nu).copy()


def step_response_recursive(A: np.ndarray, B: np.ndarray, N: int, n_out: int = 2) -> np.ndarray:
    """The recursion (29): ``P1 = B, Pi = B + A P(i-1), M_i = C Pi``, i = 1..N; (N, n_out, nu)."""
    out = np.empty((N, n_out, B.shape[1]))
    P = B
    out[0] = P[:n_out]
    for i in range(1, N):
        P = B + A @ P
        out[i] = P[:n_out]
    return out


def dynamic_matrix(S: np.ndarray, Nu: int) -> np.ndarray:
    """Block-Toeplitz dynamic matrix M of (21) from the step-response blocks S (N, n, nu): (nN, nu Nu).

    Block (i, j) is ``M_(i-j+1)`` for i >= j, else 0; the step responses already account for the
    increments being held beyond their sample.
    """
    N, n, nu = S.shape
    flat = S.reshape(N * n, nu)
    M = np.zeros((N * n, nu * Nu))
    for j in range(Nu):
        M[j * n :, j * nu : (j + 1) * nu] = flat[: (N - j) * n]
    return M


# -- the controllers -------------------------------------------------------------------------------
class _Solved:
    """One optimiser's answer at one sample (internal, mutable, cheap)."""

    __slots__ = ("u1", "u2", "plan", "predicted", "status", "iterations", "active", "cost", "note")

    def __init__(self, u1, u2, plan, predicted, status, iterations, active, cost, note=None) -> None:
        self.u1, self.u2 = u1, u2  # torque [N m]
        self.plan = plan  # increments dU behind u, (2Nu,) [N m]; (du1, du2) for NPLa; or None
        self.predicted = predicted
        self.status = status
        self.iterations = iterations
        self.active = active
        self.cost = cost
        self.note = note  # what the QP backend had to do beyond a normal solve, or None


class _Mpc:
    """What MPC-NO, MPC-NPLn and MPC-NPLa share: model, disturbance, history, prediction, QP.

    Parameters
    ----------
    config : MpcConfig.
    Tc : sampling period [s] (also the Euler step of the prediction model).
    params : the controller's model parameters (normally NOMINAL).
    """

    name: ClassVar[str] = "mpc"
    _chain: ClassVar[tuple[str, ...]] = ()
    _uses_npl: ClassVar[bool] = True

    def __init__(
        self, config: MpcConfig = MpcConfig(), Tc: float = 0.005, params: LumpedParams = NOMINAL
    ) -> None:
        if not isinstance(config, MpcConfig):
            raise ConfigError(f"config: must be an MpcConfig, got {type(config).__name__}")
        if not isinstance(params, LumpedParams):
            raise ConfigError(f"params: must be a LumpedParams, got {type(params).__name__}")
        cfg = config
        self.config = cfg
        self.params = params
        self.model = EddmModel(params, Tc)
        self.Tc = self.model.Tc
        self.horizon = cfg.N
        N, Nu, d = cfg.N, cfg.Nu, cfg.delay
        self._N, self._Nu, self._d = N, Nu, d
        nv = 2 * Nu
        self._nv = nv
        self._psi = np.tile(np.asarray(cfg.psi), N)
        self._lam = np.tile(np.asarray(cfg.lam), Nu)
        self._Lam = np.diag(self._lam)
        self._umax = params.u_max
        self._umax_t = np.tile(np.asarray(params.u_max), Nu)
        self._du_max = cfg.du_max
        self._du_t = np.tile(np.asarray(cfg.du_max), Nu) if cfg.du_max is not None else np.full(nv, _INF)
        self._L = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(2))
        self._tpow = None if cfg.t_ref is None else (cfg.t_ref ** np.arange(1.0, N + 1.0))[:, None]
        self._M = np.zeros((2 * N, nv))
        self._M0 = self._M[:, :2]  # first block column, a view
        self._d2 = np.zeros(2)
        self._psi_col = self._psi[:, None]
        self._sr = StepResponse(4 + 2 * d, 2, N)
        self._k1 = cfg.npla_gain == "k1" or (cfg.npla_gain == "auto" and cfg.nrlin > 1)
        self._up_t = np.zeros(nv)  # u(k-1) tiled over the control horizon [N m]
        self._use_v = cfg.disturbance_model
        self._nrlin = cfg.nrlin
        self._build_qp_layout()
        self._qp = None
        self.reset(np.zeros(4))

    # -- QP layout: variables [dU (2Nu); eps (2 if soft output limits)] ----------------------------
    def _build_qp_layout(self) -> None:
        cfg, N, nv = self.config, self._N, self._nv
        self._soft = cfg.y_min is not None or cfg.y_max is not None
        ns = 2 if self._soft else 0
        n = nv + ns
        n_in = nv + 2 * N * ((cfg.y_max is not None) + (cfg.y_min is not None))
        self._qp_n, self._qp_n_in = n, n_in
        self._Hqp = np.zeros((n, n))
        self._gqp = np.zeros(n)
        self._Cqp = np.zeros((n_in, n))
        self._Cqp[:nv, :nv] = self._L
        self._lqp = np.full(n_in, -_INF)
        self._uqp = np.full(n_in, _INF)
        self._lb = np.concatenate([-self._du_t, np.zeros(ns)])
        self._ub = np.concatenate([self._du_t, np.full(ns, _INF)])
        rho = cfg.slack_penalty
        E = np.tile(np.eye(2), (N, 1))  # joint j's slack relaxes joint j's rows
        r = nv
        self._ymax_t = self._ymin_t = None
        if ns:
            # Cost / 2 in the QP's 1/2 x'Hx + g'x form: slack block rho I and linear rho / 2.
            self._Hqp[nv:, nv:] = rho * np.eye(2)
            self._gqp[nv:] = 0.5 * rho
        if cfg.y_max is not None:
            self._Cqp[r : r + 2 * N, nv:] = -E
            self._ymax_t = np.tile(np.asarray(cfg.y_max), N)
            r += 2 * N
        if cfg.y_min is not None:
            self._Cqp[r : r + 2 * N, nv:] = E
            self._ymin_t = np.tile(np.asarray(cfg.y_min), N)

    def _qp_backend(self):
        if self._qp is None:
            self._qp = make_backend(self.config.solver, self._qp_n, self._qp_n_in, self.config.qp_eps_abs)
        return self._qp

    @property
    def last_plan(self) -> np.ndarray | None:
        """Increments ``dU`` (2Nu,) [N m] behind the last torque; None before a step or after a fallback.

        For MPC-NPLa only the applied (trimmed) first move is planned; later moves read 0.
        """
        plan = self._plan
        if plan is None or isinstance(plan, np.ndarray):
            return None if plan is None else plan.copy()
        out = np.zeros(self._nv)
        out[:2] = plan
        return out

    # -- verbs -------------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Forget the past: the arm is at ``x0`` (4,) and every earlier torque was ``u_prev`` (2,) [N m].

        ``u_prev`` (default 0) is clipped to the torque limits; it fills the torque history (the
        torque acting before k = 0 and the ``d`` committed ones). v(0) = 0.
        """
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise EddmError(f"x0: must be a finite state [q1, q2, qd1, qd2] of shape (4,), got {x0!r}")
        if u_prev is None:
            u1 = u2 = 0.0
        else:
            up = np.asarray(u_prev, dtype=float)
            if up.shape != (2,) or not np.all(np.isfinite(up)):
                raise EddmError(f"u_prev: must be a finite torque of shape (2,) [N m], got {u_prev!r}")
            u1 = min(max(float(up[0]), -self._umax[0]), self._umax[0])
            u2 = min(max(float(up[1]), -self._umax[1]), self._umax[1])
        self._hist = [(u1, u2)] * (self._d + 1)
        self._x_prev: tuple[float, float, float, float] | None = None
        self._k = 0
        self._lin_k = -1  # sample of the last linearisation (-1: none since reset)
        self._plan: np.ndarray | None = None
        if self._qp is not None:
            self._qp.reset()

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k)`` (4,) and the reference window (rows k..k+N) -> torque u(k) [N m]."""
        t0 = _now()
        N = self._N
        xs = tuple(x.tolist()) if type(x) is np.ndarray else tuple(float(a) for a in x)
        if len(xs) != 4:
            raise EddmError(f"x: must be a state [q1, q2, qd1, qd2] of shape (4,), got {x!r}")
        hist = self._hist
        xp = self._x_prev
        if xp is not None and self._use_v:
            ua = hist[0]  # torque that acted over [k-1, k)
            f = self.model.step(xp[0], xp[1], xp[2], xp[3], ua[0], ua[1])
            v = (xs[0] - f[0], xs[1] - f[1], xs[2] - f[2], xs[3] - f[3])
        else:
            v = (0.0, 0.0, 0.0, 0.0)
        self._xs, self._v = xs, v
        self._up = hist[-1]  # u(k-1)
        q = ref.q
        if len(q) <= N:
            raise EddmError(
                f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q)}"
            )
        if self._tpow is None:
            self._Yref = np.asarray(q[1 : N + 1], dtype=float).ravel()
        else:
            r0 = np.asarray(q[0], dtype=float)
            self._Yref = (r0 + self._tpow * (np.array(xs[:2]) - r0)).ravel()
        self._free_k = -1
        t_free = t_lin = 0
        if self._uses_npl:
            self._free()
            t1 = _now()
            t_free = t1 - t0
            if self._lin_k < 0 or self._k - self._lin_k >= self._nrlin:
                self._linearise()
            t2 = _now()
            t_lin = t2 - t1
        else:
            t2 = _now()
            t_free = t2 - t0
        res, fallback, fell_back = self._optimise()
        lim1, lim2 = self._umax
        u1 = min(max(res.u1, -lim1), lim1)
        u2 = min(max(res.u2, -lim2), lim2)
        hist.append((u1, u2))
        del hist[0]
        self._x_prev = xs
        self._k += 1
        self._plan = None if fell_back else res.plan
        t3 = _now()
        diag = Diagnostics(
            res.status,
            res.iterations,
            res.active,
            t_free * 1e-3,
            t_lin * 1e-3,
            (t3 - t2) * 1e-3,
            res.predicted.reshape(N, 2) if res.predicted is not None else None,
            fallback,
            res.cost,
        )
        return StepResult(np.array((u1, u2)), diag)

    # -- prediction and linearisation --------------------------------------------------------------
    def _free(self) -> None:
        """Free trajectory Y0 (13)-(14) from U0 = (committed torques, then u(k-1) held), and e = Yref - Y0."""
        if self._free_k == self._k:
            return
        xs, v, d, N = self._xs, self._v, self._d, self._N
        hist = self._hist
        model = self.model
        if d <= 1:
            # For d = 1 the one committed torque is u(k-1) itself.
            Y0 = model.free_trajectory(xs, hist[-1], v, N).ravel()
        else:
            q1, q2, w1, w2 = xs
            head = []
            for p in range(d - 1):
                ua = hist[p + 1]
                q1, q2, w1, w2 = model.step(q1, q2, w1, w2, ua[0], ua[1])
                q1, q2, w1, w2 = q1 + v[0], q2 + v[1], w1 + v[2], w2 + v[3]
                head += (q1, q2)
            tail = model.free_trajectory((q1, q2, w1, w2), hist[-1], v, N - d + 1).ravel()
            Y0 = np.concatenate([head, tail])
        self._Y0 = Y0
        self._e = self._Yref - Y0
        self._free_k = self._k

    def _ensure_npl(self) -> None:
        """Free trajectory and a linearisation for this sample (used when MPC-NO falls back)."""
        if not self._uses_npl:
            self._free()
            if self._lin_k != self._k:
                self._linearise()

    def _linearise(self) -> None:
        """A, B (19)-(20) at (x(k), torque acting now), augmented by the delay (32); M (21) via (22)/(29)."""
        d = self._d
        hist = self._hist
        A, B = self.model.jacobians(self._xs, hist[1] if d else hist[0])
        if d:
            A, B = augment_delay(A, B, d)
        flat = self._sr(A, B)
        M = self._M
        n2 = 2 * self._N
        for j in range(self._Nu):
            M[2 * j :, 2 * j : 2 * j + 2] = flat[: n2 - 2 * j]
        W = M * self._psi_col
        self._MtPsi = W.T
        G = M.T @ W
        G += self._Lam
        self._G = G
        if self._k1:
            self._K1 = np.linalg.solve(self._G, self._MtPsi)[:2]
        self._lin_k = self._k

    # -- optimisation ------------------------------------------------------------------------------
    def _optimise(self) -> tuple[_Solved, str | None, bool]:
        """Run the fallback chain -> (answer, fallback/note text or None, whether a fallback answered).

        A failing or non-finite stage hands over to the next one; the last resort holds u(k-1).
        """
        failures = []
        for i, method in enumerate(self._chain):
            try:
                res = getattr(self, method)()
                if math.isfinite(res.u1) and math.isfinite(res.u2):
                    if res.note is not None:
                        failures.append(res.note)
                    if failures:
                        return res, f"{_LABEL[method]}: " + "; ".join(failures), i > 0
                    return res, None, False
                failures.append(f"{_LABEL[method]} returned a non-finite torque")
            except Exception as exc:  # any solver failure must fall back, never stop the loop
                failures.append(f"{_LABEL[method]} failed ({type(exc).__name__}: {exc})")
        u1, u2 = self._up
        res = _Solved(u1, u2, None, None, "hold", 0, (), math.nan)
        return res, "hold u(k-1): " + "; ".join(failures), True

    def _solve_npla(self) -> _Solved:
        """MPC-NPLa: unconstrained minimum of (23) by (24) or (31), trimmed as in Fig. 1."""
        self._ensure_npl()
        e = self._e
        if self._k1:
            d1, d2 = (self._K1 @ e).tolist()
        else:
            d1, d2 = np.linalg.solve(self._G, self._MtPsi @ e)[:2].tolist()
        active = []
        dm = self._du_max
        if dm is not None:
            if d1 > dm[0] or d1 < -dm[0]:
                d1 = dm[0] if d1 > 0 else -dm[0]
                active.append("du[0]")
            if d2 > dm[1] or d2 < -dm[1]:
                d2 = dm[1] if d2 > 0 else -dm[1]
                active.append("du[1]")
        up = self._up
        lim1, lim2 = self._umax
        u1, u2 = up[0] + d1, up[1] + d2
        if u1 > lim1:
            u1 = lim1
            active.append("u_max[0]")
        elif u1 < -lim1:
            u1 = -lim1
            active.append("u_min[0]")
        if u2 > lim2:
            u2 = lim2
            active.append("u_max[1]")
        elif u2 < -lim2:
            u2 = -lim2
            active.append("u_min[1]")
        d1, d2 = u1 - up[0], u2 - up[1]
        dd = self._d2
        dd[0] = d1
        dd[1] = d2
        # The linearised prediction of the applied move held over the horizon.
        pred = self._M0 @ dd
        pred += self._Y0
        r = self._Yref - pred
        lam = self.config.lam
        cost = float(np.dot(r * r, self._psi)) + lam[0] * d1 * d1 + lam[1] * d2 * d2
        status = "trimmed" if active else "unconstrained"
        return _Solved(u1, u2, (d1, d2), pred, status, 0, tuple(active), cost)

    def _set_up_t(self) -> None:
        up = self._up
        self._up_t[0::2] = up[0]
        self._up_t[1::2] = up[1]

    def _solve_npln(self) -> _Solved:
        """MPC-NPLn: the QP (23) with the linearised model (15), hard torque/rate and soft output limits."""
        self._ensure_npl()
        self._set_up_t()
        dU, eps, sol = self._qp_solve(self._M, self._G, self._MtPsi @ self._e, self._Y0)
        pred = self._Y0 + self._M @ dU
        r = self._Yref - pred
        cost = float(r @ (self._psi * r) + dU @ (self._lam * dU))
        if eps is not None:
            cost += self.config.slack_penalty * float(np.sum(eps) + eps @ eps)
        up = self._up
        return _Solved(
            up[0] + dU[0],
            up[1] + dU[1],
            dU,
            pred,
            "ok",
            sol.iterations,
            self._active(dU, pred),
            cost,
            sol.note,
        )

    def _qp_solve(self, M: np.ndarray, G: np.ndarray, b: np.ndarray, Y0: np.ndarray):
        """Solve min dU'G dU - 2 b'dU (+ slack penalty) under the constraints of (23) around Y0."""
        nv = self._nv
        H = self._Hqp
        H[:nv, :nv] = G
        g = self._gqp
        g[:nv] = -b
        lo, hi = self._lqp, self._uqp
        np.subtract(-self._umax_t, self._up_t, out=lo[:nv])
        np.subtract(self._umax_t, self._up_t, out=hi[:nv])
        C = self._Cqp
        if self._soft:
            r = nv
            n2 = 2 * self._N
            if self._ymax_t is not None:
                C[r : r + n2, :nv] = M
                np.subtract(self._ymax_t, Y0, out=hi[r : r + n2])
                r += n2
            if self._ymin_t is not None:
                C[r : r + n2, :nv] = M
                np.subtract(self._ymin_t, Y0, out=lo[r : r + n2])
        sol = self._qp_backend().solve(H, g, C, lo, hi, self._lb, self._ub)
        x = sol.x
        return x[:nv], (x[nv:] if self._soft else None), sol

    def _active(self, dU: np.ndarray, Y: np.ndarray) -> tuple[str, ...]:
        """Names of the constraints of (7)/(23) active (within 1e-7 relative) at a plan and its outputs."""
        U = self._up_t + self._L @ dU
        umax = self._umax_t
        tol_u = 1e-7 * (1.0 + umax)
        names: list[str] = []
        if (np.abs(U) >= umax - tol_u).any():
            for j in (0, 1):
                if (U[j::2] >= umax[j] - tol_u[j]).any():
                    names.append(f"u_max[{j}]")
                if (U[j::2] <= -umax[j] + tol_u[j]).any():
                    names.append(f"u_min[{j}]")
        if self._du_max is not None:
            du_t = self._du_t
            tol_du = 1e-7 * (1.0 + du_t)
            if (np.abs(dU) >= du_t - tol_du).any():
                for j in (0, 1):
                    if (np.abs(dU[j::2]) >= du_t[j] - tol_du[j]).any():
                        names.append(f"du[{j}]")
        for label, lim, sign in (("y_max", self._ymax_t, 1.0), ("y_min", self._ymin_t, -1.0)):
            if lim is not None:
                gap = sign * (Y - lim)  # >= 0 at or beyond the limit
                tol_y = 1e-7 * (1.0 + np.abs(lim))
                for j in (0, 1):
                    if (gap[j::2] >= -tol_y[j]).any():
                        names.append(f"{label}[{j}]")
        return tuple(names)

    # -- MPC-NO ------------------------------------------------------------------------------------
    def _inputs(self, z: np.ndarray) -> list[tuple[float, float]]:
        """Torques acting over [k+p, k+p+1), p = 0..N-1, for increments z (2Nu,) [N m]."""
        d, N, Nu = self._d, self._N, self._Nu
        hist = self._hist
        c1, c2 = self._up
        zl = z.tolist()
        dec = []
        for i in range(Nu):
            c1 += zl[2 * i]
            c2 += zl[2 * i + 1]
            dec.append((c1, c2))
        return [hist[p + 1] if p < d else dec[min(p - d, Nu - 1)] for p in range(N)]

    def _rollout(self, z: np.ndarray) -> np.ndarray:
        """Nonlinear prediction (11)-(12) for increments z: Y (2N,) [rad]."""
        N = self._N
        us = self._inputs(z)
        v = self._v
        n_var = min(N, self._d + self._Nu - 1)  # after this the input is held: use the free trajectory
        q1, q2, w1, w2 = self._xs
        head: list[float] = []
        step = self.model.step
        for p in range(n_var):
            ua = us[p]
            q1, q2, w1, w2 = step(q1, q2, w1, w2, ua[0], ua[1])
            q1, q2, w1, w2 = q1 + v[0], q2 + v[1], w1 + v[2], w2 + v[3]
            head += (q1, q2)
        if n_var == N:
            return np.array(head)
        tail = self.model.free_trajectory((q1, q2, w1, w2), us[-1], v, N - n_var).ravel()
        return np.concatenate([head, tail]) if head else tail

    def _rollout_sens(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Y (2N,) and its exact sensitivity J = dY/dz (2N, 2Nu) along the predicted trajectory (11).

        ``S(p+1) = A_p S(p) + B_p E_p``, ``S = dx/dz`` (4, 2Nu), with A_p, B_p the analytic
        Jacobians of (3) (as ``EddmModel.jacobians``) at each predicted (x, u); v(k) is constant
        and does not enter S. One fused scalar pass: the Euler step reuses the Jacobian's M^-1 and
        accelerations, and nothing is allocated per sample (about 6 us per sample for Nu = 2).
        """
        N, d, Nu = self._N, self._d, self._Nu
        us = self._inputs(z)
        v1, v2, v3, v4 = self._v
        pr = self.params
        T = self.Tc
        p1, p2, p3, p4, p5, fv1, fv2 = pr.p1, pr.p2, pr.p3, pr.p4, pr.p5, pr.fv1, pr.fv2
        sin, cos = math.sin, math.cos
        nc = 2 * Nu
        S = [0.0] * (4 * nc)  # column c of dx/dz is S[4c : 4c + 4]
        Y = [0.0] * (2 * N)
        J = [0.0] * (2 * N * nc)  # row-major (2N, nc)
        q1, q2, w1, w2 = self._xs
        cols = range(nc)
        for p in range(N):
            u1, u2 = us[p]
            s2, c2 = sin(q2), cos(q2)
            s12 = sin(q1 + q2)
            m11 = p1 + 2.0 * p3 * c2
            m12 = p2 + p3 * c2
            det = m11 * p2 - m12 * m12
            i11, i12, i22 = p2 / det, -m12 / det, m11 / det  # M^-1
            hs = p3 * s2
            r1 = u1 + hs * (2.0 * w1 + w2) * w2 - fv1 * w1 - p4 * sin(q1) - p5 * s12
            r2 = u2 - hs * w1 * w1 - fv2 * w2 - p5 * s12
            a1 = i11 * r1 + i12 * r2  # accelerations [rad/s^2]
            a2 = i12 * r1 + i22 * r2
            if p >= d:
                hc = p3 * c2
                pc12 = p5 * cos(q1 + q2)
                # Columns of dn/dx, n = C qd + Fv qd + g, with dM/dq2 a folded into the q2 column.
                g10, g20 = p4 * cos(q1) + pc12, pc12
                g11 = -hc * (2.0 * w1 + w2) * w2 + pc12 - 2.0 * hs * a1 - hs * a2
                g21 = hc * w1 * w1 + pc12 - hs * a1
                g12, g22 = -2.0 * hs * w2 + fv1, 2.0 * hs * w1
                g13, g23 = -2.0 * hs * (w1 + w2), fv2
                ti11, ti12, ti22 = T * i11, T * i12, T * i22
                A20 = -(ti11 * g10 + ti12 * g20)
                A21 = -(ti11 * g11 + ti12 * g21)
                A22 = 1.0 - (ti11 * g12 + ti12 * g22)
                A23 = -(ti11 * g13 + ti12 * g23)
                A30 = -(ti12 * g10 + ti22 * g20)
                A31 = -(ti12 * g11 + ti22 * g21)
                A32 = -(ti12 * g12 + ti22 * g22)
                A33 = 1.0 - (ti12 * g13 + ti22 * g23)
                n_act = 2 * min(p - d, Nu - 1) + 2  # columns of the moves already made
                row = 2 * p * nc
                for c in cols:
                    o = 4 * c
                    x0, x1, x2, x3 = S[o], S[o + 1], S[o + 2], S[o + 3]
                    y0 = x0 + T * x2
                    y1 = x1 + T * x3
                    y2 = A20 * x0 + A21 * x1 + A22 * x2 + A23 * x3
                    y3 = A30 * x0 + A31 * x1 + A32 * x2 + A33 * x3
                    if c < n_act:  # + B_p E_p: B = [0; T M^-1]
                        if c & 1:
                            y2 += ti12
                            y3 += ti22
                        else:
                            y2 += ti11
                            y3 += ti12
                    S[o], S[o + 1], S[o + 2], S[o + 3] = y0, y1, y2, y3
                    J[row + c] = y0
                    J[row + nc + c] = y1
            q1, q2, w1, w2 = q1 + T * w1 + v1, q2 + T * w2 + v2, w1 + T * a1 + v3, w2 + T * a2 + v4
            Y[2 * p] = q1
            Y[2 * p + 1] = q2
        return np.array(Y), np.array(J).reshape(2 * N, nc)

    def _merit(self, Y: np.ndarray, z: np.ndarray) -> float:
        """Cost (7) (with (38) if t_ref) plus the soft-limit penalty rho (sum(eps) + sum(eps^2))."""
        r = self._Yref - Y
        phi = float(r @ (self._psi * r) + z @ (self._lam * z))
        if self._soft:
            for lim, sign in ((self._ymax_t, 1.0), (self._ymin_t, -1.0)):
                if lim is not None:
                    gap = sign * (Y - lim)
                    for j in (0, 1):
                        viol = max(0.0, float(np.max(gap[j::2])))
                        phi += self.config.slack_penalty * (viol + viol * viol)
        return phi

    def _feasible(self, z: np.ndarray) -> bool:
        """Whether increments z satisfy the hard torque and rate limits (1e-9 slack)."""
        U = self._up_t + self._L @ z
        return bool(np.all(np.abs(U) <= self._umax_t + 1e-9) and np.all(np.abs(z) <= self._du_t + 1e-9))

    def _solve_no(self) -> _Solved:
        """MPC-NO: problem (7) with prediction (11)-(12) by SQP with a Gauss-Newton Hessian.

        Each iteration linearises the prediction exactly along the current trajectory, solves the
        QP (23) for the new increments (hard torque/rate limits, soft output limits), and takes an
        Armijo backtracking step on the merit (cost + soft-limit penalty). Converged ('ok') when the
        full QP step d_k just taken, or the estimated remaining distance to the solution
        ``theta / (1 - theta) max|d_k|`` with the observed contraction ``theta = max|d_k| / max|d_(k-1)|
        < 1/2``, is at most ``tol (1 + max u_max)`` [N m] (a Gauss-Newton step vanishes exactly at
        KKT points); 'max_iter' or 'linesearch' otherwise, with the best iterate returned.
        ``iterations`` counts QP subproblems.
        """
        cfg = self.config
        nv = self._nv
        self._set_up_t()
        z = np.zeros(nv)
        if cfg.warm_start and isinstance(self._plan, np.ndarray):
            shifted = np.concatenate([self._plan[2:], np.zeros(2)])
            if self._feasible(shifted):
                z = shifted
        Y, J = self._rollout_sens(z)
        phi = self._merit(Y, z)
        psi, lam, Yref = self._psi, self._lam, self._Yref
        status = "max_iter"
        it = 0
        tol_u = cfg.tol * (1.0 + max(self._umax))  # [N m]
        last_size = 0.0
        note = None
        while it < cfg.max_iter:
            it += 1
            Ylin = Y - J @ z  # the QP predicts Ylin + J z'
            W = J * psi[:, None]
            G = J.T @ W + self._Lam
            zq, eps, sol = self._qp_solve(J, G, W.T @ (Yref - Ylin), Ylin)
            note = note or sol.note
            dirn = zq - z
            size = float(np.abs(dirn).max())
            # Distance to the solution after this step: the step itself, or theta / (1 - theta) of it
            # with the observed contraction theta = |d_k| / |d_(k-1)| (Gauss-Newton converges linearly).
            theta = size / last_size if last_size > 0.0 else 1.0
            small = size <= tol_u or (theta < 0.5 and size * theta / (1.0 - theta) <= tol_u)
            last_size = size
            r = Yref - Ylin - J @ zq
            model_val = float(r @ (psi * r) + zq @ (lam * zq))
            if eps is not None:
                model_val += cfg.slack_penalty * float(eps.sum() + eps @ eps)
            pred = phi - model_val  # >= 0 up to the QP tolerance
            Yt = self._rollout(zq)
            phit = self._merit(Yt, zq)
            if phit <= phi - 1e-4 * pred:
                z, Y, phi = zq, Yt, phit
                if small:  # the full step just taken was below the tolerance
                    status = "ok"
                    break
                Y, J = self._rollout_sens(z)
                continue
            if small:  # at a stationary point up to round-off
                status = "ok"
                break
            alpha = 0.5
            accepted = False
            while alpha > 1e-6:
                zt = z + alpha * dirn
                Yt = self._rollout(zt)
                phit = self._merit(Yt, zt)
                if phit <= phi - 1e-4 * alpha * pred:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                status = "ok" if pred <= 1e-12 * (1.0 + phi) else "linesearch"
                break
            z = zt
            Y, J = self._rollout_sens(z)
            phi = phit
        up = self._up
        return _Solved(up[0] + z[0], up[1] + z[1], z, Y, status, it, self._active(z, Y), phi, note)


_LABEL = {"_solve_no": "mpc-no", "_solve_npln": "mpc-npln", "_solve_npla": "mpc-npla"}


class MpcNPLa(_Mpc):
    """MPC-NPLa (§2.4): nonlinear free trajectory, linearisation, (24) or K1 of (30)-(31), trimming (Fig. 1).

    Rate and amplitude limits are met by trimming du(k) then u(k); output limits are not enforced.
    """

    name: ClassVar[str] = "mpc-npla"
    _chain: ClassVar[tuple[str, ...]] = ("_solve_npla",)


class MpcNPLn(_Mpc):
    """MPC-NPLn (§2.3): nonlinear free trajectory, linearisation, QP (23) on the chosen backend.

    Falls back to MPC-NPLa, then to holding u(k-1), if the QP fails.
    """

    name: ClassVar[str] = "mpc-npln"
    _chain: ClassVar[tuple[str, ...]] = ("_solve_npln", "_solve_npla")


class MpcNO(_Mpc):
    """MPC-NO (§2.2): problem (7) with the nonlinear prediction (11)-(12), solved by Gauss-Newton SQP.

    Falls back to MPC-NPLn, MPC-NPLa, then to holding u(k-1). Timing split: t_free_us is v(k) and
    the reference, t_lin_us is 0, t_opt_us is the whole SQP (its rollouts include the free one).
    """

    name: ClassVar[str] = "mpc-no"
    _chain: ClassVar[tuple[str, ...]] = ("_solve_no", "_solve_npln", "_solve_npla")
    _uses_npl: ClassVar[bool] = False
