"""The paper's presets for the EDDM arm: reference levels, horizons per Tc, the disturbance names Cf, Zu, P1.

Where the paper is silent these are the documented assumptions of ``docs/ASSUMPTIONS.md``.
"""

from __future__ import annotations

from controllers.defaults import HORIZON_S, PAPER_N

DEFAULT_LEVELS = ((0.0, 0.0), (1.13, 1.10), (1.05, 2.86))
"""Reference levels [rad] (ASSUMPTIONS.md §1: inferred, not given by the paper)."""
DEFAULT_N = PAPER_N
"""The paper's prediction horizon for each sampling period (Table 5); HORIZON_S = 0.09 s otherwise."""
__all__ = ["DEFAULT_LEVELS", "DEFAULT_N", "HORIZON_S"]
ZU_TORQUE = 4.0  # [N m]
"""Zu: torque added to joint 2 from 1.25 s [N m]."""
ZU_TIME = 1.25  # [s]
"""Zu: the time from which the torque acts [s]."""
ZU_JOINT = 1
"""Zu acts on joint 2 (index 1)."""
DIST_ALIASES = {"none": "Cf", "nominal": "Cf", "Zu": "Cf+Zu", "P1": "Cf+P1"}
"""The paper's CTC-table names for the same plants (the EDDM plant always has its Coulomb friction)."""
MPC_WEIGHTS = {"psi": (10.0, 10.0), "lam": (1e-4, 1e-3)}
"""The paper's MPC weights (§3.1)."""
CTC_ALPHA = (18.0, 20.0)
"""The paper's CTC-PID triple-pole tuning (Table 3) [1/s]."""
CTC2DOF_ALPHA = (16.0, 16.0)
"""The paper's CTC-PID2dof tuning (Table 4) [1/s]."""
T_REF_STEP = 0.95
"""The internal-reference parameter T_ref used for step references (Table 2, Fig. 7)."""
