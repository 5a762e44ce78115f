"""The Python QP backends: proxsuite's dense API (kept warm, its answers polished), DAQP, any qpsolvers
solver, and the compiled Goldfarb-Idnani solver behind the same interface.

The problem is that of :mod:`controllers.qp.base`. Before solving, the problem is Jacobi-scaled, ``x = D xs`` with
``D = diag(H)^-1/2``, so that the scaled Hessian has a unit diagonal: the MPC Hessians of this
project have entries of order 1e-4 (torques in [N m]) and an absolute dual-residual tolerance
would otherwise leave the solution uncertain by ``eps / lambda_min(H)``.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.qp import kernels
from controllers.qp.base import (
    DAQP,
    GOLDFARB_IDNANI,
    PROXSUITE,
    QpSolution,
    QpSolveError,
    check_solver,
    installed_solvers,
)  # fmt: skip
from models.errors import ConfigError

DAQP_INF = 1e30
"""DAQP's infinity: bounds at or beyond it are inactive."""
RETRY_EPS_ABS = 1e-9
"""Tolerance of ProxsuiteDense's one cold retry after an unsolved warm-started attempt."""
MAX_ITER_IN = 20
"""ProxQP inner iterations per outer one (normal MPC solves need 1-3): bounds a stalled solve's time."""


