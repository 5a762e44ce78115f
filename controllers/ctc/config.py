"""Settings of CTC-PID (40) and CTC-PID2dof (§3.3), and the triple-pole tuning."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from controllers.base import check_config_keys
from models.errors import ConfigError
from models.fast import resolve_kernel
from models.validation import check_flag, check_float, joint_values


def triple_pole_gains(
    alpha: Sequence[float],
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """PID gains ``(kp, kd, ki)`` placing one triple pole at ``-alpha_j`` per joint (§3.3).

    ``alpha``: pole magnitude per joint [1/s], (n,). Returns ``kp = 3 alpha^2`` [1/s^2],
    ``kd = 3 alpha`` [1/s], ``ki = alpha^3`` [1/s^3], each per joint, so that
    ``s^3 + kd s^2 + kp s + ki = (s + alpha)^3``.
    """
    a = [float(v) for v in alpha]
    return tuple(3.0 * v * v for v in a), tuple(3.0 * v for v in a), tuple(v**3 for v in a)


MAX_ALPHA = 1e5  # [1/s]
"""Largest pole magnitude accepted: far beyond any sampling rate here (Tc >= 1e-4 s, Nyquist 3e4 rad/s),
and small enough that ki = alpha^3 stays a finite float (1e308 overflowed)."""


@dataclass(frozen=True)
class CtcPidConfig:
    """Settings of CTC-PID (40); defaults are the paper's Table 3 tuning."""

    alpha: tuple[float, ...] = (18.0, 20.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets every joint."""
    coulomb_compensation: bool = True
    """Include the Coulomb part of F(qd) (35), signed by the measured velocity."""
    anti_windup: bool = False
    """Conditional integration: freeze a joint's integral while its torque is driven into saturation."""
    coulomb_deadband: float = 0.0
    """Coulomb compensation acts only where |qd_j| exceeds this [rad/s]; 0 is the paper's sgn(qd)."""
    kernel: str = "auto"
    """'compiled' (numba), 'python' (the kernels' Python source at the entry point, the same numbers) or
    'auto' (compiled when numba is installed)."""

    def __post_init__(self) -> None:
        alpha = joint_values(self.alpha, "alpha", unit=" [1/s]")
        if max(alpha) > MAX_ALPHA:
            raise ConfigError(
                f"alpha: each value must be in (0, {MAX_ALPHA:g}] [1/s] (its cube is the integral gain), "
                f"got {self.alpha!r}"
            )
        object.__setattr__(self, "alpha", alpha)
        resolve_kernel(self.kernel)
        check_flag("coulomb_compensation", self.coulomb_compensation)
        check_flag("anti_windup", self.anti_windup)
        deadband = check_float("coulomb_deadband", self.coulomb_deadband, 0.0, 1e3, unit=" [rad/s]")
        object.__setattr__(self, "coulomb_deadband", deadband)

    @property
    def gains(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """``(kp, kd, ki)`` per joint from :func:`triple_pole_gains` [1/s^2], [1/s], [1/s^3]."""
        return triple_pole_gains(self.alpha)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CtcPidConfig:
        """A config from a mapping; unknown keys raise ConfigError listing the valid ones."""
        check_config_keys(cls, dict(d))
        return cls(**d)


@dataclass(frozen=True)
class CtcPid2dofConfig(CtcPidConfig):
    """Settings of CTC-PID2dof: CTC-PID (40) behind a first-order setpoint prefilter (Table 4).

    The CTC-PID fields are inherited; only the tuning default differs (alpha = 16, 16, from the
    settling time t_s = 0.5 s).
    """

    alpha: tuple[float, ...] = (16.0, 16.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets every joint."""
    t_f: float = 0.15
    """Time constant T_F of the prefilter 1/(T_F s + 1) on each joint's reference, T_F > 0 [s]."""
    feedforward: bool = True
    """Take the reference velocity and acceleration from the filter state (ASSUMPTIONS.md §7);
    False feeds the filtered position only (zero velocity and acceleration references)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_flag("feedforward", self.feedforward)
        object.__setattr__(self, "t_f", check_float("t_f", self.t_f, 0.0, 1e3, lo_open=True, unit=" [s]"))
