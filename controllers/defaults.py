"""Default tuning: the paper's for the EDDM arm, and derived from the arm for any other (no hand tuning).

- Prediction horizon: the paper's N for Tc in {10, 5, 2.5} ms (12, 18, 26), else
  ``ceil(HORIZON_S / Tc)``: the same 0.09 s horizon.
- MPC weights on an arm other than the EDDM: ``psi_j = PSI`` [1/rad^2] on every joint, and
  ``lam_j = psi_j * LAMBDA_SCALE * (T_h^2 / (2 M_jj))^2`` [1/(N m)^2], with ``T_h = N Tc`` and
  ``M_jj`` the diagonal of M(q) at the run's start configuration (else the middle of the ranges): a torque increment on joint j
  then weighs as much as the position error it makes within the horizon (``T_h^2 / (2 M_jj)``
  rad per N m), times LAMBDA_SCALE. (For the EDDM this rule gives 1.3e-5 and 7.9e-3 where the
  paper tuned 1e-4 and 1e-3; the paper's stay its defaults.)
- CTC-PID on an arm other than the EDDM: a triple pole at ``ALPHA`` rad/s on every joint
  (closed-loop bandwidth about ALPHA / 2 rad/s), CTC-PID2dof at ``ALPHA_2DOF``.
"""

from __future__ import annotations

import math

import numpy as np

from models.robot import RobotModel

PAPER_N = {0.01: 12, 0.005: 18, 0.0025: 26}
"""The paper's prediction horizon for each sampling period (Table 5)."""
HORIZON_S = 0.09  # [s]
"""The prediction horizon in seconds behind PAPER_N (N Tc ~= 0.09 s), used for other Tc [s]."""
PSI = 10.0  # [1/rad^2]
"""Output weight of every joint of an arm other than the EDDM (the paper's value)."""
LAMBDA_SCALE = 0.1
"""Move weight relative to the position error a torque increment makes within the horizon."""
V_SMOOTHING = 0.5
"""First-order smoothing of v(k) on an arm other than the EDDM (the paper's v(k), smoothing 0, stays the
EDDM default). Without it the Menagerie Gen3, whose model has no armature, oscillates into
divergence: joints 1 and 3 have nearly aligned axes and form a mode of 6e-4 kg m^2."""
ALPHA = 20.0  # [1/s]
"""CTC-PID triple-pole magnitude for an arm other than the EDDM [1/s]."""
ALPHA_2DOF = 16.0  # [1/s]
"""CTC-PID2dof triple-pole magnitude for an arm other than the EDDM [1/s] (the paper's)."""


def default_horizon(Tc: float) -> int:
    """The paper's N for Tc in {0.01, 0.005, 0.0025} s, else ceil(0.09 s / Tc)."""
    for tc, n in PAPER_N.items():
        if abs(Tc - tc) < 1e-12:
            return n
    return max(1, math.ceil(HORIZON_S / Tc - 1e-9))


def reference_configuration(robot: RobotModel) -> np.ndarray:
    """The middle of each joint's range (0 where unlimited) [rad], (n,)."""
    lo, hi = np.asarray(robot.q_min, dtype=float), np.asarray(robot.q_max, dtype=float)
    finite = np.isfinite(lo) & np.isfinite(hi)
    return np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)


def mpc_weights(
    robot: RobotModel, Tc: float, N: int, q0: np.ndarray | None = None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(psi, lam) per joint for an arm other than the EDDM (see the module docstring); M at q0 if given."""
    q = reference_configuration(robot) if q0 is None else np.asarray(q0, dtype=float)
    M = robot.mass_matrix(q)
    th = N * Tc
    gain = th * th / (2.0 * np.diag(M))  # [rad / (N m)]
    psi = tuple(PSI for _ in range(robot.n))
    lam = tuple(float(PSI * LAMBDA_SCALE * g * g) for g in gain)
    return psi, lam
