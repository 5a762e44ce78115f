"""The MPC problem: its constant layout (weights, limits, QP structure) and one sample's data.

Decision variables are the control increments ``dU = [du(k|k); ...; du(k+Nu-1|k)]`` [N m] of
(16), so ``u(k+p|k) = u(k-1) + sum_{j<=p} du(k+j|k)`` and inputs beyond ``Nu`` are held.
Stacked trajectories over the horizon are flat, sample-major:
``Y = [y_1(k+1), ..., y_n(k+1), y_1(k+2), ...]`` (nN,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.mpc.config import MpcConfig
from controllers.qp import QpSolveError, make_backend
from models.validation import per_joint

_INF = math.inf
ANSWER_TOL = 1e-6
"""A QP answer may violate a bound or constraint by at most this, relative to 1 + |bound| [N m or rad]."""
ANSWER_RTOL = 1e-7
"""A QP answer's objective may exceed that of holding u(k-1) by at most this, relative."""


class Layout:
    """What every sample's problem shares: sizes, weights, limits and the QP structure (built once).

    QP variables are ``[dU (n Nu); eps (n if soft output limits)]``.

    Parameters
    ----------
    config : MpcConfig.
    n : number of joints (outputs and inputs).
    u_max : torque limits [N m], (n,).
    """

    def __init__(
        self, config: MpcConfig, n: int, u_max: np.ndarray, kernel: str = "python", interior_qp: bool = True
    ) -> None:
        cfg = config
        self.compiled = kernel == "compiled"
        """Whether the answer check, merit and active set run as compiled kernels (the same arithmetic)."""
        self.interior_qp = interior_qp
        """Whether a compiled proxsuite backend may answer with a strictly feasible unconstrained minimiser
        without calling ProxQP (:meth:`controllers.qp.ProxsuiteDense._interior`)."""
        N, Nu, d = cfg.N, cfg.Nu, cfg.delay
        self.config = cfg
        self.n, self.N, self.Nu, self.d = n, N, Nu, d
        nv = n * Nu
        self.nv = nv
        self.psi_j = per_joint(cfg.psi, n, "psi")
        self.lam_j = per_joint(cfg.lam, n, "lam")
        self.psi = np.tile(np.asarray(self.psi_j), N)
        self.lam = np.tile(np.asarray(self.lam_j), Nu)
        self.Lam = np.diag(self.lam)
        self.psi_col = self.psi[:, None]
        self.umax = tuple(float(v) for v in u_max)
        self.umax_t = np.tile(np.asarray(self.umax), Nu)
        self._umin_t = -self.umax_t
        self.du_max = per_joint(cfg.du_max, n, "du_max")
        self.du_t = np.tile(np.asarray(self.du_max), Nu) if self.du_max is not None else np.full(nv, _INF)
        self.L = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
        self.tpow = None if cfg.t_ref is None else (cfg.t_ref ** np.arange(1.0, N + 1.0))[:, None]
        self._build_qp_layout()
        self._qp = None
        if self.compiled:
            from models.fast import mpc as _fm
            from models.fast import qp as _fq

            self._fm, self._fq = _fm, _fq
            self._inf = np.full(n, _INF)
            self._du_j = np.asarray(self.du_max if self.du_max is not None else self._inf, dtype=float)
            self._umax_j = np.asarray(self.umax, dtype=float)
            self._ymax_j = self.ymax_t[:n].copy() if self.ymax_t is not None else self._inf
            self._ymin_j = self.ymin_t[:n].copy() if self.ymin_t is not None else -self._inf
            self._codes = np.zeros(5 * n, dtype=np.int64)
            self._chk = np.zeros(2)
            self._names: dict[tuple[int, ...], tuple[str, ...]] = {(): ()}
            nv = self.nv
            self._rows_max = nv if self.ymax_t is not None else -1
            self._rows_min = (nv + n * N * (self.ymax_t is not None)) if self.ymin_t is not None else -1
            self._b = np.zeros(nv)

    def _build_qp_layout(self) -> None:
        cfg, N, nv, n = self.config, self.N, self.nv, self.n
        y_min = per_joint(cfg.y_min, n, "y_min")
        y_max = per_joint(cfg.y_max, n, "y_max")
        self.soft = y_min is not None or y_max is not None
        ns = n if self.soft else 0
        nq = nv + ns
        n_in = nv + n * N * ((y_max is not None) + (y_min is not None))
        self.qp_n, self.qp_n_in = nq, n_in
        self.Hqp = np.zeros((nq, nq))
        self.gqp = np.zeros(nq)
        self.Cqp = np.zeros((n_in, nq))
        self.Cqp[:nv, :nv] = self.L
        self.lqp = np.full(n_in, -_INF)
        self.uqp = np.full(n_in, _INF)
        self.lb = np.concatenate([-self.du_t, np.zeros(ns)])
        self.ub = np.concatenate([self.du_t, np.full(ns, _INF)])
        self._boxed = bool(np.isfinite(self.lb).any() or np.isfinite(self.ub).any())
        """Whether the QP has a finite box bound (else projecting an answer onto the box is a no-op)."""
        self._lb_tol = self.lb - ANSWER_TOL * (1.0 + np.abs(self.lb))
        self._ub_tol = self.ub + ANSWER_TOL * (1.0 + np.abs(self.ub))
        # Constraint tolerances, fixed per row: torque rows are at most 2 u_max in size, output rows a
        # few rad (limits minus predictions).
        c_tol = np.full(n_in, ANSWER_TOL * 11.0)
        c_tol[:nv] = ANSWER_TOL * (1.0 + 2.0 * self.umax_t)
        self._c_tol = c_tol
        self.up_t_buf = np.zeros(nv)
        """u(k-1) tiled over the control horizon, refreshed by each StepProblem (n Nu,) [N m]."""
        rho = cfg.slack_penalty
        E = np.tile(np.eye(n), (N, 1))  # joint j's slack relaxes joint j's rows
        r = nv
        self.ymax_t = self.ymin_t = None
        if ns:
            # Cost / 2 in the QP's 1/2 x'Hx + g'x form: slack block rho I and linear rho / 2.
            self.Hqp[nv:, nv:] = rho * np.eye(n)
            self.gqp[nv:] = 0.5 * rho
        if y_max is not None:
            self.Cqp[r : r + n * N, nv:] = -E
            self.ymax_t = np.tile(np.asarray(y_max), N)
            r += n * N
        if y_min is not None:
            self.Cqp[r : r + n * N, nv:] = E
            self.ymin_t = np.tile(np.asarray(y_min), N)

    def qp_backend(self):  # noqa: ANN201 - a controllers.qp backend
        """The QP backend, allocated on first use and kept warm."""
        if self._qp is None:
            cfg = self.config
            self._qp = make_backend(
                cfg.solver, self.qp_n, self.qp_n_in, cfg.qp_eps_abs, self.compiled, self.interior_qp
            )
        return self._qp

    def reset(self) -> None:
        """Forget the QP's warm start."""
        if self._qp is not None:
            self._qp.reset()

    # -- shared evaluations ------------------------------------------------------------------------
    def active(self, up_t: np.ndarray, dU: np.ndarray, Y: np.ndarray) -> tuple[str, ...]:
        """Names of the constraints of (7)/(23) active (within 1e-7 relative) at a plan and its outputs."""
        n = self.n
        if self.compiled:
            codes = self._codes
            na = self._fm.active_lim(
                self._umax_j, self._du_j, self.du_max is not None, self._ymax_j, self._ymin_j,
                self.ymax_t is not None, self.ymin_t is not None, self.Nu, up_t[:n], _f64(dU), _f64(Y), codes,
            )  # fmt: skip
            key = tuple(codes[:na].tolist())
            names = self._names.get(key)
            if names is None:
                kinds = self._fm.ACTIVE_KINDS
                names = self._names[key] = tuple(f"{kinds[c // n]}[{c % n}]" for c in key)
            return names
        U = up_t + self.L @ dU
        umax = self.umax_t
        tol_u = 1e-7 * (1.0 + umax)
        names: list[str] = []
        if (np.abs(U) >= umax - tol_u).any():
            for j in range(n):
                if (U[j::n] >= umax[j] - tol_u[j]).any():
                    names.append(f"u_max[{j}]")
                if (U[j::n] <= -umax[j] + tol_u[j]).any():
                    names.append(f"u_min[{j}]")
        if self.du_max is not None:
            du_t = self.du_t
            tol_du = 1e-7 * (1.0 + du_t)
            if (np.abs(dU) >= du_t - tol_du).any():
                for j in range(n):
                    if (np.abs(dU[j::n]) >= du_t[j] - tol_du[j]).any():
                        names.append(f"du[{j}]")
        for label, lim, sign in (("y_max", self.ymax_t, 1.0), ("y_min", self.ymin_t, -1.0)):
            if lim is not None:
                gap = sign * (Y - lim)  # >= 0 at or beyond the limit
                tol_y = 1e-7 * (1.0 + np.abs(lim))
                for j in range(n):
                    if (gap[j::n] >= -tol_y[j]).any():
                        names.append(f"{label}[{j}]")
        return tuple(names)

    def merit(self, Yref: np.ndarray, Y: np.ndarray, z: np.ndarray) -> float:
        """Cost (7) (with (38) if t_ref) plus the soft-limit penalty rho (sum(eps) + sum(eps^2))."""
        # The same numpy arithmetic on both paths: MPC-NO's line search compares merits that differ
        # by rounding near convergence, so a compiled merit (another summation order) would change
        # its iterates within the SQP tolerance.
        r = Yref - Y
        phi = float(r @ (self.psi * r) + z @ (self.lam * z))
        if self.soft:
            n = self.n
            for lim, sign in ((self.ymax_t, 1.0), (self.ymin_t, -1.0)):
                if lim is not None:
                    gap = sign * (Y - lim)
                    for j in range(n):
                        viol = max(0.0, float(np.max(gap[j::n])))
                        phi += self.config.slack_penalty * (viol + viol * viol)
        return phi

    def feasible(self, up_t: np.ndarray, z: np.ndarray) -> bool:
        """Whether increments z satisfy the hard torque and rate limits (1e-9 slack)."""
        U = up_t + self.L @ z
        return bool(np.all(np.abs(U) <= self.umax_t + 1e-9) and np.all(np.abs(z) <= self.du_t + 1e-9))

    def qp_solve(self, up_t: np.ndarray, G: np.ndarray, b: np.ndarray, M: np.ndarray, Y0: np.ndarray):  # noqa: ANN201
        """Solve min dU'G dU - 2 b'dU (+ slack penalty) under the constraints of (23) around Y0.

        Returns ``(dU (n Nu,), eps (n,) or None, QpSolution)``. On the compiled path the QP's data
        are filled by one kernel (:func:`models.fast.mpc.qp_data`: the same copies and differences).
        """
        nv = self.nv
        H, g, lo, hi, C = self.Hqp, self.gqp, self.lqp, self.uqp, self.Cqp
        if self.compiled:
            self._fm.qp_data(
                _f64(G), _f64(b), up_t[: self.n], self._umax_j, _f64(M), _f64(Y0), self._ymax_j, self._ymin_j,
                self._rows_max, self._rows_min, H, g, C, lo, hi,
            )  # fmt: skip
        else:
            H[:nv, :nv] = G
            g[:nv] = -b
            np.subtract(self._umin_t, up_t, out=lo[:nv])
            np.subtract(self.umax_t, up_t, out=hi[:nv])
            if self.soft:
                r = nv
                nN = self.n * self.N
                if self.ymax_t is not None:
                    C[r : r + nN, :nv] = M
                    np.subtract(self.ymax_t, Y0, out=hi[r : r + nN])
                    r += nN
                if self.ymin_t is not None:
                    C[r : r + nN, :nv] = M
                    np.subtract(self.ymin_t, Y0, out=lo[r : r + nN])
        sol = self.qp_backend().solve(H, g, C, lo, hi, self.lb, self.ub)
        x = sol.x
        self.check_answer(x, H, g, C, lo, hi)
        # An accepted answer is within ANSWER_TOL of its box; project it onto the box exactly, so that a
        # rate limit holds to the last bit even after a loose-tolerance retry of the solver.
        if self._boxed:
            np.clip(x, self.lb, self.ub, out=x)
        return x[:nv], (x[nv:] if self.soft else None), sol

    def qp_solve_npl(  # noqa: ANN201
        self, up_t: np.ndarray, G: np.ndarray, MtPsi: np.ndarray, e: np.ndarray, M: np.ndarray, Y0: np.ndarray
    ):
        """:meth:`qp_solve` with ``b = M' Psi e`` (on the compiled path by the fused EDDM step's kernel
        :func:`models.fast.mpc.npl_gradient`)."""
        if not self.compiled:
            return self.qp_solve(up_t, G, MtPsi @ e, M, Y0)
        b = self._b
        self._fm.npl_gradient(MtPsi, _f64(e), b)
        return self.qp_solve(up_t, G, b, M, Y0)

    def check_answer(
        self, x: np.ndarray, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> None:
        """Raise QpSolveError unless ``x`` is finite, within its bounds and constraints (to ANSWER_TOL,
        relative to 1 + |bound|) and no worse than the feasible point dU = 0 (u = u(k-1), with the
        smallest slacks) by more than ANSWER_RTOL of the objective.
        """
        if self.compiled and x.shape == self.lb.shape:
            self._check_compiled(_f64(x), H, g, C, lo, hi)
            return
        if x.shape != self.lb.shape or not np.isfinite(x).all():
            raise QpSolveError(f"the QP answer is not finite (or has shape {x.shape})")
        over = max((self._lb_tol - x).max(), (x - self._ub_tol).max())
        if over > 0.0:
            raise QpSolveError(f"the QP answer violates its bounds by {max((self.lb - x).max(), (x - self.ub).max()):.3g}")
        Cx = C @ x
        c_tol = self._c_tol
        over = max((lo - c_tol - Cx).max(), (Cx - hi - c_tol).max())
        if over > 0.0:
            raise QpSolveError(f"the QP answer violates its constraints by {max((lo - Cx).max(), (Cx - hi).max()):.3g}")
        f = 0.5 * float(x @ (H @ x)) + float(g @ x)
        f0 = 0.0
        if self.soft:
            z0 = np.zeros_like(x)
            nv, nN, n = self.nv, self.n * self.N, self.n
            need = np.zeros(n)
            r = nv
            if self.ymax_t is not None:
                need = np.maximum(need, (-hi[r : r + nN]).reshape(self.N, n).max(axis=0))
                r += nN
            if self.ymin_t is not None:
                need = np.maximum(need, lo[r : r + nN].reshape(self.N, n).max(axis=0))
            z0[nv:] = need
            f0 = 0.5 * float(z0 @ (H @ z0)) + float(g @ z0)
        if f > f0 + ANSWER_RTOL * (abs(f0) + abs(f)) + 1e-15:
            raise QpSolveError(f"the QP answer (objective {f:.6g}) is worse than holding u(k-1) ({f0:.6g})")


    def _check_compiled(
        self, x: np.ndarray, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> None:
        """check_answer's arithmetic as a kernel (models.fast.qp.check_answer), the same messages."""
        chk = self._chk
        code = self._fq.check_answer(
            x, H, g, C, lo, hi, self.lb, self.ub, self._lb_tol, self._ub_tol, self._c_tol,
            self._rows_max, self._rows_min, self.nv, self.N, self.n, chk,
        )  # fmt: skip
        if code == 0:
            return
        if code == 1:
            raise QpSolveError(f"the QP answer is not finite (or has shape {x.shape})")
        if code == 2:
            raise QpSolveError(f"the QP answer violates its bounds by {chk[0]:.3g}")
        if code == 3:
            raise QpSolveError(f"the QP answer violates its constraints by {chk[0]:.3g}")
        raise QpSolveError(
            f"the QP answer (objective {chk[0]:.6g}) is worse than holding u(k-1) ({chk[1]:.6g})"
        )


def _f64(a: np.ndarray) -> np.ndarray:
    """``a`` as a contiguous float64 array (no copy when it is one)."""
    if a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


class StepProblem:
    """One sample's problem: the measured state, v(k), the torque history and the reference.

    The free trajectory ``Y0`` and the error ``e = Yref - Y0`` are filled by
    :meth:`controllers.mpc.prediction.Prediction.free` when an optimiser needs them.
    """

    __slots__ = ("k", "xs", "v", "up", "_up_t", "_buf", "committed", "Yref", "Y0", "e", "hist")

    def __init__(
        self,
        k: int,
        xs: tuple[float, ...],
        v: tuple[float, ...],
        up: tuple[float, ...],
        committed: list[tuple[float, ...]],
        Yref: np.ndarray,
        up_t_buf: np.ndarray,
    ) -> None:
        self.k = k
        """Sample index since reset."""
        self.xs = xs
        """Measured state x(k) (2n,)."""
        self.v = v
        """Constant state disturbance v(k) of (9) (2n,)."""
        self.up = up
        """u(k-1), the last computed torque (the reference of the increments) [N m] (n,)."""
        self._up_t: np.ndarray | None = None
        self._buf = up_t_buf
        self.committed = committed
        """Torque history: [acted over [k-1, k), committed for [k, k+1), ..., u(k-1)] (d + 1 rows)."""
        self.Yref = Yref
        """Reference (or internal reference (39)) over the horizon [rad] (nN,)."""
        self.Y0: np.ndarray | None = None
        self.e: np.ndarray | None = None
        self.hist: np.ndarray | None = None
        """``committed`` as an array (d + 1, n), when the compiled path built this problem."""

    @property
    def up_t(self) -> np.ndarray:
        """u(k-1) tiled over the control horizon [N m] (n Nu,)."""
        if self._up_t is None:
            buf = self._buf
            up = self.up
            n = len(up)
            for j in range(n):
                buf[j::n] = up[j]
            self._up_t = buf
        return self._up_t


@dataclass(slots=True)
class Solution:
    """One optimiser's answer at one sample."""

    u: tuple[float, ...]
    """Torque u(k|k) [N m] (n,)."""
    plan: np.ndarray | None
    """Increments dU behind u (n Nu,); MPC-NPLa plans only the first move; None for a hold."""
    predicted: np.ndarray | None
    """Predicted outputs (nN,) [rad]."""
    status: str
    iterations: int
    active: tuple[str, ...]
    cost: float
    note: str | None = None
    """What the QP backend had to do beyond a normal solve, or None."""
