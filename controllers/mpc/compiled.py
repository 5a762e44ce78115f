"""The MPC's compiled path (``kernel = 'compiled'``): the same objects on kernels, one call per EDDM sample.

- :class:`CompiledPrediction`: :class:`controllers.mpc.prediction.Prediction` whose linearisation
  writes M, G, M' Psi and K1 in place by :func:`models.fast.mpc.condense` (any arm), and whose
  nonlinear rollouts for MPC-NO take arrays (the EDDM's kernels);
- :class:`ArrayTorqueHistory`: the torque history kept in the fused kernel's workspace;
- :class:`FusedEddmStep`: for the EDDM arm, v(k), the reference, the free trajectory, the
  linearisation and (MPC-NPLa always; MPC-NPLn and MPC-NO with the compiled ``goldfarb-idnani``
  QP) the optimiser run in one kernel call, :func:`models.fast.mpc.eddm_step`. With any other QP
  backend the kernel prepares the sample and the Python optimisers run on it; when a fused
  optimiser fails, the rest of the controller's fallback chain runs in Python on the same data.

Numbers equal the reference path's (``kernel = 'python'``): bit for bit for the model's scalar
arithmetic, to 1e-12 for the linear algebra (``tests/test_fast_mpc.py``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult
from controllers.mpc.history import TorqueHistory
from controllers.mpc.prediction import Prediction
from controllers.mpc.problem import Layout, StepProblem
from controllers.qp import INTERIOR_MARGIN, PROXSUITE
from models.errors import EddmError
from models.fast import mpc as fm
from models.fast.qp import GI_STATUS
from models.robot import EulerModel

if TYPE_CHECKING:
    from controllers.mpc.controller import MpcController

_now = time.perf_counter_ns
_F64 = np.dtype(np.float64)
GOLDFARB_IDNANI = "goldfarb-idnani"
"""The compiled QP backend's name (controllers.qp)."""
_STATUSES = fm.STATUSES
_new = object.__new__


def _result(u: np.ndarray, diagnostics: Diagnostics) -> StepResult:
    """``StepResult(u, diagnostics)``, built as :func:`_diagnostics` builds its record (0.25 us, not 0.5)."""
    res = _new(StepResult)
    f = res.__dict__
    f["u"] = u
    f["diagnostics"] = diagnostics
    return res


def _diagnostics(
    status: str,
    iterations: int,
    active: tuple[str, ...],
    t_free_us: float,
    t_lin_us: float,
    t_opt_us: float,
    predicted: np.ndarray | None,
    fallback: str | None,
    cost: float,
    degraded: bool,
) -> Diagnostics:
    """``Diagnostics(...)`` from its ten fields in order, built fast (the per-sample record).

    The frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (about
    1.2 us); this fills the new instance's ``__dict__`` directly (about 0.3 us). Nothing is
    validated; ``tests/test_fast_mpc.py`` checks the result equals the dataclass's own.
    """
    d = _new(Diagnostics)
    f = d.__dict__
    f["status"] = status
    f["iterations"] = iterations
    f["active"] = active
    f["t_free_us"] = t_free_us
    f["t_lin_us"] = t_lin_us
    f["t_opt_us"] = t_opt_us
    f["predicted"] = predicted
    f["fallback"] = fallback
    f["cost"] = cost
    f["degraded"] = degraded
    return d


