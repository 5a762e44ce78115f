"""CTC-PID (40) with triple-pole tuning, and CTC-PID2dof with a first-order setpoint prefilter (§3.3).

The law is :mod:`controllers.ctc.kernels`' (its docstring states it): on an exact model every joint's
error obeys ``e''' + kd e'' + kp e' + ki e = 0``; one triple real pole ``-alpha`` per joint gives
``kp = 3 alpha^2``, ``kd = 3 alpha``, ``ki = alpha^3``, i.e. ``(s + alpha)^3``.

Discrete-time conventions (period ``Tc``): the integral by the backward rectangle rule, updated with
the current error before it is used, ``I(-1) = 0`` after ``reset``; the torque clipped to
``|u_j| <= u_max_j`` after the law, a clipped joint reported as ``'u_max[j]'`` in
``Diagnostics.active``; ``C`` with the physically consistent ``C21 = +p3 sin(q2) qd1``
(ASSUMPTIONS.md §5). CTC-PID2dof's prefilter is exact for a held input (ASSUMPTIONS.md §7).

Diagnostics: status 'ok' (or 'failed', with zero torque and a fallback reason, when the state or
reference is not finite), 0 iterations, ``t_opt_us`` the time of the whole step [us]. The EDDM and
serial chains of hinges get their model terms in the kernel; any other arm's ``M(q)`` and bias come
from its RobotModel (Pinocchio), the law from the same kernel.
"""

from __future__ import annotations

import math
from time import perf_counter
from typing import ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult
from controllers.ctc import kernels as kc
from controllers.ctc.config import CtcPid2dofConfig, CtcPidConfig, triple_pole_gains
from models.errors import ConfigError
from models.fast import recorder, resolve_kernel, warm
from models.eddm.analytic import as_robot
from models.robot import RobotModel
from models.validation import per_joint

_diagnostics = recorder(Diagnostics)
_result = recorder(StepResult)


class _CtcPidLaw:
    """What CTC-PID and CTC-PID2dof share: the workspace, the model's terms, the step's record.

    Parameters
    ----------
    config : tuning and options.
    Tc : sampling period > 0 [s]; the integral's rectangle width (and the prefilter's step).
    robot : the controller's model (normally the nominal one, also under a parametric change).
    """

    name: ClassVar[str] = "ctc"
    two_dof: ClassVar[bool] = False

    def __init__(self, config: CtcPidConfig, Tc: float, robot: RobotModel | None) -> None:
        robot = as_robot(robot)
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        if not isinstance(robot, RobotModel):
            raise ConfigError(f"robot: must be a models.robot.RobotModel, got {type(robot).__name__}")
        self.config = config
        self.Tc = float(Tc)
        self.robot = robot
        self.n = n = robot.n
        self.horizon = 0
        kp, kd, ki = triple_pole_gains(per_joint(config.alpha, n, "alpha"))
        self.kp, self.kd, self.ki = kp, kd, ki
        """Gains 3 alpha^2 [1/s^2], 3 alpha [1/s], alpha^3 [1/s^3] per joint, (n,) each."""
        self.kernel = resolve_kernel(config.kernel)
        """'compiled' (numba) or 'python' (the kernels' Python source at the entry point)."""
        lay = kc.Layout(n)
        self._layout = lay
        W = np.zeros(lay.size)
        fc = config.coulomb_compensation
        for block, values in (
            (kc.KP, kp), (kc.KD, kd), (kc.KI, ki), (kc.UMAX, robot.u_max),
            (kc.FC_POS, robot.fc_pos if fc else np.zeros(n)), (kc.FC_NEG, robot.fc_neg if fc else np.zeros(n)),
        ):  # fmt: skip
            W[lay.block(block)] = values
        t_f = getattr(config, "t_f", None)
        scalars = (self.Tc, config.coulomb_deadband, float(config.anti_windup),
                   math.exp(-self.Tc / t_f) if t_f else 0.0, 1.0 / t_f if t_f else 0.0,
                   float(getattr(config, "feedforward", True)))  # fmt: skip
        W[lay.scalars :] = scalars
        self._W = W
        """The kernel's workspace: gains, limits, Coulomb levels, scalars, state, scratch."""
        self._P = robot.kernel_constants()
        """The model's kernel constants (the EDDM's, a chain's), or None: terms from the RobotModel."""
        python = self.kernel == "python"
        step = kc.ctc2dof_step if self.two_dof else kc.ctc_step
        self._kernel = getattr(step, "py_func", step) if python else step
        self._law = getattr(kc.law, "py_func", kc.law) if python else kc.law
        if self.kernel == "compiled":  # compile or load now (once per process and kind), not in a step
            kind = "generic" if self._P is None else ("eddm" if self._P.ndim == 1 else "chain")
            warm(f"controllers.ctc.kernels ({kind}{' 2dof' if self.two_dof else ''})", lambda: self._warm_up(n))
        self._active: dict[int, tuple[str, ...]] = {0: ()}

    def _warm_up(self, n: int) -> None:
        """One call of this controller's kernel on a copy of its workspace (the types of a real step)."""
        W, x, Q = self._W.copy(), np.zeros(2 * n), np.zeros((1, n))
        if self._P is None:
            kc.law(W, n, x, Q[0], Q[0], Q[0], np.eye(n), np.zeros(n))
        elif self.two_dof:
            self._kernel(self._P, W, x, Q)
        else:
            self._kernel(self._P, W, x, Q, Q, Q)

    @property
    def integral(self) -> tuple[float, ...]:
        """Integral of the error ``I(k)`` used at the last step [rad s], (n,)."""
        return tuple(self._W[self._layout.block(kc.INTEGRAL)].tolist())

    @property
    def prefilter_state(self) -> np.ndarray:
        """CTC-PID2dof's filtered reference r_f for the next step [rad], (n,)."""
        return self._W[self._layout.block(kc.FILTER)].copy()

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Zero the integral (CTC-PID2dof: start the prefilter at rest at ``x0[:n]`` [rad]); ``u_prev`` (n,)
        is not needed by this law."""
        lay = self._layout
        self._W[lay.block(kc.INTEGRAL)] = 0.0
        if self.two_dof:
            self._W[lay.block(kc.FILTER)] = np.asarray(x0, dtype=float)[: self.n]

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured ``x(k) = [q; qd]`` (2n,) and the reference at k (row 0) -> clipped torque [N m] (n,).

        CTC-PID takes the window's position, velocity and acceleration rows; CTC-PID2dof the position row
        only, through its prefilter, whose state it advances.
        """
        t0 = perf_counter()
        x = x if type(x) is np.ndarray and x.dtype == np.float64 else np.asarray(x, dtype=float)
        q = ref.q if type(ref.q) is np.ndarray else np.asarray(ref.q, dtype=float)
        if self._P is None:
            sat = self._law_generic(x, ref, q)
        elif self.two_dof:
            sat = self._kernel(self._P, self._W, x, q)
        else:
            qd = ref.qd if type(ref.qd) is np.ndarray else np.asarray(ref.qd, dtype=float)
            qdd = ref.qdd if type(ref.qdd) is np.ndarray else np.asarray(ref.qdd, dtype=float)
            sat = self._kernel(self._P, self._W, x, q, qd, qdd)
        if sat < 0:
            return self._failed(t0)
        active = self._active.get(sat)
        if active is None:
            active = self._active[sat] = tuple(f"u_max[{j}]" for j in range(self.n) if sat >> j & 1)
        u = self._W[self._layout.block(kc.TORQUE)].copy()
        diag = _diagnostics("ok", 0, active, 0.0, 0.0, (perf_counter() - t0) * 1e6, None, None, math.nan, False)
        return _result(u, diag)

    def _law_generic(self, x: np.ndarray, ref: Reference, q: np.ndarray) -> int:
        """The law on an arm the kernels do not model: M(q) and the bias from the RobotModel."""
        n = self.n
        qq, qd = x[:n], x[n:]
        if not np.all(np.isfinite(x)):
            return -1
        M = np.ascontiguousarray(self.robot.mass_matrix(qq), dtype=float)
        h = np.asarray(self.robot.bias(qq, qd) + self.robot.fv * qd, dtype=float)
        if self.two_dof:
            r, rd, rdd = np.empty(n), np.empty(n), np.empty(n)
            kc.prefilter(self._W, n, q[0], r, rd, rdd)
        else:
            r, rd, rdd = q[0], np.asarray(ref.qd[0], dtype=float), np.asarray(ref.qdd[0], dtype=float)
        return self._law(self._W, n, x, r, rd, rdd, M, h)

    def _failed(self, t0: float) -> StepResult:
        diag = Diagnostics(
            status="failed",
            t_opt_us=(perf_counter() - t0) * 1e6,
            fallback="non-finite torque (state or reference not finite): zero torque, PID state kept",
            degraded=True,
        )
        return StepResult(u=np.zeros(self.n), diagnostics=diag)


