"""What every controller shares: the reference window it is given, its step result, its verbs."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from models.errors import ConfigError


@dataclass(frozen=True)
class Reference:
    """The reference as the loop hands it to a controller at sample k.

    Rows are samples ``k, k+1, ..., k+H`` where ``H = controller.horizon``.
    """

    q: np.ndarray
    """Joint position references [rad], (H+1, n)."""
    qd: np.ndarray
    """Joint velocity references [rad/s], (H+1, n)."""
    qdd: np.ndarray
    """Joint acceleration references [rad/s^2], (H+1, n)."""


@dataclass(frozen=True)
class Diagnostics:
    """What one controller step did (a frozen record, one per sample)."""

    status: str = "ok"
    """Solver outcome: 'ok', 'unconstrained', 'max_iter', 'failed', ... ."""
    iterations: int = 0
    """Solver iterations (QP or SQP); 0 for explicit laws."""
    active: tuple[str, ...] = ()
    """Names of active constraints, e.g. ('u_max[0]', 'du[1]', 'y_max[0]')."""
    t_free_us: float = 0.0
    """Time spent on the free (initial) trajectory [us]."""
    t_lin_us: float = 0.0
    """Time spent on linearisation and the dynamic matrix [us]."""
    t_opt_us: float = 0.0
    """Time spent on optimisation / the control law [us]."""
    predicted: np.ndarray | None = None
    """Predicted outputs y(k+p|k), p = 1..N, for the applied solution [rad], (N, n)."""
    fallback: str | None = None
    """Which fallback produced u, with the reason (or a note of what the solver had to do), or None."""
    cost: float = math.nan
    """Value of the controller's cost at the returned solution (MPC only)."""
    degraded: bool = False
    """True when u did not come from the controller's own law or first optimiser (a fallback or a hold)."""


@dataclass(frozen=True)
class StepResult:
    """A controller's output at one sample."""

    u: np.ndarray
    """Torque to apply, within limits [N m], (n,)."""
    diagnostics: Diagnostics


class Controller(Protocol):
    """The verbs of every controller."""

    name: ClassVar[str]
    horizon: int
    """How many future reference samples ``step`` needs (0 for CTC)."""

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Forget the past; the arm is at ``x0`` (2n,) and the last torque was ``u_prev`` (n,)."""

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured state ``x(k) = [q; qd]`` (2n,) and the reference window -> torque (n,) and diagnostics."""


def check_config_keys(config_cls: type, values: dict[str, Any]) -> None:
    """Raise a ConfigError naming the first unknown key and listing the valid ones."""
    names = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(
            f"{unknown[0]}: unknown option for {config_cls.__name__}; valid: {', '.join(sorted(names))}"
        )
