"""What the peer controllers share: their common options, problem (7) in CasADi, and the MPC bookkeeping.

The problem is the one our MPC-NO solves (``controllers/mpc``, ``_Mpc._solve_no``): decision
variables are the increments ``z = [du(k|k); ...; du(k+Nu-1|k)]`` (n Nu,) [N m] with
``u(k+j|k) = u(k-1) + sum_{i<=j} z_i`` held beyond Nu; the prediction (11)
``x(k+p+1|k) = f(x(k+p|k), u_act(k+p)) + v(k)`` uses the Euler model (3) (viscous friction only) and
the constant state disturbance ``v(k) = x(k) - f(x(k-1), u_acted(k-1))`` of (9) (0 at the first
sample, or without the disturbance model); with a delay of d samples the torques acting over
``[k+p, k+p+1)``, p < d, are the ones already committed. Cost (7):
``sum_{p=1..N} ||yref(k+p) - q(k+p|k)||^2_Psi + sum_{p=0..Nu-1} ||z_p||^2_Lambda``, with the
internal reference (39) ``yiref(k+p) = (1 - t_ref^p) ref(k) + t_ref^p q(k)`` when ``t_ref`` is
set. Constraints: ``|u(k+j|k)| <= u_max`` for j < Nu and ``|z| <= du_max`` if given. Output
limits are not modelled by the peers.

Everything is parametrised by one vector ``P = [x(k) (2n); v(k) (2n); u(k-1) (n); committed torques
for p = 0..d-1 (n d); Yref (n N)]`` so that a solver is built once and only vectors change per
sample. CasADi is imported lazily (the peers are optional).
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult, check_config_keys
from controllers.mpc.cost import cost
from controllers.peers.casadi_model import euler_step_function, import_casadi, n_joints
from models.errors import ConfigError, EddmError

_now = time.perf_counter_ns

FEASIBILITY_TOL = 1e-6  # [N m]
"""A solver's answer violating a torque or rate limit by more than this is a failure (hold u(k-1)):
some QP solvers (qrqp) occasionally report success at an infeasible point."""


# -- option checks ---------------------------------------------------------------------------------
def check_int(name: str, value: Any, lo: int, hi: int | None = None, what: str = "") -> int:
    """``value`` as an int in [lo, hi], or a ConfigError naming ``name`` and the range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name}: must be an integer{what}, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name}: must be {rng}{what}, got {value!r}")
    return int(value)


def check_float(
    name: str, value: Any, lo: float, hi: float, lo_open: bool, hi_open: bool, unit: str = ""
) -> float:
    """``value`` as a finite float in the interval, or a ConfigError naming ``name`` and the interval."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if isinstance(value, bool) or not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ConfigError(f"{name}: must be a finite number in {rng}{unit}, got {value!r}")
    return v


def check_bool(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is True or False."""
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: must be True or False, got {value!r}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """A ConfigError listing ``choices`` unless ``value`` is one of them."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name}: must be one of {', '.join(choices)}, got {value!r}")


def check_weights(name: str, value: Any, unit: str) -> tuple[float, ...]:
    """Per-joint weights or limits: a number or a sequence of finite numbers > 0, as a tuple."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        value = (value,)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        out = ()
    if not out or not all(math.isfinite(v) and v > 0.0 for v in out) or isinstance(value, (str, bytes)):
        raise ConfigError(
            f"{name}: must be a number or one number per joint, each finite and > 0{unit}, got {value!r}"
        )
    return out


def c_compiler() -> str | None:
    """Path of a C compiler on PATH (gcc, else cc), or None."""
    return shutil.which("gcc") or shutil.which("cc")


def check_jit(jit: Any) -> None:
    """A ConfigError if ``jit`` is not a bool, or is True without a C compiler on PATH."""
    check_bool("jit", jit)
    if jit and c_compiler() is None:
        raise ConfigError("jit: needs a C compiler (cc/gcc) on PATH; install one or set jit=False")


