"""The MPC's step engine: a controller's workspace, one kernel call per sample, the record of the step.

:class:`StepEngine` fills a :class:`~controllers.mpc.workspace.Workspace` from the controller's
problem and model once, then answers each sample with :func:`controllers.mpc.sample.mpc_step`.
With a Python QP backend (proxsuite, daqp, a qpsolvers solver) the kernel stops with the QP
assembled, the backend solves it and :func:`~controllers.mpc.sample.mpc_resume` goes on; whatever
backend, the optimisers, their fallbacks and the hold run in the kernels. The engine turns the
kernel's codes into the step's :class:`controllers.base.Diagnostics` (statuses, active constraints
by name, the fallback's text).
"""

from __future__ import annotations

import math
import time

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult
from controllers.mpc import sample as ks
from controllers.mpc import workspace as ws
from controllers.mpc.config import MpcConfig
from controllers.mpc.problem import MpcProblem, SampleProblem
from controllers.qp import GOLDFARB_IDNANI, INTERIOR_MARGIN, PROXSUITE, make_backend
from controllers.qp.kernels import GI_STATUS
from models.errors import EddmError
from models.fast import recorder

_now = time.perf_counter_ns
_diagnostics = recorder(Diagnostics)
_result = recorder(StepResult)
_CHECK_TEXTS = {
    1: "the QP answer is not finite (or has shape ({nq},))",
    2: "the QP answer violates its bounds by {a:.3g}",
    3: "the QP answer violates its constraints by {a:.3g}",
    4: "the QP answer (objective {a:.6g}) is worse than holding u(k-1) ({b:.6g})",
}


