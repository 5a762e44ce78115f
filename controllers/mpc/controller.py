"""The MPC controllers (§2) over any supported arm: MPC-NO, MPC-NPLn, MPC-NPLa.

Each is the same assembly, chosen once at construction: the model's kernel constants
(:func:`models.fast.kernel_model`: the EDDM's analytic model or a serial chain), the constant
problem (:class:`controllers.mpc.problem.MpcProblem`) and the step engine
(:class:`controllers.mpc.engine.StepEngine`) that runs one kernel call per sample with the
controller's chain of optimisers. ``step`` is an ordinary method.

Timing (ASSUMPTIONS.md §4): with a computational delay of ``d`` samples the torque computed at
sample k acts over ``[k+d, k+d+1)``. No MuJoCo here.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from controllers.base import Reference, StepResult
from controllers.mpc import sample
from controllers.mpc import workspace as ws
from controllers.mpc.config import MpcConfig
from controllers.mpc.engine import StepEngine
from controllers.mpc.problem import MpcProblem, SampleProblem
from models.eddm.params import LumpedParams
from models.errors import ConfigError, EddmError
from models.fast import kernel_model, resolve_kernel, warm, warm_up
from models.eddm.analytic import as_robot
from models.robot import RobotModel


class MpcController:
    """What MPC-NO, MPC-NPLn and MPC-NPLa share; subclasses name their chain of optimisers.

    Parameters
    ----------
    config : MpcConfig (per-joint fields checked against the robot's n joints).
    Tc : sampling period [s] (also the Euler step of the prediction model).
    robot : the controller's model of the arm (normally the nominal one); None or a LumpedParams
        means the EDDM's analytic model (with those parameters).
    """

    name: ClassVar[str] = "mpc"
    stages: ClassVar[tuple[int, ...]] = ()
    """The optimisers tried in order (``controllers.mpc.workspace.STAGE_*``); then u(k-1) is held."""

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
        """'compiled' (the numba kernels) or 'python' (their Python source at the entry points)."""
        model = kernel_model(robot, Tc, self.name)
        if self.kernel == "compiled":  # load the kernels now, not in the first (timed) step; once per process
            warm_up(("controllers.qp.kernels", *model.kernel_modules))
            warm(f"controllers.mpc.sample ({model.kernel_modules[0]})", lambda: sample.warm_up(model.P))
        self.Tc = float(Tc)
        self.n = robot.n
        self.horizon = config.N
        self.problem = MpcProblem(config, robot.n, robot.u_max)
        k1 = config.npla_gain == "k1" or (config.npla_gain == "auto" and config.nrlin > 1)
        uses_npl = self.stages[0] != ws.STAGE_NO
        self.engine = StepEngine(config, self.problem, model.P, self.Tc, self.stages, uses_npl, k1, self.kernel)
        self.reset(np.zeros(2 * robot.n))

    # -- verbs ---------------------------------------------------------------------------------------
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
        self.engine.reset(u_prev)

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k)`` (2n,) and the reference window (rows k..k+N) -> torque u(k) [N m]."""
        return self.engine.step(x, ref)

    @property
    def last_plan(self) -> np.ndarray | None:
        """Increments ``dU`` (n Nu,) [N m] behind the last torque; None before a step or after a fallback.

        For MPC-NPLa only the applied (trimmed) first move is planned; later moves read 0.
        """
        plan = self.engine.plan()
        if plan is None:
            return None
        out = np.zeros(self.problem.nv)
        out[: len(plan)] = plan
        return out

    @property
    def last_problem(self) -> SampleProblem | None:
        """The problem of the last step (state, v(k), torque history, references, free trajectory)."""
        return self.engine.last_problem()


class MpcNPLa(MpcController):
    """MPC-NPLa (§2.4): nonlinear free trajectory, linearisation, (24) or K1 of (30)-(31), trimming (Fig. 1).

    Rate and amplitude limits are met by trimming du(k) then u(k); output limits are not enforced.
    """

    name: ClassVar[str] = "mpc-npla"
    stages = (ws.STAGE_NPLA,)


class MpcNPLn(MpcController):
    """MPC-NPLn (§2.3): nonlinear free trajectory, linearisation, QP (23) on the chosen backend.

    Falls back to MPC-NPLa, then to holding u(k-1), if the QP fails.
    """

    name: ClassVar[str] = "mpc-npln"
    stages = (ws.STAGE_NPLN, ws.STAGE_NPLA)


class MpcNO(MpcController):
    """MPC-NO (§2.2): problem (7) with the nonlinear prediction (11)-(12), solved by Gauss-Newton SQP.

    Falls back to MPC-NPLn, MPC-NPLa, then to holding u(k-1). Timing split: t_free_us is v(k) and
    the reference, t_lin_us is 0, t_opt_us is the whole SQP (its rollouts include the free one).
    """

    name: ClassVar[str] = "mpc-no"
    stages = (ws.STAGE_NO, ws.STAGE_NPLN, ws.STAGE_NPLA)