def jit_options(jit: bool) -> dict[str, Any]:
    """CasADi options that JIT-compile a function with the compiler on PATH (empty without jit)."""
    if not jit:
        return {}
    compiler = c_compiler()
    if compiler is None:
        raise ConfigError("jit: needs a C compiler (cc/gcc) on PATH; install one or set jit=False")
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"compiler": compiler, "flags": ["-O2"], "verbose": False},
    }


@dataclass(frozen=True)
class PeerConfig:
    """Options every peer shares: problem (7) exactly as our MPC-NO poses it (``MpcConfig``'s fields)."""

    N: int = 18
    """Prediction horizon N [samples], N >= Nu and N >= delay + 2."""
    Nu: int = 2
    """Control horizon Nu [samples], 1 <= Nu <= N."""
    psi: tuple[float, ...] = (10.0, 10.0)
    """Diagonal of the output weight Psi, one per joint (or one for all), > 0 [1/rad^2]."""
    lam: tuple[float, ...] = (1e-4, 1e-3)
    """Diagonal of the move weight Lambda, one per joint (or one for all), > 0 [1/(N m)^2]."""
    t_ref: float | None = None
    """Internal exponential reference (38)-(39) with 0 <= T_ref < 1; None = the known future reference."""
    disturbance_model: bool = True
    """Use the constant state disturbance v(k) of (9)-(11); False sets v = 0."""
    v_smoothing: float = 0.0
    """First-order filter of v(k), v_f(k) = s v_f(k-1) + (1 - s) v(k), 0 <= s < 1; 0 = the paper's (9)."""
    delay: int = 0
    """Computational delay d: the first d predicted torques are the committed ones, 0 <= d <= N - 2."""
    du_max: tuple[float, ...] | None = None
    """Rate limits |du_i| <= du_max_i per sample, one per joint (or one for all), > 0 [N m]; None = none."""
    warm_start: bool = True
    """Start each solve from the shifted previous solution (increments moved one sample, 0 appended)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "N", check_int("N", self.N, 1))
        object.__setattr__(self, "Nu", check_int("Nu", self.Nu, 1, self.N, " (1 <= Nu <= N)"))
        object.__setattr__(self, "psi", check_weights("psi", self.psi, " [1/rad^2]"))
        object.__setattr__(self, "lam", check_weights("lam", self.lam, " [1/(N m)^2]"))
        if self.t_ref is not None:
            object.__setattr__(self, "t_ref", check_float("t_ref", self.t_ref, 0.0, 1.0, False, True))
        check_bool("disturbance_model", self.disturbance_model)
        object.__setattr__(
            self, "v_smoothing", check_float("v_smoothing", self.v_smoothing, 0.0, 1.0, False, True)
        )
        object.__setattr__(
            self, "delay", check_int("delay", self.delay, 0, self.N - 2, " samples (0 <= delay <= N - 2)")
        )
        if self.du_max is not None:
            object.__setattr__(self, "du_max", check_weights("du_max", self.du_max, " [N m]"))
        check_bool("warm_start", self.warm_start)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PeerConfig:
        """Build from a mapping; unknown keys raise a ConfigError listing the valid ones."""
        check_config_keys(cls, values)
        return cls(**values)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The option names."""
        return tuple(f.name for f in fields(cls))


def per_joint(values: tuple[float, ...] | None, n: int, field: str) -> np.ndarray | None:
    """A per-joint option as (n,): a single value is broadcast; a ConfigError for another length."""
    if values is None:
        return None
    if len(values) == 1:
        return np.full(n, values[0])
    if len(values) != n:
        raise ConfigError(f"{field}: needs 1 or n = {n} values for this robot, got {len(values)}: {values!r}")
    return np.asarray(values, dtype=float)