class StepEngine:
    """The kernels of one MPC controller (module docstring).

    ``interior_answers`` (class attribute, True): MPC-NPLn on proxsuite answers a QP whose unconstrained
    minimiser is strictly feasible in the kernel; fault-injection tests switch it off so that every QP
    reaches the backend.

    Parameters
    ----------
    config : the controller's settings.
    problem : its constant problem (weights, limits, QP structure).
    P : the model's constants (:mod:`models.fast.model`: the EDDM's 1-D, a chain's 2-D).
    Tc : the prediction model's period [s].
    stages : the chain of optimisers (``workspace.STAGE_*``), first to last.
    uses_npl : whether the first optimiser needs the free trajectory and the linearisation.
    k1 : whether MPC-NPLa's gain is K1 of (30) (else the solve of (24)).
    kernel : 'compiled', or 'python' (the same kernels' Python source at the entry points).
    """

    interior_answers = True

    def __init__(
        self,
        config: MpcConfig,
        problem: MpcProblem,
        P: np.ndarray,
        Tc: float,
        stages: tuple[int, ...],
        uses_npl: bool,
        k1: bool,
        kernel: str = "compiled",
    ) -> None:
        cfg, pb = config, problem
        n, N, Nu, d = pb.n, pb.N, pb.Nu, pb.d
        self.n, self.N, self.nv = n, N, n * Nu
        self.problem = pb
        self.stages = tuple(stages)
        self.labels = tuple(ws.STAGE_LABELS[s] for s in self.stages)
        self.P = np.array(P, dtype=float)  # the model's constants, copied: the model is fixed
        lay = ws.Workspace(n, N, Nu, d, pb.qp_n, pb.qp_n_in)
        self.workspace = lay
        self.F, self.I = lay.F, lay.I
        v = lay.view
        v("psi")[:] = pb.psi
        v("lam")[:] = pb.lam
        v("umax")[:] = pb.umax
        v("du")[:] = pb.du_max if pb.du_max is not None else math.inf
        if pb.tpow is not None:
            v("tpow")[:] = pb.tpow
        v("ymax")[:] = pb.y_max if pb.y_max is not None else math.inf
        v("ymin")[:] = pb.y_min if pb.y_min is not None else -math.inf
        scal = v("scal")
        scal[ws.SCAL_SMOOTH] = cfg.v_smoothing if cfg.disturbance_model else 0.0
        scal[ws.SCAL_RHO] = cfg.slack_penalty
        scal[ws.SCAL_TOL] = cfg.tol
        scal[ws.SCAL_T] = Tc
        scal[ws.SCAL_MARGIN] = INTERIOR_MARGIN
        v("hqp")[:] = pb.H.ravel()
        v("gqp")[:] = pb.g
        v("cqp")[:] = pb.C.ravel()
        v("lqp")[:] = pb.l
        v("uqp")[:] = pb.u
        v("lb")[:] = pb.lb
        v("ub")[:] = pb.ub
        v("lbt")[:] = pb.lb_tol
        v("ubt")[:] = pb.ub_tol
        v("ctol")[:] = pb.c_tol
        I = self.I
        I[ws.I_NRLIN] = cfg.nrlin
        I[ws.I_K1] = int(k1)
        I[ws.I_DIST] = int(cfg.disturbance_model)
        I[ws.I_TREF] = int(pb.tpow is not None)
        I[ws.I_USES_NPL] = int(uses_npl)
        I[ws.I_ROWS_MAX], I[ws.I_ROWS_MIN] = pb.rows_max, pb.rows_min
        I[ws.I_HAS_DU] = int(pb.du_max is not None)
        I[ws.I_MAX_ITER] = cfg.max_iter
        I[ws.I_WARM] = int(cfg.warm_start)
        I[ws.I_SMOOTH] = int(bool(cfg.v_smoothing) and cfg.disturbance_model)
        I[ws.I_NSTAGES] = len(self.stages)
        I[ws.I_STAGES : ws.I_STAGES + len(self.stages)] = self.stages
        uses_qp = ws.STAGE_NO in self.stages or ws.STAGE_NPLN in self.stages
        self.backend = None
        if uses_qp and cfg.solver != GOLDFARB_IDNANI:
            self.backend = make_backend(cfg.solver, pb.qp_n, pb.qp_n_in, cfg.qp_eps_abs)
            I[ws.I_EXT] = 1
            # MPC-NPLn on proxsuite: a QP whose unconstrained minimiser is strictly feasible is answered
            # in the kernel (its only solution; ProxQP's call costs 20-50 us). Not MPC-NO's: skipping
            # ProxQP's calls changes its warm start, which its SQP turns into other iterates.
            I[ws.I_INTERIOR] = int(
                self.interior_answers and cfg.solver == PROXSUITE and self.stages[0] == ws.STAGE_NPLN
            )
        self.hist = v("hist", (d + 1, n))
        self._histp = v("histp", (d + 1, n))
        self._plan = v("plan")
        self._qp_views = tuple(
            v(name, shape)
            for name, shape in (
                ("hqp", (pb.qp_n, pb.qp_n)), ("gqp", None), ("cqp", (pb.qp_n_in, pb.qp_n)),
                ("lqp", None), ("uqp", None), ("lb", None), ("ub", None),
            )
        )  # fmt: skip
        self._names: dict[tuple[int, int], tuple[str, ...]] = {}
        """Active-set names by (stage, the kernel's key)."""
        python = kernel == "python"
        self._kernel = ks.mpc_step.py_func if python and hasattr(ks.mpc_step, "py_func") else ks.mpc_step
        self._resume = ks.mpc_resume.py_func if python and hasattr(ks.mpc_resume, "py_func") else ks.mpc_resume
        self._errors: list[str | None] = [None] * ws.MAX_STAGES
        self._note: str | None = None

    # -- state ---------------------------------------------------------------------------------------
    def reset(self, u_prev: np.ndarray | None) -> None:
        """Forget the past: every earlier torque was ``u_prev`` (clipped to the limits; 0 when None), v(0) = 0,
        no linearisation, no plan, k = 0; the QP backend's warm start too."""
        I = self.I
        I[ws.I_HAS_PREV] = 0
        I[ws.I_K] = 0
        I[ws.I_LIN_K] = -1
        I[ws.I_HAS_PLAN] = 0
        lay = self.workspace
        lay.view("vf")[:] = 0.0
        lay.view("xprev")[:] = 0.0
        umax = self.problem.umax
        self.hist[:] = 0.0 if u_prev is None else np.clip(np.asarray(u_prev, dtype=float), -umax, umax)
        self._histp[:] = self.hist
        if self.backend is not None:
            self.backend.reset()

    @property
    def k(self) -> int:
        """The next sample's index."""
        return int(self.I[ws.I_K])

    def plan(self) -> np.ndarray | None:
        """The last plan as the optimiser returned it (n for MPC-NPLa, n Nu otherwise); None after a fallback."""
        if not self.I[ws.I_HAS_PLAN]:
            return None
        return self._plan[: self.I[ws.I_NPLAN]].copy()

    def last_problem(self) -> SampleProblem | None:
        """The last sample's problem, from the workspace (None before the first step)."""
        if self.k == 0:
            return None
        v = self.workspace.view
        has_y0 = bool(self.I[ws.I_USES_NPL] or self.I[ws.I_LIN_DONE])
        return SampleProblem(
            self.k - 1, v("x").copy(), v("v").copy(), self._histp.copy(), v("yref").copy(),
            v("y0").copy() if has_y0 else None,
        )  # fmt: skip

    # -- the step ------------------------------------------------------------------------------------
    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """The measured ``x(k)`` (2n,) and the reference window (rows k..k+N) -> the torque u(k) [N m]."""
        n, N = self.n, self.N
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, dtype=float)
        if x.shape != (2 * n,):
            raise EddmError(f"x: must be a state [q; qd] of shape ({2 * n},), got {x!r}")
        q = ref.q
        if type(q) is not np.ndarray or q.dtype != np.float64:
            q = np.asarray(q, dtype=float)
        if len(q) <= N:
            raise EddmError(
                f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q)}"
            )
        out = np.empty((N + 1, n))  # the torque, then the prediction: the result's own arrays
        rep = self._kernel(self.P, self.F, self.I, x, q, out)
        if rep[0] != ws.DONE:
            rep = self._external(out)
        code, stage, status, iters, key, t_free, t_lin, t_opt, cost = rep
        if stage == 0 and self._note is None:  # the first optimiser answered: the common case
            active = self._names.get((stage, key))
            if active is None:
                active = self._active(stage, key)
            return _result(
                out[0],
                _diagnostics(ws.STATUSES[status], iters, active, t_free, t_lin, t_opt, out[1:], None, cost, False),
            )
        return self._fallback(out, rep)

    def _external(self, out: np.ndarray) -> tuple:
        """The Python backend answers the kernel's QPs until the sample is done (MPC-NO: one per SQP
        iteration); a backend that raises hands the stage over to the next."""
        self._note = None
        while True:
            t0 = _now()
            try:
                sol = self.backend.solve(*self._qp_views)
            except Exception as exc:  # as a fallback chain: any backend failure falls back
                self._errors[int(self.I[ws.I_STAGE])] = f"{type(exc).__name__}: {exc}"
                dt = _now() - t0
                rep = self._resume(self.P, self.F, self.I, self._qp_views[1], False, 0, out)
            else:
                dt = _now() - t0
                if sol.note is not None and self._note is None:
                    self._note = f"{self.labels[int(self.I[ws.I_STAGE])]}: {sol.note}"
                rep = self._resume(self.P, self.F, self.I, sol.x, True, sol.iterations, out)
            self.I[ws.I_T_OPT] += dt
            if rep[0] == ws.DONE:
                return rep[:7] + ((self.I[ws.I_T_OPT] * 1e-3),) + rep[8:]

    def _active(self, stage: int, key: int) -> tuple[str, ...]:
        """The names of the active set the kernel reported (cached by stage and bit key)."""
        n = self.n
        codes = self.I[ws.I_ACT : ws.I_ACT + self.I[ws.I_NACT]].tolist()
        names = tuple(f"{ws.ACTIVE_KINDS[c // n]}[{c % n}]" for c in codes)
        self._names[(stage, key)] = names
        return names

    def _failure(self, i: int) -> str:
        """The text of stage i's failure this sample."""
        label = self.labels[i]
        code = int(self.I[ws.I_FAILS + i])
        if code == ws.FAIL_NONFINITE:
            return f"{label} returned a non-finite torque"
        if code == ws.FAIL_EXT:
            return f"{label} failed ({self._errors[i]})"
        if code >= ws.FAIL_CHECK:
            a, b = self.workspace.view("fchk")[2 * i : 2 * i + 2]
            msg = _CHECK_TEXTS[code - ws.FAIL_CHECK].format(nq=self.problem.qp_n, a=a, b=b)
        else:
            msg = f"{GOLDFARB_IDNANI}: {GI_STATUS[code - ws.FAIL_QP]}"
        return f"{label} failed (QpSolveError: {msg})"

    def _fallback(self, out: np.ndarray, rep: tuple) -> StepResult:
        """The record of a sample answered by a later stage, the hold, or with a backend's note."""
        code, stage, status, iters, key, t_free, t_lin, t_opt, cost = rep
        failures = [self._failure(i) for i in range(stage)]
        if self._note is not None:
            failures.append(self._note)
            self._note = None
        hold = status == ws.ST_HOLD
        if hold:
            text = "hold u(k-1): " + "; ".join(failures)
            active: tuple[str, ...] = ()
            pred = None
        else:
            text = f"{self.labels[stage]}: " + "; ".join(failures)
            active = self._names.get((stage, key)) or self._active(stage, key)
            pred = out[1:]
        diag = _diagnostics(
            ws.STATUSES[status], iters, active, t_free, t_lin, t_opt, pred, text, cost, stage > 0 or hold
        )
        return _result(out[0], diag)