class CompiledPrediction(Prediction):
    """Prediction with in-place compiled linearisation and array rollouts.

    Parameters
    ----------
    model, layout, k1 : as :class:`controllers.mpc.prediction.Prediction`.
    buffers : optional ``(M, G, MtPsi, K1)`` arrays to fill (views of a fused workspace).
    state : optional int64 array holding ``lin_k`` at ``models.fast.mpc.I_LIN_K`` (a fused kernel's).
    """

    def __init__(
        self,
        model: EulerModel,
        layout: Layout,
        k1: bool,
        buffers: tuple[np.ndarray, ...] | None = None,
        state: np.ndarray | None = None,
    ) -> None:
        self._state = state
        self._lin_k = -1
        super().__init__(model, layout, k1)
        n, N, Nu = layout.n, layout.N, layout.Nu
        nN, nv = n * N, n * Nu
        if buffers is None:
            buffers = (np.zeros((nN, nv)), np.zeros((nv, nv)), np.zeros((nv, nN)), np.zeros((n, nN)))
        self.M, self.G, self.MtPsi, self.K1 = buffers
        self.M0 = self.M[:, :n]
        self._eddm = getattr(model, "compiled", False) and getattr(getattr(model, "P", None), "ndim", 0) == 1
        self._us = np.empty((N, n))
        self._S = np.empty(4 * nv)

    @property
    def lin_k(self) -> int:
        """Sample of the last linearisation (-1: none since reset)."""
        return int(self._state[fm.I_LIN_K]) if self._state is not None else self._lin_k

    @lin_k.setter
    def lin_k(self, k: int) -> None:
        if self._state is not None:
            self._state[fm.I_LIN_K] = k
        else:
            self._lin_k = k

    def linearise(self, prob: StepProblem) -> None:
        """A, B at (x(k), torque acting now) from the model, then :func:`models.fast.mpc.condense` in
        place."""
        lay = self.layout
        d = lay.d
        hist = prob.committed
        A, B = self.model.jacobians(prob.xs, hist[1] if d else hist[0])
        fm.condense(
            np.ascontiguousarray(A, dtype=float),
            np.ascontiguousarray(B, dtype=float),
            d,
            lay.N,
            lay.Nu,
            lay.psi,
            lay.lam,
            self.k1,
            self.M,
            self.G,
            self.MtPsi,
            self.K1,
        )
        self.lin_k = prob.k

    def _hist(self, prob: StepProblem) -> np.ndarray:
        h = prob.hist
        return (
            h
            if h is not None
            else np.array(prob.committed, dtype=float).reshape(self.layout.d + 1, self.layout.n)
        )

    def _inputs(self, prob: StepProblem, z: np.ndarray) -> np.ndarray:
        """:meth:`Prediction.inputs` as an (N, n) array (a scratch buffer, consumed at once) by
        :func:`models.fast.mpc._inputs`, the same sums in the same order: for a 7-joint arm at N = 90
        the list of tuples cost about 40 us per rollout to build and convert."""
        lay = self.layout
        fm._inputs(self._hist(prob), lay.d, lay.N, lay.Nu, np.ascontiguousarray(z, float), self._us)
        return self._us

    def outputs(self, prob: StepProblem, z: np.ndarray) -> np.ndarray:
        """Nonlinear prediction (11)-(12) for increments z: Y (nN,) [rad]."""
        if not self._eddm:
            lay = self.layout
            n_var = min(lay.N, lay.d + lay.Nu - 1)  # after this the input is held: the free trajectory
            return self.model.predict(prob.xs, self._inputs(prob, z), prob.v, n_var)
        lay = self.layout
        Y = np.empty(lay.n * lay.N)
        fm.outputs(
            self.model.P,
            self.model.Tc,
            prob.xs,
            prob.v,
            self._hist(prob),
            np.ascontiguousarray(z, float),
            lay.N,
            lay.Nu,
            self._us,
            Y,
        )
        return Y

    def outputs_sens(self, prob: StepProblem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Y (nN,) and its exact sensitivity J = dY/dz (nN, n Nu) along the predicted trajectory (11)."""
        if not self._eddm:
            lay = self.layout
            return self.model.rollout_sens(prob.xs, self._inputs(prob, z), prob.v, lay.d, lay.Nu)
        lay = self.layout
        Y = np.empty(lay.n * lay.N)
        J = np.empty((lay.n * lay.N, lay.nv))
        fm.outputs_sens(
            self.model.P,
            self.model.Tc,
            prob.xs,
            prob.v,
            self._hist(prob),
            np.ascontiguousarray(z, float),
            lay.N,
            lay.Nu,
            self._us,
            Y,
            J,
            self._S,
        )
        return Y, J


class ArrayTorqueHistory(TorqueHistory):
    """:class:`controllers.mpc.history.TorqueHistory` kept in an array (d + 1, n), shared with a kernel.

    Parameters
    ----------
    d : delay [samples].
    u_max : torque limits [N m] (n,).
    buf : the (d + 1, n) array (a view of the fused workspace).
    """

    def __init__(self, d: int, u_max: np.ndarray, buf: np.ndarray) -> None:
        self.d = d
        self.u_max = tuple(float(v) for v in u_max)
        self._buf = buf

    @property
    def rows(self) -> list[tuple[float, ...]]:
        """The d + 1 torques, oldest first [N m]."""
        return [tuple(r) for r in self._buf.tolist()]

    @rows.setter
    def rows(self, rows: list[tuple[float, ...]]) -> None:
        self._buf[:] = np.asarray(rows, dtype=float).reshape(self._buf.shape)

    def reset(self, u_prev: np.ndarray | None) -> None:
        """Fill the history with ``u_prev`` clipped to the limits (zero when None)."""
        if u_prev is None:
            self._buf[:] = 0.0
        else:
            self._buf[:] = [min(max(float(a), -m), m) for a, m in zip(u_prev, self.u_max, strict=True)]

    @property
    def acted(self) -> tuple[float, ...]:
        """The torque that acted over [k-1, k) [N m]."""
        return tuple(self._buf[0].tolist())

    @property
    def last(self) -> tuple[float, ...]:
        """u(k-1), the last computed torque [N m]."""
        return tuple(self._buf[-1].tolist())

    def push(self, u: tuple[float, ...]) -> None:
        """Record the torque computed at this sample; the oldest row drops out."""
        self._buf[:-1] = self._buf[1:].copy()
        self._buf[-1] = u


class FusedStep:
    """One kernel call per sample for an MPC controller (module docstring).

    Parameters
    ----------
    ctrl : the controller (its config, layout and compiled model: the EDDM's or a chain's).
    mode : ``models.fast.mpc.MODE_*``: the fused optimiser, or MODE_PREPARE (Python optimisers).
    """

    def __init__(self, ctrl: MpcController, mode: int) -> None:
        lay, cfg = ctrl.layout, ctrl.config
        n, N, Nu, d = lay.n, lay.N, lay.Nu, lay.d
        nN, nv = n * N, n * Nu
        self.ctrl = ctrl
        self.mode = mode
        self.n, self.N, self.nv = n, N, nv
        fl = fm.FusedLayout(n, N, Nu, d, lay.qp_n, lay.qp_n_in)
        self.layout = fl
        self.F, self.I = fl.F, fl.I
        v = fl.view
        self.P = ctrl.model.P.copy()  # the compiled model's constants (models.fast.model), fixed
        v("psi")[:] = lay.psi
        v("lam")[:] = lay.lam
        v("umax")[:] = lay.umax
        v("du")[:] = lay.du_max if lay.du_max is not None else math.inf
        if lay.tpow is not None:
            v("tpow")[:] = lay.tpow.ravel()
        ymax = lay.ymax_t[:n] if lay.ymax_t is not None else np.full(n, math.inf)
        ymin = lay.ymin_t[:n] if lay.ymin_t is not None else np.full(n, -math.inf)
        v("ymax")[:] = ymax
        v("ymin")[:] = ymin
        scal = v("scal")
        scal[fm.SCAL_SMOOTH] = cfg.v_smoothing if ctrl.estimator.enabled else 0.0
        scal[fm.SCAL_RHO] = cfg.slack_penalty
        scal[fm.SCAL_TOL] = cfg.tol
        scal[fm.SCAL_T] = ctrl.model.Tc
        scal[fm.SCAL_MARGIN] = INTERIOR_MARGIN
        nq, n_in = lay.qp_n, lay.qp_n_in
        v("hqp")[:] = lay.Hqp.ravel()
        v("gqp")[:] = lay.gqp
        v("cqp")[:] = lay.Cqp.ravel()
        v("lqp")[:] = lay.lqp
        v("uqp")[:] = lay.uqp
        v("lb")[:] = lay.lb
        v("ub")[:] = lay.ub
        v("lbt")[:] = lay._lb_tol
        v("ubt")[:] = lay._ub_tol
        v("ctol")[:] = lay._c_tol
        I = self.I
        I[fm.I_NRLIN] = cfg.nrlin
        I[fm.I_K1] = int(ctrl.prediction_k1)
        I[fm.I_DIST] = int(cfg.disturbance_model)
        I[fm.I_TREF] = int(lay.tpow is not None)
        I[fm.I_MODE] = mode
        # MPC-NPLn on proxsuite: interior QPs are answered in the kernel, as the compiled backend would
        I[fm.I_INTERIOR] = int(mode == fm.MODE_NPLN_EXT and lay.interior_qp and cfg.solver == PROXSUITE)
        I[fm.I_USES_NPL] = int(ctrl.uses_npl)
        I[fm.I_ROWS_MAX] = nv if lay.ymax_t is not None else -1
        I[fm.I_ROWS_MIN] = (nv + nN * (lay.ymax_t is not None)) if lay.ymin_t is not None else -1
        I[fm.I_HAS_DU] = int(lay.du_max is not None)
        I[fm.I_MAX_ITER] = cfg.max_iter
        I[fm.I_WARM] = int(cfg.warm_start)
        I[fm.I_SMOOTH] = int(bool(cfg.v_smoothing) and cfg.disturbance_model)
        self.hist = v("hist", (d + 1, n))
        self._histp = v("histp", (d + 1, n))
        self._x, self._v = v("x"), v("v")
        self._yref, self._y0, self._e = v("yref"), v("y0"), v("e")
        self._u, self._plan, self._pred = v("u"), v("plan"), v("pred")
        self._scal = scal
        self._qp_views = (
            v("hqp", (nq, nq)),
            v("gqp"),
            v("cqp", (n_in, nq)),
            v("lqp"),
            v("uqp"),
            v("lb"),
            v("ub"),
        )
        self.buffers = (v("M", (nN, nv)), v("G", (nv, nv)), v("mtpsi", (nv, nN)), v("K1", (n, nN)))
        self._names: dict[int, tuple[str, ...]] = {0: ()}
        """Active-set names by the kernel's key (I[I_ACT_KEY]); their order is fixed per optimiser."""
        self.step = self._bind()

    # -- state ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget v(k)'s previous state, the linearisation, the plan and the sample count."""
        I = self.I
        I[fm.I_HAS_PREV] = 0
        I[fm.I_K] = 0
        I[fm.I_LIN_K] = -1
        I[fm.I_HAS_PLAN] = 0
        self.layout.view("vf")[:] = 0.0
        self.layout.view("xprev")[:] = 0.0

    @property
    def k(self) -> int:
        """The next sample's index."""
        return int(self.I[fm.I_K])

    def plan(self) -> np.ndarray | None:
        """The last plan as the optimiser returned it (n for MPC-NPLa, n Nu otherwise), or None."""
        if not self.I[fm.I_HAS_PLAN]:
            return None
        return self._plan[: self.I[fm.I_NPLAN]].copy()

    def problem(self, committed: bool) -> StepProblem:
        """The current (or, after the epilogue, the last) sample's problem, built from the workspace."""
        hist = self._histp if committed else self.hist
        rows = [tuple(r) for r in hist.tolist()]
        k = int(self.I[fm.I_K]) - (1 if committed else 0)
        lay = self.ctrl.layout
        prob = StepProblem(
            k,
            tuple(self._x.tolist()),
            tuple(self._v.tolist()),
            rows[-1],
            rows,
            self._yref.copy(),
            lay.up_t_buf,
        )
        prob.hist = hist.copy()
        if self.ctrl.uses_npl:
            prob.Y0 = self._y0.copy()
            prob.e = self._e.copy()
        return prob

    def _active(self) -> tuple[str, ...]:
        """The names of the active set the kernel reported, cached by its bit key (one optimiser each)."""
        codes = self.I[fm.I_ACT : fm.I_ACT + self.I[fm.I_NACT]].tolist()
        n = self.n
        names = tuple(f"{fm.ACTIVE_KINDS[c // n]}[{c % n}]" for c in codes)
        self._names[int(self.I[fm.I_ACT_KEY])] = names
        return names

    def _failure(self, code: int) -> str:
        """The chain's text for a fused optimiser's failure (as the Python stages word it)."""
        label = self.ctrl.chain.stages[0][0]
        if code == fm.FAIL_NONFINITE:
            return f"{label} returned a non-finite torque"
        chk = self.layout.view("chk")
        if code >= fm.FAIL_CHECK:
            c = code - fm.FAIL_CHECK
            msg = {
                1: f"the QP answer is not finite (or has shape ({self.ctrl.layout.qp_n},))",
                2: f"the QP answer violates its bounds by {chk[0]:.3g}",
                3: f"the QP answer violates its constraints by {chk[0]:.3g}",
                4: f"the QP answer (objective {chk[0]:.6g}) is worse than holding u(k-1) ({chk[1]:.6g})",
            }[c]
        else:
            msg = f"{GOLDFARB_IDNANI}: {GI_STATUS[code - fm.FAIL_QP]}"
        return f"{label} failed (QpSolveError: {msg})"

    # -- the step ------------------------------------------------------------------------------------
    def _bind(self) -> Callable[[np.ndarray, Reference], StepResult]:
        """The per-sample ``step(x, ref)`` (the instance's ``step``, and the controller's; see below).

        ``step``: the measured ``x(k)`` (2n,) and the reference window (rows k..k+N) -> the torque
        u(k) [N m]: one :func:`models.fast.mpc.mpc_step` call, then the result's record. The
        torque and the prediction are views of one fresh array the kernel filled (the caller may
        keep them); the kernel returns the rest of the record by value. A closure, so that a
        sample costs no attribute look-ups; anything but a fused success (MPC-NPLn's Python QP
        backend, a fused failure, the Python optimisers) goes on in ordinary methods.
        """
        P, F, I = self.P, self.F, self.I
        n, N = self.n, self.N
        xshape, oshape = (2 * n,), (N + 1, n)
        names, statuses = self._names, _STATUSES
        kernel = fm.mpc_step
        ndarray, empty, asarray = np.ndarray, np.empty, np.asarray
        diagnostics, result = _diagnostics, _result
        finish = self._finish
        prepare = self.mode == fm.MODE_PREPARE  # the kernel only prepares: the Python optimisers follow

        def step(x: np.ndarray, ref: Reference) -> StepResult:
            if type(x) is not ndarray:
                x = asarray(x, dtype=float)
            if x.shape != xshape:
                raise EddmError(f"x: must be a state [q; qd] of shape ({2 * n},), got {x!r}")
            q = ref.q
            if type(q) is not ndarray:
                q = asarray(q, dtype=float)
            if len(q) <= N:
                raise EddmError(
                    f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q)}"
                )
            out = empty(oshape)  # the torque, then the prediction: the result's own arrays
            code, status, iters, key, t_free, t_lin, t_opt, cost = kernel(P, F, I, x, q, out)
            if code or prepare:
                return finish(code, out)
            try:
                active = names[key]
            except KeyError:  # an active set not seen before: its names once
                active = self._active()
            pred = out[1:]
            diag = diagnostics(statuses[status], iters, active, t_free, t_lin, t_opt, pred, None, cost, False)
            return result(out[0], diag)

        return step

    def _external_qp(self, out: np.ndarray) -> StepResult:
        """MPC-NPLn on a Python QP backend: the kernel stopped with the QP (23) assembled; the backend solves
        it and :func:`models.fast.mpc.npln_finish` goes on from its answer."""
        I = self.I
        ctrl = self.ctrl
        tq = _now()
        try:
            sol = ctrl.layout.qp_backend().solve(*self._qp_views)
        except Exception as exc:  # as the fallback chain: any backend failure falls back
            I[fm.I_T_OPT] += _now() - tq
            return self._python_optimiser(fm.FAIL_EXT, f"{type(exc).__name__}: {exc}")
        I[fm.I_T_OPT] += _now() - tq
        I[fm.I_ITERS] = sol.iterations
        code, status, iters, key, t_free, t_lin, t_opt, cost = fm.npln_finish(self.F, I, sol.x, out)
        if code:
            return self._python_optimiser(code)
        active = self._names.get(key)
        if active is None:
            active = self._active()
        note = None if sol.note is None else f"{ctrl.chain.stages[0][0]}: {sol.note}"
        pred = out[1:]
        diag = _diagnostics(_STATUSES[status], iters, active, t_free, t_lin, t_opt, pred, note, cost, False)
        return _result(out[0], diag)

    def _finish(self, code: int, out: np.ndarray) -> StepResult:
        """A sample the kernel did not finish (its code): the Python QP backend (QP_READY), the Python
        optimisers (0: MODE_PREPARE), or the rest of the chain after a fused failure."""
        if code == fm.QP_READY:
            return self._external_qp(out)
        return self._python_optimiser(code)

    def _python_optimiser(self, code: int, error: str | None = None) -> StepResult:
        """The Python fallback chain on the prepared sample (all of it, or from stage 1 after a fused
        failure)."""
        ctrl = self.ctrl
        I = self.I
        t2 = _now()
        prob = self.problem(committed=False)
        ctrl._last_problem = prob
        if code == 0:
            res, fallback, fell_back = ctrl.chain(prob)
        else:
            failure = f"{ctrl.chain.stages[0][0]} failed ({error})" if error else self._failure(code)
            res, fallback, fell_back = ctrl.chain(prob, start=1, failures=[failure])
        u = self._u
        u[:] = res.u
        fm.commit(self.F, I)
        plan = None if fell_back else res.plan
        if plan is None:
            I[fm.I_HAS_PLAN] = 0
        else:
            plan = np.asarray(plan, dtype=float)
            self._plan[: len(plan)] = plan
            I[fm.I_NPLAN] = len(plan)
            I[fm.I_HAS_PLAN] = 1
        t3 = _now()
        N, n = self.N, self.n
        t_free, t_lin, t_opt = I[fm.I_T_FREE : fm.I_T_OPT + 1].tolist()
        diag = _diagnostics(
            res.status,
            res.iterations,
            res.active,
            t_free * 1e-3,
            t_lin * 1e-3,
            t_opt * 1e-3 + (t3 - t2) * 1e-3,
            res.predicted.reshape(N, n) if res.predicted is not None else None,
            fallback,
            res.cost,
            fell_back,
        )
        return _result(u.copy(), diag)