class CtcPid(_CtcPidLaw):
    """CTC-PID (40) with triple-pole PID tuning (§3.3, Table 3).

    Uses only row 0 of the reference window: ``q_ref(k)`` [rad], ``qd_ref(k)`` [rad/s],
    ``qdd_ref(k)`` [rad/s^2] (``horizon = 0``).
    """

    name: ClassVar[str] = "ctc-pid"

    def __init__(
        self, config: CtcPidConfig | None = None, Tc: float = 0.005, robot: RobotModel | None = None
    ) -> None:
        config = CtcPidConfig() if config is None else config
        if type(config) is not CtcPidConfig:
            raise ConfigError(f"config: must be a CtcPidConfig, got {type(config).__name__}")
        super().__init__(config, Tc, robot)


class CtcPid2dof(_CtcPidLaw):
    """CTC-PID2dof: CTC-PID (40) fed by a first-order prefilter of the position reference (Table 4).

    Each joint's ``q_ref(k)`` passes through the lag ``1/(T_F s + 1)`` (``T_F = config.t_f``); the law
    uses the filter's ``r_f(k)``, ``rd_f(k)``, ``rdd_f(k)`` as position, velocity and acceleration
    reference. The window's velocity and acceleration rows are ignored: the reference is treated as
    piecewise constant (held over each period). ``reset`` starts the filter at rest at the arm's
    positions ``x0[:n]``.
    """

    name: ClassVar[str] = "ctc-pid2dof"
    two_dof: ClassVar[bool] = True

    def __init__(
        self, config: CtcPid2dofConfig | None = None, Tc: float = 0.005, robot: RobotModel | None = None
    ) -> None:
        config = CtcPid2dofConfig() if config is None else config
        if not isinstance(config, CtcPid2dofConfig):
            raise ConfigError(f"config: must be a CtcPid2dofConfig, got {type(config).__name__}")
        super().__init__(config, Tc, robot)
