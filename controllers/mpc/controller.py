"""The MPC controllers (§2) over any :class:`models.robot.RobotModel`: MPC-NO, MPC-NPLn, MPC-NPLa.

Each is the same assembly: the disturbance estimator v(k), the torque history for the delay,
the prediction (free trajectory, linearisation, dynamic matrix), and a fallback chain of
optimisers over one sample's :class:`controllers.mpc.problem.StepProblem`.

Timing (ASSUMPTIONS.md §4): with a computational delay of ``d`` samples the torque computed at
sample k acts over ``[k+d, k+d+1)``. No MuJoCo here.
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult
from controllers.mpc.config import MpcConfig
from controllers.mpc.compiled import GOLDFARB_IDNANI, ArrayTorqueHistory, CompiledPrediction, FusedStep
from controllers.mpc.estimator import DisturbanceEstimator
from controllers.mpc.fallback import FallbackChain, Stage
from controllers.mpc.history import TorqueHistory
from controllers.mpc.no import solve_no
from controllers.mpc.npl import solve_npla, solve_npln
from controllers.mpc.prediction import Prediction
from controllers.mpc.problem import Layout, StepProblem
from models.errors import ConfigError, EddmError
from models.eddm.params import LumpedParams
from models.fast import compiled_model, resolve_kernel, warm_up
from models.fast import mpc as fm
from models.robot import RobotModel, as_robot

_now = time.perf_counter_ns


class MpcController:
    """What MPC-NO, MPC-NPLn and MPC-NPLa share; subclasses name their optimisers.

    Parameters
    ----------
    config : MpcConfig (per-joint fields checked against the robot's n joints).
    Tc : sampling period [s] (also the Euler step of the prediction model).
    robot : the controller's model of the arm (normally the nominal one); None or a LumpedParams
        means the EDDM's analytic model (with those parameters).
    """

    name: ClassVar[str] = "mpc"
    uses_npl: ClassVar[bool] = True
    """Whether the free trajectory and the linearisation are computed before optimising."""
    interior_qp: ClassVar[bool] = True
    """Whether the compiled proxsuite backend may skip ProxQP when the unconstrained minimiser is
    strictly feasible (:attr:`controllers.mpc.problem.Layout.interior_qp`)."""

    def __init__(
        self, config: MpcConfig | None = None, Tc: float = 0.005, robot: RobotModel | LumpedParams | None = None
    ) -> None:
        config = MpcConfig() if config is None else config
        robot = as_robot(robot)
        if not isinstance(config, MpcConfig):
            raise ConfigError(f"config: must be an MpcConfig, got {type(config).__name__}")
        if not isinstance(robot, RobotModel):
            raise ConfigError(f"robot: must be a models.robot.RobotModel, got {type(robot).__name__}")
        self.config = config
        self.robot = robot
        self.kernel = resolve_kernel(config.kernel)
        """'python' (the readable reference path) or 'compiled' (the numba kernels)."""
        compiled = self.kernel == "compiled"
        self.model = compiled_model(robot, Tc) if compiled else robot.discrete(Tc)
        if compiled:  # load the kernels it runs now, not in the first (timed) step; once per process
            warm_up(("qp", "mpc", *getattr(self.model, "kernel_modules", ())))
        self.Tc = self.model.Tc
        self.n = robot.n
        self.horizon = config.N
        self.layout = Layout(config, robot.n, robot.u_max, self.kernel, self.interior_qp)
        k1 = config.npla_gain == "k1" or (config.npla_gain == "auto" and config.nrlin > 1)
        self.prediction_k1 = k1
        self.estimator = DisturbanceEstimator(self.model, config.disturbance_model, config.v_smoothing)
        self.fused: FusedStep | None = None
        """The one-call-per-sample kernel (compiled models: the EDDM, serial chains), or None."""
        self._last_problem: StepProblem | None = None
        self.__plan: np.ndarray | None = None
        if compiled and getattr(self.model, "fused", False):
            self.fused = FusedStep(self, self.fused_mode())
            fused = self.fused
            self.prediction = CompiledPrediction(self.model, self.layout, k1, fused.buffers, fused.I)
            self.history = ArrayTorqueHistory(config.delay, robot.u_max, self.fused.hist)
        else:
            pred_cls = CompiledPrediction if compiled else Prediction
            self.prediction = pred_cls(self.model, self.layout, k1)
            self.history = TorqueHistory(config.delay, robot.u_max)
        self.chain = FallbackChain(self.stages())
        if self.fused is not None:  # the fused kernel's closure answers step() (see FusedStep._bind)
            self.step = self.fused.step
        self.reset(np.zeros(2 * robot.n))

    # -- the optimisers, in fallback order -----------------------------------------------------------
    def stages(self) -> list[Stage]:
        """(label, solve) pairs tried in order."""
        raise NotImplementedError

    def fused_mode(self) -> int:
        """What the fused EDDM kernel runs before the Python chain: here only the preparation."""
        return fm.MODE_PREPARE

    def _npla(self, prob: StepProblem):  # noqa: ANN202
        return solve_npla(prob, self.layout, self.prediction)

    def _npln(self, prob: StepProblem):  # noqa: ANN202
        return solve_npln(prob, self.layout, self.prediction)

    def _ensured(self, solve):  # noqa: ANN001, ANN202 - a stage that first makes sure the NPL data exist
        def run(prob: StepProblem):  # noqa: ANN202
            self.prediction.ensure(prob)
            return solve(prob)

        return run

    # -- verbs ---------------------------------------------------------------------------------------
    @property
    def _plan(self) -> np.ndarray | None:
        """The last optimiser's plan as returned (n for MPC-NPLa, n Nu otherwise); None after a fallback."""
        return self.fused.plan() if self.fused is not None else self.__plan

    @_plan.setter
    def _plan(self, plan: np.ndarray | None) -> None:
        self.__plan = plan

    @property
    def last_problem(self) -> StepProblem | None:
        """The problem of the last step (state, v(k), torque history, references, free trajectory).

        On the fused path it is built from the kernel's workspace when asked for (once per sample),
        unless the Python optimisers ran on it (they keep the one they solved).
        """
        fused = self.fused
        if fused is not None:
            k = fused.k  # the samples computed since reset
            if k == 0:
                return None
            if self._last_problem is None or self._last_problem.k != k - 1:
                self._last_problem = fused.problem(committed=True)
        return self._last_problem

    @last_problem.setter
    def last_problem(self, prob: StepProblem | None) -> None:
        self._last_problem = prob

    @property
    def last_plan(self) -> np.ndarray | None:
        """Increments ``dU`` (n Nu,) [N m] behind the last torque; None before a step or after a fallback.

        For MPC-NPLa only the applied (trimmed) first move is planned; later moves read 0.
        """
        plan = self._plan
        if plan is None:
            return None
        out = np.zeros(self.layout.nv)
        out[: len(plan)] = plan
        return out

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Forget the past: the arm is at ``x0`` (2n,) and every earlier torque was ``u_prev`` (n,) [N m].

        ``u_prev`` (default 0) is clipped to the torque limits; it fills the torque history (the
        torque acting before k = 0 and the ``d`` committed ones). v(0) = 0.
        """
        n = self.n
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (2 * n,) or not np.all(np.isfinite(x0)):
            raise EddmError(f"x0: must be a finite state [q; qd] of shape ({2 * n},), got {x0!r}")
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float)
            if up.shape != (n,) or not np.all(np.isfinite(up)):
                raise EddmError(f"u_prev: must be a finite torque of shape ({n},) [N m], got {u_prev!r}")
        self.history.reset(u_prev)
        self.estimator.reset()
        self.prediction.reset()
        self.layout.reset()
        if self.fused is not None:
            self.fused.reset()
        self._k = 0
        self._plan = None
        self.last_problem = None

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k)`` (2n,) and the reference window (rows k..k+N) -> torque u(k) [N m].

        With the fused EDDM kernel the instance's ``step`` is :class:`FusedStep`'s (bound by the
        constructor); this method then delegates to it.
        """
        if self.fused is not None:
            return self.fused.step(x, ref)
        t0 = _now()
        lay = self.layout
        N, n = lay.N, lay.n
        xs = tuple(x.tolist()) if type(x) is np.ndarray else tuple(float(a) for a in x)
        if len(xs) != 2 * n:
            raise EddmError(f"x: must be a state [q; qd] of shape ({2 * n},), got {x!r}")
        hist = self.history
        v = self.estimator.update(xs, hist.acted)
        q = ref.q
        if len(q) <= N:
            raise EddmError(
                f"ref: the reference window needs N + 1 = {N + 1} rows (samples k..k+N), got {len(q)}"
            )
        if lay.tpow is None:
            Yref = np.asarray(q[1 : N + 1], dtype=float).ravel()
        else:
            r0 = np.asarray(q[0], dtype=float)
            Yref = (r0 + lay.tpow * (np.array(xs[:n]) - r0)).ravel()
        prob = StepProblem(self._k, xs, v, hist.last, hist.rows, Yref, lay.up_t_buf)
        t_free = t_lin = 0
        pred = self.prediction
        if self.uses_npl:
            pred.free(prob)
            t1 = _now()
            t_free = t1 - t0
            if pred.due(self._k):
                pred.linearise(prob)
            t2 = _now()
            t_lin = t2 - t1
        else:
            t2 = _now()
            t_free = t2 - t0
        self.last_problem = prob
        res, fallback, fell_back = self.chain(prob)
        umax = lay.umax
        ru = res.u
        u = tuple([min(max(ru[j], -umax[j]), umax[j]) for j in range(n)])
        hist.push(u)
        self._k += 1
        self._plan = None if fell_back else res.plan
        t3 = _now()
        diag = Diagnostics(  # positional, in the field order of Diagnostics (the hot path)
            res.status,
            res.iterations,
            res.active,
            t_free * 1e-3,
            t_lin * 1e-3,
            (t3 - t2) * 1e-3,
            res.predicted.reshape(N, n) if res.predicted is not None else None,
            fallback,
            res.cost,
            fell_back,
        )
        return StepResult(np.array(u), diag)


class MpcNPLa(MpcController):
    """MPC-NPLa (§2.4): nonlinear free trajectory, linearisation, (24) or K1 of (30)-(31), trimming (Fig. 1).

    Rate and amplitude limits are met by trimming du(k) then u(k); output limits are not enforced.
    """

    name: ClassVar[str] = "mpc-npla"

    def stages(self) -> list[Stage]:
        return [("mpc-npla", self._npla)]

    def fused_mode(self) -> int:
        return fm.MODE_NPLA


class MpcNPLn(MpcController):
    """MPC-NPLn (§2.3): nonlinear free trajectory, linearisation, QP (23) on the chosen backend.

    Falls back to MPC-NPLa, then to holding u(k-1), if the QP fails.
    """

    name: ClassVar[str] = "mpc-npln"

    def stages(self) -> list[Stage]:
        return [("mpc-npln", self._npln), ("mpc-npla", self._npla)]

    def fused_mode(self) -> int:
        solver = self.config.solver
        if solver == GOLDFARB_IDNANI:
            return fm.MODE_NPLN
        return fm.MODE_NPLN_EXT


class MpcNO(MpcController):
    """MPC-NO (§2.2): problem (7) with the nonlinear prediction (11)-(12), solved by Gauss-Newton SQP.

    Falls back to MPC-NPLn, MPC-NPLa, then to holding u(k-1). Timing split: t_free_us is v(k) and
    the reference, t_lin_us is 0, t_opt_us is the whole SQP (its rollouts include the free one).
    """

    name: ClassVar[str] = "mpc-no"
    uses_npl: ClassVar[bool] = False
    interior_qp: ClassVar[bool] = False  # its SQP amplifies the warm-start change (ProxsuiteDense._interior)

    def _no(self, prob: StepProblem):  # noqa: ANN202
        return solve_no(prob, self.layout, self.prediction, self._plan)

    def fused_mode(self) -> int:
        return fm.MODE_NO if self.config.solver == GOLDFARB_IDNANI else fm.MODE_PREPARE

    def stages(self) -> list[Stage]:
        return [
            ("mpc-no", self._no),
            ("mpc-npln", self._ensured(self._npln)),
            ("mpc-npla", self._ensured(self._npla)),
        ]