# -- problem (7) in CasADi -------------------------------------------------------------------------
class Formulation:
    """Problem (7) with prediction (11)-(12) as CasADi SX expressions, built once.

    In the increments ``z`` (n Nu,) [N m] and the parameters ``P``: ``Y`` predicted outputs
    (n N,) sample-major, ``residual = [sqrt(Psi)(Yref - Y); sqrt(Lam) z]`` whose squared norm is the
    cost ``f`` (7), ``U = u(k-1) + L z`` the Nu decision inputs; ``out_fn(z, P) -> (cost, Y)``.

    The solvers work on scaled variables ``w = s * z`` and the scaled cost ``c f``, with ``s``
    and ``c`` chosen once from the Gauss-Newton Hessian ``H = 2 (J' Psi J + Lam)`` at rest (x = 0,
    z = 0) so that the scaled Hessian has a unit diagonal: ``c = 1 / min_i H_ii``,
    ``s_i = sqrt(c H_ii)``. Unscaled, H spans 2e-4 to 0.2 on the EDDM, and solvers with absolute
    tolerances (IPOPT's complementarity, qrqp's) stop 1e-4 N m away from the optimum. The solution
    is the same; only what the tolerances measure changes. Attributes for the solvers: ``w``,
    ``f_w``, ``residual_w`` (``sqrt(c) residual``), ``g_w`` (= U), bounds ``lbx_w, ubx_w``
    (``-+du_max s``), ``lbg, ubg`` (``-+u_max`` tiled) and ``A_w = dU/dw`` (constant).
    """

    def __init__(self, config: PeerConfig, Tc: float, robot: Any) -> None:
        ca = import_casadi()
        n = n_joints(robot)
        N, Nu, d = config.N, config.Nu, config.delay
        self.n, self.N, self.Nu, self.d = n, N, Nu, d
        self.F = euler_step_function(robot, Tc)
        self.psi = per_joint(config.psi, n, "psi")
        self.lam = per_joint(config.lam, n, "lam")
        self.du_max = per_joint(config.du_max, n, "du_max")
        u_max = np.asarray(robot.u_max, dtype=float).reshape(-1)
        if u_max.shape != (n,) or not np.all(u_max > 0):
            raise ConfigError(
                f"u_max: the robot's torque limits must be {n} numbers > 0 [N m], got {u_max!r}"
            )
        self.u_max = u_max
        # Layout of P.
        self.sl_x = slice(0, 2 * n)
        self.sl_v = slice(2 * n, 4 * n)
        self.sl_up = slice(4 * n, 5 * n)
        self.sl_hist = slice(5 * n, 5 * n + n * d)
        self.sl_yref = slice(5 * n + n * d, 5 * n + n * d + n * N)
        self.n_p = 5 * n + n * d + n * N
        self.n_z = n * Nu
        self.z = ca.SX.sym("z", self.n_z)
        self.P = ca.SX.sym("P", self.n_p)
        self.Y, self.residual, self.f, self.U = self._expressions(self.z)
        self.out_fn = ca.Function(
            "cost_and_outputs", [self.z, self.P], [self.f, self.Y], ["z", "P"], ["cost", "Y"]
        )
        self.lbg = -np.tile(u_max, Nu)
        self.ubg = np.tile(u_max, Nu)
        dm = np.full(self.n_z, np.inf) if self.du_max is None else np.tile(self.du_max, Nu)
        self.lbx, self.ubx = -dm, dm
        # Scaling from the Gauss-Newton Hessian at rest.
        J = ca.jacobian(self.residual, self.z)
        H0 = np.asarray(
            ca.Function("H0", [self.z, self.P], [2.0 * (J.T @ J)])(np.zeros(self.n_z), np.zeros(self.n_p))
        )
        h = np.diag(H0).copy()
        if not (np.all(np.isfinite(h)) and np.all(h > 0.0)):
            raise ConfigError(
                f"robot: the Gauss-Newton Hessian at rest must be finite and positive, got diag {h!r}"
            )
        self.cost_scale = float(1.0 / h.min())
        self.scale = np.sqrt(self.cost_scale * h)
        self.w = ca.SX.sym("w", self.n_z)
        _, res_w, f_w, self.g_w = self._expressions(self.w * ca.DM(1.0 / self.scale))
        self.residual_w = math.sqrt(self.cost_scale) * res_w
        self.f_w = self.cost_scale * f_w
        self.lbx_w, self.ubx_w = self.lbx * self.scale, self.ubx * self.scale
        L = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
        self.A_w = L / self.scale[None, :]
        # Shifting the bound multipliers of w by one move: mu_w(i) <- mu_w(i + n) s(i + n) / s(i).
        self.dual_shift = self.scale[n:] / self.scale[:-n] if Nu > 1 else np.zeros(0)

    def _expressions(self, z: Any) -> tuple[Any, Any, Any, Any]:
        """(Y, residual, f, U) of prediction (11) and cost (7) for an expression ``z`` of the increments."""
        ca = import_casadi()
        n, N, Nu, d = self.n, self.N, self.Nu, self.d
        P = self.P
        x, v, up = P[self.sl_x], P[self.sl_v], P[self.sl_up]
        hist = P[self.sl_hist]
        yref = P[self.sl_yref]
        levels = []
        c = up
        for j in range(Nu):
            c = c + z[j * n : (j + 1) * n]
            levels.append(c)
        ys = []
        for p in range(N):
            u_act = hist[p * n : (p + 1) * n] if p < d else levels[min(p - d, Nu - 1)]
            x = self.F(x, u_act) + v
            ys.append(x[:n])
        Y = ca.vertcat(*ys)
        psi_t = np.tile(self.psi, N)
        lam_t = np.tile(self.lam, Nu)
        e = yref - Y
        residual = ca.vertcat(np.sqrt(psi_t) * e, np.sqrt(lam_t) * z)
        # The MPC's own cost (7), its kernel's Python source on CasADi symbols: the same sums in the same order.
        f = getattr(cost, "py_func", cost)(psi_t.tolist(), lam_t.tolist(), ca.vertsplit(e), ca.vertsplit(z))
        return Y, residual, f, ca.vertcat(*levels)

    def shift_bound_duals(self, lam_w: np.ndarray, out: np.ndarray) -> None:
        """Multipliers of the w bounds moved one move ahead (0 for the last move), into ``out``."""
        n = self.n
        out[:-n] = lam_w[n:] * self.dual_shift
        out[-n:] = 0.0

    def gauss_newton_hessian(self) -> Any:
        """``casadi.Function('nlp_hess_l', [w, P, lam_f, lam_g], [2 lam_f J'J])``, J = d residual_w / dw."""
        ca = import_casadi()
        J = ca.jacobian(self.residual_w, self.w)
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.g_w.shape[0])
        H = 2.0 * lam_f * (J.T @ J)
        return ca.Function("nlp_hess_l", [self.w, self.P, lam_f, lam_g], [H])