def _lapack_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` for a float64 matrix and vector: the same LAPACK call (the same bits)
    without numpy's argument checks, about 2 us less. Raises LinAlgError for a singular ``A``."""
    if _SOLVE1 is None:  # pragma: no cover - numpy without the gufunc: its public solve
        return np.linalg.solve(A, b)
    with np.errstate(invalid="raise", over="ignore", divide="ignore", under="ignore"):
        try:
            return _SOLVE1(A, b, signature="dd->d")
        except FloatingPointError:  # LAPACK's info > 0 (numpy's solve raises LinAlgError then)
            raise np.linalg.LinAlgError("Singular matrix") from None


try:  # numpy's own gufunc behind np.linalg.solve for a vector right-hand side
    from numpy.linalg import _umath_linalg

    _SOLVE1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover
    _SOLVE1 = None


def _within(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """``np.abs(a - b).max() <= tol`` for short vectors (NaN gives False, as there)."""
    return all(abs(v) <= tol for v in (a - b).tolist())


POLISH_TOL = 1e-7
"""A polished point may move at most this far from ProxQP's (in the scaled variables)."""
FEASIBLE_TOL = 1e-9
"""With no active bound, the polished point is the exact unconstrained minimiser; it is kept even
when it lies more than POLISH_TOL from ProxQP's answer if it meets every bound b within
FEASIBLE_TOL (1 + |b|): on an ill-conditioned Hessian (the Kinova Gen3's, cond(M) 6e3) ProxQP's
stopping test leaves its answer 1e-7 to 1e-6 from the optimum, and refusing the exact point passed
that alignment-dependent answer on (190 of one Gen3 MPC-NO run's 1274 QPs)."""
ACTIVE_TOL = 1e-7
"""A row (or box bound) is in the polish's active set when its multiplier is nonzero and ProxQP's
point meets that bound b within ACTIVE_TOL (1 + |b|) (scaled variables; ProxQP stops at 1e-11)."""




def polish(
    H: np.ndarray, g: np.ndarray, C: np.ndarray, l: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
    x: np.ndarray, z: np.ndarray, zt: np.ndarray | None = None, K: np.ndarray | None = None,
    rhs: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """The exact solution on ProxQP's active set, or ``x`` itself if that set does not check out.

    ProxQP's iterates carry rounding that depends on where its buffers happen to be aligned in
    memory, so the same problem gave answers differing in the last bits from one process to the
    next. Solving the equality-constrained KKT system on the active set read off the multipliers
    ``z`` (general rows first, then the box, as ProxQP orders them; z > 0 at an upper, z < 0 at a
    lower bound) gives a point that depends only on the problem and that set: runs are then
    bit-for-bit repeatable. Rows whose multiplier points at an infinite bound, or at a bound that
    ``x`` does not meet within ACTIVE_TOL (ProxQP leaves small multipliers on inactive rows), are left
    out of the set (:func:`controllers.qp.kernels.tight_multipliers`). The polished point is kept if it
    stays within POLISH_TOL of ``x``, or, with no active bound (then it is the exact unconstrained
    minimiser), if it meets every bound within FEASIBLE_TOL. ``zt``, ``K``, ``rhs``: buffers.
    """
    n, n_in = len(x), len(l)
    zt = np.empty(n_in + n) if zt is None else zt
    K = np.empty((2 * n + n_in, 2 * n + n_in)) if K is None else K
    rhs = np.empty(2 * n + n_in) if rhs is None else rhs
    kernels.tight_multipliers(C, l, u, lb, ub, x, z, ACTIVE_TOL, zt)
    m = kernels.polish_system(H, g, C, l, u, lb, ub, zt, K, rhs)
    if m < 0:
        return x
    try:
        xp = _lapack_solve(K[:m, :m], rhs[:m])[:n]
    except np.linalg.LinAlgError:
        return x
    if _within(xp, x, POLISH_TOL):
        return xp
    if m == n and kernels.strictly_inside(C, l, u, lb, ub, xp, -FEASIBLE_TOL):
        return xp
    return x


class ProxsuiteDense:
    """proxsuite's dense ProxQP, allocated once and warm-started from its previous result.

    Parameters
    ----------
    n : number of variables.
    n_in : number of two-sided inequality rows of C.
    eps_abs : absolute stopping tolerance of the scaled problem (primal, dual and duality gap).
    max_iter : iteration cap of ProxQP.
    """

    name = PROXSUITE

    def __init__(self, n: int, n_in: int, eps_abs: float = 1e-11, max_iter: int = 50) -> None:
        from proxsuite import proxqp

        self._proxqp = proxqp
        # The scaling and the polish's KKT system are kernels (controllers.qp.kernels), into buffers kept here.
        self._buf = (np.empty(n), np.empty((n, n)), np.empty(n), np.empty((n_in, n)), np.empty(n), np.empty(n))
        self._K = np.empty((2 * n + n_in, 2 * n + n_in))
        self._rhs = np.empty(2 * n + n_in)
        self._zt = np.empty(n_in + n)  # the multipliers of the bounds ProxQP's answer meets
        self.n, self.n_in = n, n_in
        self._eps_abs, self._max_iter = eps_abs, max_iter
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self._qp = self._allocate(eps_abs, max_iter)
        self._initialised = False

    def _allocate(self, eps_abs: float, max_iter: int):  # noqa: ANN202 - a proxqp.dense.QP
        proxqp = self._proxqp
        qp = proxqp.dense.QP(self.n, 0, self.n_in, True)
        s = qp.settings
        s.eps_abs = eps_abs
        s.eps_rel = 0.0
        # The default stopping test ignores the duality gap; one problem came back "solved" 1.5e-2
        # from its optimum without this (proxsuite 0.8.0).
        s.check_duality_gap = True
        s.eps_duality_gap_abs = eps_abs
        s.eps_duality_gap_rel = 0.0
        s.max_iter = max_iter  # outer (augmented Lagrangian) iterations
        s.max_iter_in = MAX_ITER_IN  # inner iterations per outer one: bounds the worst-case time
        # The MPC QPs are feasible (dU = 0 meets the hard limits, slacks relax the soft ones) and
        # bounded (H > 0) by construction, so an infeasibility verdict is a false alarm: with the
        # default 1e-4 thresholds proxsuite 0.8.0 declared a soft-constrained MPC QP primal
        # infeasible that daqp and quadprog solved. Keep the tests but make them unreachable.
        s.eps_primal_inf = 1e-14
        s.eps_dual_inf = 1e-14
        s.verbose = False
        # Cold solves start from the equality-constrained guess: from the all-zero start (what
        # WARM_START_WITH_PREVIOUS_RESULT means on a fresh object) proxsuite 0.8.0 declared a
        # feasible soft-constrained MPC QP primal infeasible even with the thresholds above.
        s.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        return qp

    def _polish(self, H, g, C, l, u, lb, ub, x, z):  # noqa: ANN001, ANN202
        """:func:`polish` into this backend's buffers."""
        return polish(H, g, C, l, u, lb, ub, x, z, self._zt, self._K, self._rhs)

    def reset(self) -> None:
        """Forget the warm start (a fresh problem object: init() alone keeps the previous result)."""
        self._qp = self._allocate(self._eps_abs, self._max_iter)
        self._initialised = False

    def solve(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        l: np.ndarray,
        u: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QpSolution:
        """Solve the scaled problem; ``update()`` + warm start after the first call.

        If ProxQP stops unsolved on finite data (degenerate problems, e.g. a near-zero-width output
        band, can stall its augmented Lagrangian at 1e-11), the problem is solved once more from a
        cold start at the looser ``RETRY_EPS_ABS``, then by daqp (an exact active-set method) if it
        is installed; the answer's ``note`` says so. Otherwise a QpSolveError is raised.
        """
        d, Hs, gs, Cs, lbs, ubs = self._buf
        kernels.scale(H, g, C, lb, ub, d, Hs, gs, Cs, lbs, ubs)
        qp = self._qp
        if self._initialised:
            qp.update(H=Hs, g=gs, C=Cs, l=l, u=u, l_box=lbs, u_box=ubs)
            qp.solve()
        else:
            # Solve right after init(), then switch to warm starts: with WARM_START_WITH_PREVIOUS_RESULT,
            # update() before the first solve() segfaulted in proxsuite 0.8.0.
            qp.init(Hs, gs, None, None, Cs, l, u, lbs, ubs)
            qp.solve()
            qp.settings.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._initialised = True
        info = qp.results.info
        status = info.status
        if status == self._solved:
            x = self._polish(Hs, gs, Cs, l, u, lbs, ubs, qp.results.x, qp.results.z) * d
            if np.isfinite(x).all():
                return QpSolution(x, status.name, int(info.iter))
        self.reset()  # a failed solve must not seed the next warm start
        first = f"proxsuite {status.name}"
        data = (Hs, gs, Cs)
        if not all(np.isfinite(a).all() for a in data) or np.isnan(l).any() or np.isnan(u).any():
            raise QpSolveError(f"{first}: non-finite QP data")
        retry = self._allocate(max(self._eps_abs, RETRY_EPS_ABS), 2 * self._max_iter)
        retry.init(Hs, gs, None, None, Cs, l, u, lbs, ubs)
        retry.solve()
        rinfo = retry.results.info
        iters = int(info.iter + rinfo.iter)
        if rinfo.status == self._solved:
            # Polished like a first solve: at the looser tolerance the answer can sit 1e-9 outside a
            # bound, which the exact solution on its active set does not (nor varies between processes).
            x = self._polish(Hs, gs, Cs, l, u, lbs, ubs, retry.results.x, retry.results.z) * d
        else:
            x = retry.results.x * d
        if rinfo.status == self._solved and np.isfinite(x).all():
            return QpSolution(x, rinfo.status.name, iters, f"{first}; solved again at eps {RETRY_EPS_ABS:g}")
        second = f"{first}, then {rinfo.status.name} at eps {RETRY_EPS_ABS:g}"
        if "daqp" not in installed_solvers():
            raise QpSolveError(second)
        sol = QpsolversBackend("daqp").solve(H, g, C, l, u, lb, ub)
        return QpSolution(sol.x, "found", iters, f"{second}; solved by daqp")


class QpsolversBackend:
    """Any solver of qpsolvers (daqp, quadprog, osqp, proxqp, ...), called afresh each time.

    Two-sided rows of ``C`` become one-sided rows of ``G x <= h``; infinite bounds are dropped.
    """

    def __init__(self, name: str, eps_abs: float = 1e-11) -> None:
        import qpsolvers

        check_solver(name)
        if name == PROXSUITE:
            raise ConfigError("solver: use ProxsuiteDense for 'proxsuite'")
        self.name = name
        self._qpsolvers = qpsolvers
        self._kwargs: dict[str, object] = {}
        if name == "daqp":
            self._kwargs = {"primal_tol": 1e-12}  # the default 1e-6 left MPC output limits 2e-7 rad off
        elif name == "osqp":
            self._kwargs = {"eps_abs": eps_abs, "eps_rel": 0.0, "polish": True, "max_iter": 100000}
        elif name in ("proxqp", "piqp", "clarabel"):
            self._kwargs = {"eps_abs": eps_abs, "eps_rel": 0.0}

    def reset(self) -> None:
        """Nothing is kept between calls."""

    def solve(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        l: np.ndarray,
        u: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QpSolution:
        """Solve the scaled problem with the named qpsolvers backend."""
        d = 1.0 / np.sqrt(np.diagonal(H))
        Hs = H * d[:, None] * d
        return self._solve_scaled(H, g, C, l, u, lb, ub, d, Hs)

    def _solve_scaled(
        self, H: np.ndarray, g: np.ndarray, C: np.ndarray, l: np.ndarray, u: np.ndarray, lb: np.ndarray,
        ub: np.ndarray, d: np.ndarray, Hs: np.ndarray,
    ) -> QpSolution:  # fmt: skip
        """The solve proper, given the scaling ``d`` and the scaled Hessian ``Hs``."""
        # Box bounds become rows too (not every backend takes infinite lb/ub).
        rows = np.vstack([C * d, np.diag(d)])
        lower = np.concatenate([l, lb])
        upper = np.concatenate([u, ub])
        up = np.isfinite(upper)
        lo = np.isfinite(lower)
        G = np.vstack([rows[up], -rows[lo]])
        h = np.concatenate([upper[up], -lower[lo]])
        problem = self._qpsolvers.Problem(Hs, g * d, G if len(h) else None, h if len(h) else None)
        try:
            sol = self._qpsolvers.solve_problem(problem, solver=self.name, **self._kwargs)
        except Exception as exc:  # a backend error is a failed solve, handled by the fallback
            raise QpSolveError(f"{self.name}: {type(exc).__name__}: {exc}") from exc
        if not sol.found or sol.x is None:
            raise QpSolveError(f"{self.name}: no solution found")
        x = np.asarray(sol.x, dtype=float) * d
        if not np.isfinite(x).all():
            raise QpSolveError(f"{self.name}: non-finite solution")
        return QpSolution(x, "found", 0)


class DaqpDirect(QpsolversBackend):
    """DAQP (a dual active-set solver) called through its own Python module, not through qpsolvers.

    A :class:`QpsolversBackend` whose solve proper is one ``daqp.solve`` call: the box bounds go
    first (DAQP's simple bounds, in the scaled variables), then the two-sided rows of C, infinite
    bounds as DAQP_INF; ``primal_tol`` is 1e-12 (DAQP's default 1e-6 left MPC output limits 2e-7
    rad off). The same solver as qpsolvers' 'daqp', without its conversions (about 20 us less).
    """

    def __init__(self, n: int, n_in: int) -> None:
        import daqp

        super().__init__(DAQP)
        self._daqp = daqp
        self.n, self.n_in = n, n_in
        self._upper = np.empty(n + n_in)
        self._lower = np.empty(n + n_in)
        self._sense = np.zeros(n + n_in, dtype=np.intc)

    def _solve_scaled(
        self, H: np.ndarray, g: np.ndarray, C: np.ndarray, l: np.ndarray, u: np.ndarray, lb: np.ndarray,
        ub: np.ndarray, d: np.ndarray, Hs: np.ndarray,
    ) -> QpSolution:  # fmt: skip
        """One ``daqp.solve`` call on the scaled problem."""
        n = self.n
        upper, lower = self._upper, self._lower
        np.minimum(ub / d, DAQP_INF, out=upper[:n])
        np.maximum(lb / d, -DAQP_INF, out=lower[:n])
        np.minimum(u, DAQP_INF, out=upper[n:])
        np.maximum(l, -DAQP_INF, out=lower[n:])
        gs = g * d
        Cs = C * d
        if not (np.isfinite(Hs).all() and np.isfinite(gs).all() and np.isfinite(Cs).all()):
            raise QpSolveError("daqp: non-finite QP data")
        try:
            x, _, exitflag, info = self._daqp.solve(Hs, gs, Cs, upper, lower, self._sense, primal_tol=1e-12)
        except Exception as exc:  # a backend error is a failed solve, handled by the fallback
            raise QpSolveError(f"daqp: {type(exc).__name__}: {exc}") from exc
        if exitflag < 1:
            raise QpSolveError(f"daqp: exit flag {exitflag} (no solution)")
        x = np.asarray(x, dtype=float) * d
        if not np.isfinite(x).all():
            raise QpSolveError("daqp: non-finite solution")
        return QpSolution(x, "solved", int(info.get("iterations", 0)))


class GoldfarbIdnani:
    """The compiled Goldfarb-Idnani dual active-set solver (:func:`controllers.qp.kernels.gi_solve`), as a backend.

    Exact on its final active set (recomputed from scratch), so its answers depend only on the
    problem; strictly convex problems only (H > 0), as every MPC QP here is.
    """

    name = GOLDFARB_IDNANI

    def __init__(self, n: int, n_in: int) -> None:
        self.n, self.n_in = n, n_in

    def reset(self) -> None:
        """Nothing is kept between calls (a cold start from the unconstrained minimum is exact and cheap)."""

    def solve(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        l: np.ndarray,
        u: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QpSolution:
        """Solve with one kernel call."""
        x = np.empty(self.n)
        status, iters = kernels.gi_solve(H, g, C, l, u, lb, ub, x)
        if status != kernels.GI_OK:
            raise QpSolveError(f"{GOLDFARB_IDNANI}: {kernels.GI_STATUS[status]}")
        return QpSolution(x, "solved", int(iters))


def make_backend(
    name: str, n: int, n_in: int, eps_abs: float = 1e-11
) -> ProxsuiteDense | DaqpDirect | GoldfarbIdnani | QpsolversBackend:
    """The backend called ``name`` for a problem with ``n`` variables and ``n_in`` rows of C."""
    check_solver(name)
    if not (math.isfinite(eps_abs) and eps_abs > 0.0):
        raise ConfigError(f"qp_eps_abs: must be a finite number > 0, got {eps_abs!r}")
    if name == PROXSUITE:
        return ProxsuiteDense(n, n_in, eps_abs)
    if name == DAQP:
        return DaqpDirect(n, n_in)
    if name == GOLDFARB_IDNANI:
        return GoldfarbIdnani(n, n_in)
    return QpsolversBackend(name, eps_abs)
