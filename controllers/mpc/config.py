"""Settings of the MPC controllers (§2, §3.1): horizons, weights, delay, linearisation period, limits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from controllers.base import check_config_keys
from controllers.qp import check_solver
from models.errors import ConfigError
from models.fast import resolve_kernel
from models.validation import check_flag, check_float, check_int, joint_values

NPLA_GAINS = ("auto", "solve", "k1")
"""How MPC-NPLa computes du(k): 'solve' = linear solve of (24) each sample, 'k1' = (31) with K1 of
(30) refreshed with the linearisation, 'auto' = 'solve' when nrlin == 1 else 'k1'."""


@dataclass(frozen=True)
class MpcConfig:
    """Settings of the MPC controllers; the defaults are the paper's (N=18, Nu=2 at Tc=5 ms, EDDM weights).

    Per-joint fields take one number (every joint) or one per joint; they are checked against the
    arm's number of joints when the controller is built.
    """

    N: int = 18
    """Prediction horizon N [samples], N >= Nu and N >= delay + 2."""
    Nu: int = 2
    """Control horizon Nu [samples], 1 <= Nu <= N."""
    psi: tuple[float, ...] = (10.0, 10.0)
    """Diagonal of the output weight Psi, per joint, > 0 [1/rad^2]."""
    lam: tuple[float, ...] = (1e-4, 1e-3)
    """Diagonal of the move weight Lambda, per joint, > 0 [1/(N m)^2]."""
    t_ref: float | None = None
    """Internal exponential reference (38)-(39) with 0 <= T_ref < 1; None = the known future reference."""
    disturbance_model: bool = True
    """Use the constant state disturbance v(k) of (9)-(11); False sets v = 0."""
    v_smoothing: float = 0.0
    """First-order filter of v(k), v_f(k) = s v_f(k-1) + (1 - s) v(k), 0 <= s < 1; 0 = the paper's (9)."""
    delay: int = 0
    """Computational delay d the MPC models via the augmented state (32) [samples], 0 <= d <= N - 2."""
    nrlin: int = 1
    """Linearisation (M, K1) refreshed every nrlin >= 1 samples (MPC-NPLa and MPC-NPLn; MPC-NO ignores it)."""
    npla_gain: str = "auto"
    """MPC-NPLa law: 'solve' = (24) each sample, 'k1' = (30)-(31), 'auto' = solve if nrlin == 1 else k1."""
    solver: str = "goldfarb-idnani"
    """QP backend: 'goldfarb-idnani' (the compiled dual active-set solver: the fastest, and free of BLAS,
    so its answers are the same bits on every x86-64 CPU), 'proxsuite' (dense API, warm-started),
    'daqp' (called directly) or any installed qpsolvers name."""
    du_max: tuple[float, ...] | None = None
    """Rate limits |du_i| <= du_max_i per sample, > 0 [N m]; None = no rate limit."""
    y_min: tuple[float, ...] | None = None
    """Soft lower output limits [rad]; None = none (MPC-NPLa does not enforce output limits)."""
    y_max: tuple[float, ...] | None = None
    """Soft upper output limits [rad]; None = none (MPC-NPLa does not enforce output limits)."""
    slack_penalty: float = 1e6
    """Penalty rho of the soft output limits, cost rho (sum(eps) + sum(eps^2)), > 0 [1/rad, 1/rad^2]."""
    qp_eps_abs: float = 1e-11
    """Absolute tolerance of the (Jacobi-scaled) QP, in (0, 1e-3]."""
    tol: float = 1e-8
    """MPC-NO: stop when the SQP step satisfies max|d| <= tol (1 + max u_max) [N m], in (0, 1e-2]."""
    max_iter: int = 50
    """MPC-NO: maximum number of SQP iterations (QP subproblems), >= 1."""
    warm_start: bool = False
    """MPC-NO: start from the shifted previous optimum instead of the constant U0 = u(k-1)."""
    kernel: str = "auto"
    """Implementation: 'python' (the readable reference path), 'compiled' (numba kernels, the same
    numbers to 1e-12) or 'auto' (compiled when numba is installed)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "N", check_int("N", self.N, 2, 10_000, " (the prediction horizon: N >= delay + 2)"))
        set_(self, "Nu", check_int("Nu", self.Nu, 1, int(self.N), " (1 <= Nu <= N)"))
        set_(self, "psi", joint_values(self.psi, "psi", unit=" [1/rad^2]"))
        set_(self, "lam", joint_values(self.lam, "lam", unit=" [1/(N m)^2]"))
        if self.t_ref is not None:
            set_(self, "t_ref", check_float("t_ref", self.t_ref, 0.0, 1.0, False, True))
        check_flag("disturbance_model", self.disturbance_model)
        set_(self, "v_smoothing", check_float("v_smoothing", self.v_smoothing, 0.0, 1.0, False, True))
        set_(self, "delay", check_int("delay", self.delay, 0, None, " samples"))
        if self.delay > self.N - 2:
            raise ConfigError(
                f"delay: the MPC models a delay of at most N - 2 = {self.N - 2} samples, got {self.delay}; "
                f"use N >= {self.delay + 2}"
            )
        set_(self, "nrlin", check_int("nrlin", self.nrlin, 1, 1_000_000))
        if self.npla_gain not in NPLA_GAINS:
            raise ConfigError(f"npla_gain: must be one of {', '.join(NPLA_GAINS)}, got {self.npla_gain!r}")
        check_solver(self.solver)
        if self.du_max is not None:
            set_(self, "du_max", joint_values(self.du_max, "du_max", unit=" [N m]"))
        for name in ("y_min", "y_max"):
            if getattr(self, name) is not None:
                set_(self, name, joint_values(getattr(self, name), name, positive=False, unit=" [rad]"))
        if self.y_min is not None and self.y_max is not None:
            lo, hi = self.y_min, self.y_max
            if len(lo) != len(hi) and 1 not in (len(lo), len(hi)):
                raise ConfigError(f"y_max: needs as many values as y_min, got y_min={lo}, y_max={hi}")
            m = max(len(lo), len(hi))
            if not all(a < b for a, b in zip(lo * m if len(lo) == 1 else lo, hi * m if len(hi) == 1 else hi)):
                raise ConfigError(f"y_max: must exceed y_min per joint, got y_min={lo}, y_max={hi}")
        set_(self, "slack_penalty", check_float("slack_penalty", self.slack_penalty, 0.0, 1e12, True, False, " [1/rad]"))
        set_(self, "qp_eps_abs", check_float("qp_eps_abs", self.qp_eps_abs, 0.0, 1e-3, True, False))
        set_(self, "tol", check_float("tol", self.tol, 0.0, 1e-2, True, False, " [-]"))
        set_(self, "max_iter", check_int("max_iter", self.max_iter, 1, 10_000))
        check_flag("warm_start", self.warm_start)
        resolve_kernel(self.kernel)

    def memory_bytes(self, n: int) -> int:
        """An upper estimate of the controller's arrays for an arm of ``n`` joints [bytes].

        The dense matrices grow with ``nN = n N`` (outputs over the horizon) and ``nv = n Nu``
        (increments): the dynamic matrix and its products (nN x nv), the Hessian, ``L`` and ``Lam``
        (nv x nv), the QP backend's KKT system ((nq + n_in)^2, nq = nv (+ n slacks), n_in = nv
        (+ nN per soft output limit)), and per-sample linearisations (n nN). In doubles:
        ``8 nN nv + 12 nv^2 + 6 (nq + n_in)^2 + 300 n nN``, fitted above measured peaks (growth of
        ru_maxrss over two steps, proxsuite: EDDM N = Nu = 100 ... 800 at 22-36 nv^2, N = 800 / Nu = 100,
        N = 1600 / Nu = 50, N = 2000 / Nu = 10, soft limits at N = Nu = 400 and N = 800 / Nu = 100;
        Panda N = 200 / Nu = 100; MPC-NO and MPC-NPLa at or below MPC-NPLn).
        """
        nN, nv = n * self.N, n * self.Nu
        limits = (self.y_min is not None) + (self.y_max is not None)
        nq = nv + (n if limits else 0)
        n_in = nv + nN * limits
        return 8 * (8 * nN * nv + 12 * nv * nv + 6 * (nq + n_in) ** 2 + 300 * n * nN)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MpcConfig:
        """Build from a mapping; unknown keys raise a ConfigError listing the valid ones."""
        check_config_keys(cls, values)
        return cls(**values)