class BufferedFunction:
    """A dense-in, dense-out ``casadi.Function`` evaluated through its FunctionBuffer (about 2 us a call).

    Inputs and outputs live in preallocated NumPy arrays, by name: fill ``arg[name][:]``, call,
    read ``res[name]`` (overwritten by the next call; copy to keep). Converting NumPy arrays to
    CasADi matrices per call costs 10-20 us each; this avoids it.
    """

    def __init__(self, fn: Any) -> None:
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{fn.name()}: input {fn.name_in(i)} is sparse")
        self.fn = fn
        self.arg = {fn.name_in(i): np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())}
        self.res = {fn.name_out(i): np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())}
        self._buffer, self._trigger = fn.buffer()
        for i in range(fn.n_in()):
            self._buffer.set_arg(i, memoryview(self.arg[fn.name_in(i)]))
        for i in range(fn.n_out()):
            self._buffer.set_res(i, memoryview(self.res[fn.name_out(i)]))

    def __call__(self) -> dict[str, np.ndarray]:
        """Evaluate on the current inputs; returns ``res``."""
        self._trigger()
        return self.res

    def stats(self) -> dict[str, Any]:
        """The function's statistics of the last call (solvers: return_status, iter_count, success)."""
        return self._buffer.stats()


# -- the bookkeeping every peer shares ------------------------------------------------------------
def reset_inputs(x0: Any, u_prev: Any, u_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``reset``'s arguments checked: x0 as a finite state (2n,), u_prev (default 0) finite (n,) and clipped.

    An EddmError names the argument otherwise; n is ``len(u_max)``.
    """
    n = len(u_max)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (2 * n,) or not np.all(np.isfinite(x0)):
        raise EddmError(f"x0: must be a finite state [q; qd] of shape ({2 * n},), got {x0!r}")
    if u_prev is None:
        return x0, np.zeros(n)
    u = np.asarray(u_prev, dtype=float)
    if u.shape != (n,) or not np.all(np.isfinite(u)):
        raise EddmError(f"u_prev: must be a finite torque of shape ({n},) [N m], got {u_prev!r}")
    return x0, np.clip(u, -u_max, u_max)


class Solved:
    """One solver's answer at one sample: increments z (n Nu,) [N m], status, iterations, failure reason."""

    __slots__ = ("z", "status", "iterations", "failure")

    def __init__(self, z: np.ndarray, status: str, iterations: int, failure: str | None = None) -> None:
        self.z = z
        self.status = status
        self.iterations = iterations
        self.failure = failure  # why the answer must not be used (solver failure), or None


class PeerController:
    """Our MPC-NO's loop (``controllers.mpc``) around a peer's solver: v(k), history, reference, clipping.

    Subclasses build their solver in :meth:`_build` (once) and solve in :meth:`_solve`.

    Parameters
    ----------
    config : the peer's config (a :class:`PeerConfig` subclass).
    Tc : sampling period, also the Euler step of the prediction model [s].
    robot : an :class:`models.eddm.analytic.EddmAnalytic` (default: nominal) or any object with
        ``pin_model`` (pinocchio.Model), ``n``, ``u_max`` (n,) [N m] and ``fv`` (n,) [N m s].
    """

    name: ClassVar[str] = "peer"
    config_cls: ClassVar[type] = PeerConfig

    def __init__(self, config: PeerConfig | None = None, Tc: float = 0.005, robot: Any = None) -> None:
        import_casadi()
        if config is None:
            config = self.config_cls()
        if not isinstance(config, self.config_cls):
            raise ConfigError(f"config: must be a {self.config_cls.__name__}, got {type(config).__name__}")
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        if robot is None:
            from models.eddm.analytic import EddmAnalytic

            robot = EddmAnalytic()
        self.config = config
        self.robot = robot
        self.Tc = float(Tc)
        self.horizon = config.N
        self.problem = Formulation(config, self.Tc, robot)
        pr = self.problem
        self._n, self._N, self._Nu, self._d = pr.n, pr.N, pr.Nu, pr.d
        self._u_max = pr.u_max
        self._u_max_list = pr.u_max.tolist()
        self._du_max_list = None if pr.du_max is None else pr.du_max.tolist()
        self._tpow = (
            None if config.t_ref is None else (config.t_ref ** np.arange(1.0, config.N + 1.0))[:, None]
        )
        self._step_num = self._numeric_step(robot, self.Tc)
        self._out = BufferedFunction(pr.out_fn)
        self._P = self._out.arg["P"]
        self._build()
        self._warm_up()
        self.reset(np.zeros(2 * pr.n))

    @staticmethod
    def _numeric_step(robot: Any, Tc: float):
        """``f(x, u)`` of (3) on tuples: the robot's own Euler model when it has one, else CasADi's."""
        discrete = getattr(robot, "discrete", None)
        if callable(discrete):
            model = discrete(Tc)
            return model.step_tuple
        F = euler_step_function(robot, Tc)

        def step(x: tuple[float, ...], u: tuple[float, ...]) -> tuple[float, ...]:
            return tuple(np.asarray(F(x, u)).ravel().tolist())

        return step

    # -- to implement ------------------------------------------------------------------------------
    def _build(self) -> None:
        """Build the solver (once)."""
        raise NotImplementedError

    def _solve(self, P: np.ndarray, z0: np.ndarray | None) -> Solved:
        """Solve problem (7) for the parameters P from the initial guess z0 (None: cold start)."""
        raise NotImplementedError

    def _forget(self) -> None:
        """Drop any warm-start state of the solver (after reset or a fallback)."""

    def _warm_up(self) -> None:
        """Solve once at P = 0 (at rest on a zero reference), so that lazy set-up happens in __init__."""

    # -- verbs -------------------------------------------------------------------------------------
    @property
    def last_plan(self) -> np.ndarray | None:
        """Increments z (n Nu,) [N m] behind the last torque; None before a step or after a fallback."""
        return None if self._plan is None else self._plan.copy()

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Forget the past: the arm is at ``x0`` (2n,) and every earlier torque was ``u_prev`` (n,) [N m].

        ``u_prev`` (default 0) is clipped to the torque limits and fills the torque history; v(0) = 0.
        """
        n = self._n
        _, u = reset_inputs(x0, u_prev, self._u_max)
        self._hist = [tuple(u.tolist())] * (self._d + 1)
        self._x_prev: tuple[float, ...] | None = None
        self._v_filtered = np.zeros(2 * n)  # v_f(k-1) of the v_smoothing filter
        self._plan: np.ndarray | None = None
        self._forget()

    def parameters(self, x: np.ndarray, ref: Reference) -> np.ndarray:
        """The parameter vector P for a step at state ``x`` (2n,) with reference window ``ref``.

        Computes v(k) (9) from the previous sample (filtered by ``v_smoothing``); does not advance
        the controller. Returns an internal buffer (copy it to keep it).
        """
        n, N, d = self._n, self._N, self._d
        xs = tuple(x.tolist()) if type(x) is np.ndarray else tuple(float(a) for a in x)
        if len(xs) != 2 * n:
            raise EddmError(f"x: must be a state [q; qd] of shape ({2 * n},), got {x!r}")
        q = ref.q
        if len(q) <= N:
            raise EddmError(
                f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q)}"
            )
        hist = self._hist
        P = self._P
        pr = self.problem
        P[pr.sl_x] = xs
        if self._x_prev is not None and self.config.disturbance_model:
            f = self._step_num(self._x_prev, hist[0])  # the torque that acted over [k-1, k)
            P[pr.sl_v] = np.subtract(xs, f)
            s = self.config.v_smoothing
            if s:
                P[pr.sl_v] = s * self._v_filtered + (1.0 - s) * P[pr.sl_v]
        else:
            P[pr.sl_v] = 0.0
        P[pr.sl_up] = hist[-1]
        for p in range(d):
            P[pr.sl_hist.start + p * n : pr.sl_hist.start + (p + 1) * n] = hist[p + 1]
        if self._tpow is None:
            P[pr.sl_yref] = np.asarray(q[1 : N + 1], dtype=float).ravel()
        else:
            r0 = np.asarray(q[0], dtype=float)
            P[pr.sl_yref] = (r0 + self._tpow * (np.asarray(xs[:n]) - r0)).ravel()
        return P

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k)`` (2n,) and the reference window (rows k..k+N) -> torque u(k) [N m]."""
        t0 = _now()
        P = self.parameters(x, ref)
        xs = tuple(P[self.problem.sl_x].tolist())
        if self._x_prev is not None and self.config.v_smoothing:
            self._v_filtered = P[self.problem.sl_v].copy()
        n = self._n
        up = self._hist[-1]
        z0 = None
        if self.config.warm_start and self._plan is not None:
            z0 = np.concatenate([self._plan[n:], np.zeros(n)])
        t1 = _now()
        fallback = None
        try:
            res = self._solve(P, z0)
            if res.failure is not None:
                fallback = f"hold u(k-1): {self.name} failed ({res.failure})"
            elif not np.all(np.isfinite(res.z)):
                fallback = f"hold u(k-1): {self.name} returned a non-finite torque"
            else:
                violation = self._violation(up, res.z.tolist())
                if violation > FEASIBILITY_TOL:
                    fallback = (
                        f"hold u(k-1): {self.name} returned an infeasible answer "
                        f"(status {res.status}, limits violated by {violation:.3g} N m)"
                    )
        except Exception as exc:  # any solver failure must fall back, never stop the loop
            res = None
            fallback = f"hold u(k-1): {self.name} failed ({type(exc).__name__}: {exc})"
        t2 = _now()
        if fallback is None:
            z = res.z
            out = self._out
            out.arg["z"][:] = z
            out()
            cost = float(out.res["cost"][0])
            predicted = out.res["Y"].reshape(self._N, n).copy()
            zl = z.tolist()
            u = [min(max(up[j] + zl[j], -lim), lim) for j, lim in enumerate(self._u_max_list)]
            status, iterations, active = res.status, res.iterations, self._active(up, zl)
            self._plan = z
        else:
            u = list(up)
            cost, predicted, active = math.nan, None, ()
            status = "hold"
            iterations = 0 if res is None else res.iterations
            self._plan = None
            self._forget()
        self._hist.append(tuple(u))
        del self._hist[0]
        self._x_prev = xs
        diag = Diagnostics(
            status, iterations, active, (t1 - t0) * 1e-3, 0.0, (t2 - t1) * 1e-3, predicted, fallback, cost
        )
        return StepResult(np.array(u), diag)

    def adopt_torque(self, u: np.ndarray) -> None:
        """Replace the torque just computed (the newest entry of the history) by ``u`` (n,) [N m].

        For lockstep comparisons: the next sample then sees the same u(k-1), committed torques
        and v(k) as the controller whose torque was adopted, so that both solve the same problem.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (self._n,) or not np.all(np.isfinite(u)):
            raise EddmError(f"u: must be a finite torque of shape ({self._n},) [N m], got {u!r}")
        self._hist[-1] = tuple(u.tolist())

    def _violation(self, up: tuple[float, ...], z: list[float]) -> float:
        """Largest violation of the torque and rate limits by the increments z [N m] (0 if feasible)."""
        n = self._n
        umax = self._u_max_list
        dm = self._du_max_list
        level = list(up)
        worst = 0.0
        for i in range(self._Nu):
            for j in range(n):
                dz = z[i * n + j]
                level[j] += dz
                worst = max(worst, abs(level[j]) - umax[j])
                if dm is not None:
                    worst = max(worst, abs(dz) - dm[j])
        return worst

    def _active(self, up: list[float], z: list[float]) -> tuple[str, ...]:
        """Names of the torque and rate limits active (within 1e-7 relative) at the increments z.

        Scalar Python on lists (NumPy calls on arrays this small cost more than the arithmetic).
        """
        n = self._n
        umax = self._u_max_list
        dm = self._du_max_list
        hi = [False] * n
        lo = [False] * n
        rate = [False] * n
        level = list(up)
        for i in range(self._Nu):
            for j in range(n):
                dz = z[i * n + j]
                level[j] += dz
                tol = 1e-7 * (1.0 + umax[j])
                if level[j] >= umax[j] - tol:
                    hi[j] = True
                elif level[j] <= -umax[j] + tol:
                    lo[j] = True
                if dm is not None and abs(dz) >= dm[j] - 1e-7 * (1.0 + dm[j]):
                    rate[j] = True
        names = []
        for j in range(n):
            if hi[j]:
                names.append(f"u_max[{j}]")
            if lo[j]:
                names.append(f"u_min[{j}]")
        names += [f"du[{j}]" for j in range(n) if rate[j]]
        return tuple(names)
