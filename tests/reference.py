"""A plain NumPy statement of the paper's equations, to hold the kernels to (tests only).

- the EDDM's Euler model (3) with viscous friction, from the readable (33)-(36) of
  :mod:`models.eddm.analytic`, and Jacobians by central differences;
- the delay-augmented model (32), the step response (22) and the dynamic matrix (21) by their
  definitions (matrix powers and block Toeplitz structure);
- MPC-NO's problem (7) with the prediction (11)-(12): its cost, gradient, KKT residual.

Nothing here is fast or clever. Tests compare optimisers by cost and KKT residual, not by their
iterates: MPC-NO's cost is flat at its optimum, so two exact implementations that round differently
stop at points up to ~1e-6 N m apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from models.eddm import analytic
from models.eddm.params import NOMINAL, LumpedParams


# -- the prefilter of CTC-PID2dof -----------------------------------------------------------------------
class SetpointPrefilter:
    """First-order lag ``1/(T_F s + 1)`` per joint, discretised exactly for a held input (ASSUMPTIONS.md §7):
    ``r_f(k+1) = a r_f(k) + (1 - a) r(k)``, ``a = exp(-Tc / T_F)``; the derivatives at ``k Tc+``,
    ``rd_f = (r(k) - r_f(k)) / T_F`` and ``rdd_f = -rd_f / T_F``. :meth:`step` returns r_f(k), rd_f(k),
    rdd_f(k) and advances the state."""

    def __init__(self, t_f: float, Tc: float) -> None:
        self.t_f, self.Tc = float(t_f), float(Tc)
        self.a = float(np.exp(-self.Tc / self.t_f))
        self.state = np.zeros(0)

    def reset(self, r0) -> None:  # noqa: ANN001
        self.state = np.asarray(r0, dtype=float).copy()

    def step(self, r):  # noqa: ANN001, ANN201
        r = np.asarray(r, dtype=float)
        f = self.state
        rd = (r - f) / self.t_f
        self.state = self.a * f + (1.0 - self.a) * r
        return f, rd, -rd / self.t_f


# -- the model -------------------------------------------------------------------------------------------
def eddm_f(x, u, T: float, params: LumpedParams = NOMINAL, tau=(0.0, 0.0)) -> np.ndarray:  # noqa: ANN001
    """One explicit Euler step (3) of period T with viscous friction only: ``[q + T qd; qd + T qdd]`` (4,),
    ``qdd = M^-1 (u + tau - C qd - Fv qd - g)`` (``tau``: an extra torque)."""
    x = np.asarray(x, dtype=float)
    q, qd = x[:2], x[2:]
    qdd = analytic.forward_dynamics(params, q, qd, np.asarray(u, dtype=float) + np.asarray(tau), coulomb=False)
    return np.concatenate([q + T * qd, qd + T * qdd])


def jacobians_fd(f, x, u, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """``A = df/dx`` and ``B = df/du`` of ``f(x, u)`` by central differences."""
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    A = np.column_stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(len(x))])
    B = np.column_stack([(f(x, u + h * e) - f(x, u - h * e)) / (2 * h) for e in np.eye(len(u))])
    return A, B


def augment_delay(A: np.ndarray, B: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """The delay-augmented linear model (32): state ``[x; z_1; ...; z_d]``, ``z_1`` the torque acting now,
    ``z_d = u(k-1)``; ``x+ = A x + B z_1``, ``z_i+ = z_(i+1)``, ``z_d+ = u``."""
    if d == 0:
        return A, B
    nx, nu = B.shape
    m = nx + nu * d
    Aa = np.zeros((m, m))
    Aa[:nx, :nx] = A
    Aa[:nx, nx : nx + nu] = B
    for i in range(d - 1):
        r = nx + nu * i
        Aa[r : r + nu, r + nu : r + 2 * nu] = np.eye(nu)
    Ba = np.zeros((m, nu))
    Ba[m - nu :] = np.eye(nu)
    return Aa, Ba


def step_response(A: np.ndarray, B: np.ndarray, N: int, n: int) -> np.ndarray:
    """The blocks ``M_i = C (I + A + ... + A^(i-1)) B`` of (22), i = 1..N, with ``C = [I_n 0]``: (N, n, nu)."""
    S = np.zeros_like(A)
    out = []
    for i in range(N):
        S = S + np.linalg.matrix_power(A, i)
        out.append((S @ B)[:n])
    return np.array(out)


def dynamic_matrix(blocks: np.ndarray, Nu: int) -> np.ndarray:
    """M (21) from the step-response blocks (N, n, nu): block (p, j) is ``M_(p - j + 1)`` for p >= j."""
    N, n, nu = blocks.shape
    M = np.zeros((N * n, Nu * nu))
    for p in range(N):
        for j in range(min(p + 1, Nu)):
            M[p * n : (p + 1) * n, j * nu : (j + 1) * nu] = blocks[p - j]
    return M


@dataclass(frozen=True)
class NoProblem:
    """One sample of (7): what the controller knew at sample k.

    ``step(x, u) -> x+`` is the Euler model (3) (2n,) at Tc; ``committed`` the torque history
    [acted over [k-1, k), committed for [k, k+1), ..., u(k-1)] (d + 1 rows, n).
    """

    step: object
    x: np.ndarray  # x(k) (2n,)
    v: np.ndarray  # v(k) of (9) (2n,)
    committed: np.ndarray  # (d + 1, n) [N m]
    Yref: np.ndarray  # (N, n) [rad]
    psi: np.ndarray  # (n,)
    lam: np.ndarray  # (n,)
    Nu: int
    u_max: np.ndarray  # (n,) [N m]
    du_max: np.ndarray | None = None  # (n,) [N m]
    y_max: np.ndarray | None = None  # (n,) [rad], soft
    y_min: np.ndarray | None = None  # (n,) [rad], soft
    rho: float = 1e6  # soft-limit penalty

    @property
    def n(self) -> int:
        return len(self.psi)

    @property
    def N(self) -> int:
        return len(self.Yref)

    @property
    def d(self) -> int:
        return len(self.committed) - 1


def problem_of(ctrl, step) -> NoProblem:  # noqa: ANN001 - an MpcController after a step
    """The problem the controller solved at its last step (EDDM or any arm, ``step`` its Euler model)."""
    prob, pb = ctrl.last_problem, ctrl.problem

    def vec(a):  # noqa: ANN001, ANN202
        return None if a is None else np.asarray(a, dtype=float)

    return NoProblem(
        step, prob.x, prob.v, prob.committed, prob.Yref.reshape(pb.N, pb.n),
        np.asarray(pb.psi_j, dtype=float), np.asarray(pb.lam_j, dtype=float), pb.Nu,
        np.asarray(pb.umax), vec(pb.du_max), vec(pb.y_max), vec(pb.y_min), pb.config.slack_penalty,
    )  # fmt: skip


def torques(p: NoProblem, z: np.ndarray) -> np.ndarray:
    """u(k+p|k) (N, n) acting over [k+p, k+p+1) for increments z (n Nu,): committed ones first (delay)."""
    dec = p.committed[-1] + np.cumsum(np.asarray(z, dtype=float).reshape(p.Nu, p.n), axis=0)
    return np.array([p.committed[i + 1] if i < p.d else dec[min(i - p.d, p.Nu - 1)] for i in range(p.N)])


def outputs(p: NoProblem, z: np.ndarray) -> np.ndarray:
    """Y (N, n): x(k+p+1|k) = f(x(k+p|k), u(k+p|k)) + v(k) (11), y = q (12)."""
    x = p.x.copy()
    Y = np.empty((p.N, p.n))
    for i, u in enumerate(torques(p, z)):
        x = np.asarray(p.step(x, u), dtype=float) + p.v
        Y[i] = x[: p.n]
    return Y


def cost(p: NoProblem, z: np.ndarray, penalty: bool = True) -> float:
    """J(k) of (7), with the soft output limits' penalty rho (sum eps + sum eps^2), eps per joint the
    largest violation over the horizon, unless ``penalty`` is False."""
    z = np.asarray(z, dtype=float).reshape(p.Nu, p.n)
    Y = outputs(p, z.ravel())
    J = float(np.sum(p.psi * (p.Yref - Y) ** 2) + np.sum(p.lam * z**2))
    for lim, sign in ((p.y_max, 1.0), (p.y_min, -1.0)) if penalty else ():
        if lim is not None:
            eps = np.maximum(0.0, (sign * (Y - lim)).max(axis=0))
            J += p.rho * float(eps.sum() + eps @ eps)
    return J


def gradient(p: NoProblem, z: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """dJ/dz of the smooth part of (7) (no soft-limit penalty) by central differences [1/(N m)]."""
    z = np.asarray(z, dtype=float)
    g = np.empty_like(z)
    for i in range(len(z)):
        e = np.zeros_like(z)
        e[i] = h
        g[i] = (cost(p, z + e, False) - cost(p, z - e, False)) / (2 * h)
    return g


def output_jacobian(p: NoProblem, z: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """dY/dz (N n, n Nu) by central differences [rad/(N m)]."""
    z = np.asarray(z, dtype=float)
    cols = []
    for i in range(len(z)):
        e = np.zeros_like(z)
        e[i] = h
        cols.append(((outputs(p, z + e) - outputs(p, z - e)) / (2 * h)).ravel())
    return np.array(cols).T


def constraints(p: NoProblem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hard limits of (7) as rows A z <= b: torques -u_max <= u(k+p|k) <= u_max and rates |du| <= du_max."""
    n, Nu = p.n, p.Nu
    L = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
    up = np.tile(p.committed[-1], Nu)
    umax = np.tile(p.u_max, Nu)
    rows, rhs = [L, -L], [umax - up, umax + up]
    if p.du_max is not None:
        I = np.eye(n * Nu)
        du = np.tile(p.du_max, Nu)
        rows += [I, -I]
        rhs += [du, du]
    return np.vstack(rows), np.concatenate(rhs)


