"""The MPC problem: its constant part (weights, limits, the QP's structure) and one sample's data.

Decision variables are the control increments ``dU = [du(k|k); ...; du(k+Nu-1|k)]`` [N m] of
(16), so ``u(k+p|k) = u(k-1) + sum_{j<=p} du(k+j|k)`` and inputs beyond ``Nu`` are held.
Stacked trajectories over the horizon are flat, sample-major:
``Y = [y_1(k+1), ..., y_n(k+1), y_1(k+2), ...]`` (nN,). The QP (23) is

    min_x  1/2 x' H x + g' x   s.t.   l <= C x <= u,   lb <= x <= ub

in ``x = [dU (n Nu); eps (n, with soft output limits)]``: rows ``L dU`` for the torque limits, then
the soft output rows, the rate limits as the box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.mpc.config import MpcConfig
from models.validation import per_joint

_INF = math.inf
ANSWER_TOL = 1e-6
"""A QP answer may violate a bound or constraint by at most this, relative to 1 + |bound| [N m or rad]."""


class MpcProblem:
    """What every sample's problem shares: sizes, weights, limits and the QP's structure (built once).

    Parameters
    ----------
    config : MpcConfig.
    n : number of joints (outputs and inputs).
    u_max : torque limits [N m], (n,).
    """

    def __init__(self, config: MpcConfig, n: int, u_max: np.ndarray) -> None:
        cfg = config
        N, Nu, d = cfg.N, cfg.Nu, cfg.delay
        self.config = cfg
        self.n, self.N, self.Nu, self.d = n, N, Nu, d
        nv = n * Nu
        self.nv = nv
        self.psi_j = per_joint(cfg.psi, n, "psi")
        self.lam_j = per_joint(cfg.lam, n, "lam")
        self.psi = np.tile(np.asarray(self.psi_j), N)
        """Psi's diagonal over the horizon (nN,)."""
        self.lam = np.tile(np.asarray(self.lam_j), Nu)
        """Lambda's diagonal over the control horizon (n Nu,)."""
        self.umax = np.asarray(u_max, dtype=float)
        self.du_max = per_joint(cfg.du_max, n, "du_max")
        self.y_min = per_joint(cfg.y_min, n, "y_min")
        self.y_max = per_joint(cfg.y_max, n, "y_max")
        self.tpow = None if cfg.t_ref is None else cfg.t_ref ** np.arange(1.0, N + 1.0)
        """T_ref^p, p = 1..N, of the internal reference (39), or None."""
        self.soft = self.y_min is not None or self.y_max is not None
        ns = n if self.soft else 0
        nq = nv + ns
        n_in = nv + n * N * ((self.y_max is not None) + (self.y_min is not None))
        self.qp_n, self.qp_n_in = nq, n_in
        self.rows_max = nv if self.y_max is not None else -1
        """First row of the soft y_max block in C, or -1."""
        self.rows_min = (nv + n * N * (self.y_max is not None)) if self.y_min is not None else -1
        """First row of the soft y_min block in C, or -1."""
        self.H = np.zeros((nq, nq))
        self.g = np.zeros(nq)
        self.C = np.zeros((n_in, nq))
        self.C[:nv, :nv] = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
        self.l = np.full(n_in, -_INF)
        self.u = np.full(n_in, _INF)
        du_t = np.tile(np.asarray(self.du_max), Nu) if self.du_max is not None else np.full(nv, _INF)
        self.lb = np.concatenate([-du_t, np.zeros(ns)])
        self.ub = np.concatenate([du_t, np.full(ns, _INF)])
        self.lb_tol = self.lb - ANSWER_TOL * (1.0 + np.abs(self.lb))
        self.ub_tol = self.ub + ANSWER_TOL * (1.0 + np.abs(self.ub))
        # Constraint tolerances, fixed per row: torque rows are at most 2 u_max in size, output rows a
        # few rad (limits minus predictions).
        self.c_tol = np.full(n_in, ANSWER_TOL * 11.0)
        self.c_tol[:nv] = ANSWER_TOL * (1.0 + 2.0 * np.tile(self.umax, Nu))
        rho = cfg.slack_penalty
        E = np.tile(np.eye(n), (N, 1))  # joint j's slack relaxes joint j's rows
        if ns:  # cost / 2 in the QP's 1/2 x'Hx + g'x form: slack block rho I and linear rho / 2
            self.H[nv:, nv:] = rho * np.eye(n)
            self.g[nv:] = 0.5 * rho
        if self.y_max is not None:
            self.C[nv : nv + n * N, nv:] = -E
        if self.y_min is not None:
            r = self.rows_min
            self.C[r : r + n * N, nv:] = E


@dataclass(frozen=True)
class SampleProblem:
    """One sample's problem as the controller solved it: what the optimisers were given."""

    k: int
    """Sample index since reset."""
    x: np.ndarray
    """Measured state x(k) (2n,)."""
    v: np.ndarray
    """Constant state disturbance v(k) of (9) (2n,)."""
    committed: np.ndarray
    """Torque history (d + 1, n) [N m]: acted over [k-1, k), committed for [k, k+1), ..., u(k-1)."""
    Yref: np.ndarray
    """Reference, or internal reference (39), over the horizon [rad] (nN,)."""
    Y0: np.ndarray | None
    """Free trajectory (13)-(14) [rad] (nN,), when the optimisers computed one."""

    @property
    def up(self) -> np.ndarray:
        """u(k-1), the last computed torque [N m] (n,)."""
        return self.committed[-1]