def kkt_residual(p: NoProblem, z: np.ndarray, active_tol: float = 1e-7) -> float:
    """max |grad J + A_act' mu| over mu >= 0 [1/(N m)], for the hard limits active at z (within
    active_tol of their bound, relative to 1 + |bound|) and the soft output limits met or exceeded
    (a multiplier of the penalty's subgradient): 0 at a KKT point of (7), up to the difference
    quotient's error."""
    z = np.asarray(z, dtype=float)
    g = gradient(p, z)
    A, b = constraints(p, z)
    rows = [A[A @ z >= b - active_tol * (1.0 + np.abs(b))]]
    Y = outputs(p, z).ravel()
    for lim, sign in ((p.y_max, 1.0), (p.y_min, -1.0)):
        if lim is not None:
            hit = sign * (Y - np.tile(lim, p.N)) >= -active_tol * (1.0 + np.abs(np.tile(lim, p.N)))
            if hit.any():
                rows.append(sign * output_jacobian(p, z)[hit])
    act = np.vstack(rows)
    if not len(act):
        return float(np.abs(g).max())
    mu, _ = nnls(act.T, -g)
    return float(np.abs(g + act.T @ mu).max())


def hessian_norm(p: NoProblem, z: np.ndarray) -> float:
    """||2 (J' Psi J + Lam)||_2 with J = dY/dz by central differences: the curvature of (7) at z."""
    Jy = output_jacobian(p, z)
    W = np.tile(p.psi, p.N)
    H = 2.0 * (Jy.T @ (W[:, None] * Jy) + np.diag(np.tile(p.lam, p.Nu)))
    return float(np.linalg.norm(H, 2))
