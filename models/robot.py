"""The controllers' model of an n-joint rigid arm (1): M(q), C(q, qd) qd + g(q), F(qd) and the Euler model (3).

A :class:`RobotModel` is what every controller is built on; it never imports MuJoCo. Two
implementations exist: :class:`models.eddm.analytic.EddmAnalytic` (the paper's two-link model in
scalar arithmetic) and :class:`models.pinocchio_model.PinocchioModel` (any arm given as MJCF,
through Pinocchio). The discrete model (3) of period ``Tc`` is :meth:`RobotModel.discrete`, an
:class:`EulerModel`: one Euler step, the free trajectory (13), the analytic Jacobians (19)-(20)
and a rollout with exact sensitivities for MPC-NO. The generic implementations here work for any
model from its continuous-time pieces; a model may override any of them with a faster kernel
that gives the same numbers.

Conventions: ``n`` joints; state ``x = [q; qd]`` (2n,) [rad], [rad/s]; torque ``u`` (n,) [N m];
output ``y = q``. Trajectories are time first, ``(samples, n)``. Friction (35) is viscous
``fv * qd`` plus Coulomb ``fc_pos`` for ``qd > deadband``, ``-fc_neg`` for ``qd < -deadband``,
0 otherwise (:func:`coulomb`, the one sign rule of the project).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from models.errors import ConfigError


def coulomb(w: float, fc_pos: float, fc_neg: float, deadband: float = 0.0) -> float:
    """Coulomb friction torque of one joint at velocity ``w`` [rad/s]: +fc_pos, -fc_neg or 0 [N m].

    ``sgn(0) = 0``; with ``deadband > 0`` the torque is 0 for ``|w| <= deadband``.
    """
    if w > deadband:
        return fc_pos
    if w < -deadband:
        return -fc_neg
    return 0.0


def coulomb_vector(qd: np.ndarray, fc_pos: np.ndarray, fc_neg: np.ndarray, deadband: float = 0.0) -> np.ndarray:
    """:func:`coulomb` for every joint, (n,) [N m]."""
    qd = np.asarray(qd, dtype=float)
    return np.where(qd > deadband, fc_pos, np.where(qd < -deadband, -fc_neg, 0.0))


class RobotModel(ABC):
    """Continuous-time rigid-arm model (1) with n joints, as a controller believes it to be.

    Subclasses set the attributes in ``__init__`` and implement :meth:`mass_matrix`,
    :meth:`bias` and :meth:`accel_derivatives`.
    """

    name: str
    """A label for reports, e.g. 'eddm' or 'menagerie:franka_emika_panda'."""
    n: int
    """Number of joints (= actuators)."""
    joint_names: tuple[str, ...]
    """Joint names, in the order of q (the MJCF names where there is one)."""
    u_max: np.ndarray
    """Torque limits |u_j| <= u_max_j [N m], (n,)."""
    q_min: np.ndarray
    """Lower joint limits [rad], (n,); -inf where unlimited."""
    q_max: np.ndarray
    """Upper joint limits [rad], (n,); +inf where unlimited."""
    fv: np.ndarray
    """Viscous friction coefficients [N m s], (n,)."""
    fc_pos: np.ndarray
    """Coulomb friction for positive velocity [N m], (n,)."""
    fc_neg: np.ndarray
    """Coulomb friction for negative velocity [N m], (n,)."""

    # -- continuous-time pieces -----------------------------------------------------------------
    @abstractmethod
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Inertia matrix M(q) [kg m^2], (n, n), symmetric positive definite (armature included)."""

    @abstractmethod
    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` [N m], (n,) (MuJoCo's ``qfrc_bias``)."""

    @abstractmethod
    def accel_derivatives(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Accelerations of the viscous-only model and their derivatives.

        ``a = M^-1 (u - C qd - Fv qd - g)``. Returns ``(a (n,), da/dq (n, n), da/dqd (n, n),
        M^-1 (n, n))``; ``da/du = M^-1``.
        """

    def friction(self, qd: np.ndarray, coulomb: bool = True, deadband: float = 0.0) -> np.ndarray:
        """Friction F(qd) of (35): viscous, plus Coulomb when ``coulomb`` [N m], (n,)."""
        qd = np.asarray(qd, dtype=float)
        f = self.fv * qd
        if coulomb:
            f = f + coulomb_vector(qd, self.fc_pos, self.fc_neg, deadband)
        return f

    def forward_dynamics(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray, coulomb: bool = False
    ) -> np.ndarray:
        """Joint accelerations ``qdd = M^-1 (u - C qd - F(qd) - g)`` [rad/s^2], (n,)."""
        rhs = np.asarray(u, dtype=float) - self.bias(q, qd) - self.friction(qd, coulomb)
        return np.linalg.solve(self.mass_matrix(q), rhs)

    def simulate_euler(
        self, x: Sequence[float], u: Sequence[float], n_substeps: int, Tp: float
    ) -> tuple[float, ...]:
        """The paper's plant: ``n_substeps`` explicit Euler steps of (1) at ``Tp`` with full friction (35).

        ``u`` [N m] (n,) is held (already clipped, external torque added). Returns the new state
        as a tuple (2n,).
        """
        n = self.n
        xx = np.array(x, dtype=float)
        uu = np.asarray(u, dtype=float)
        for _ in range(n_substeps):
            q, qd = xx[:n], xx[n:]
            a = self.forward_dynamics(q, qd, uu, coulomb=True)
            xx = np.concatenate([q + Tp * qd, qd + Tp * a])
        return tuple(xx.tolist())

    def discrete(self, Tc: float) -> EulerModel:
        """The Euler model (3) of period ``Tc`` [s] (viscous friction only): the MPC's prediction model."""
        return EulerModel(self, Tc)

    def check_state(self, x: np.ndarray, field: str = "x") -> np.ndarray:
        """``x`` as a finite float array of shape (2n,), or a ConfigError naming ``field``."""
        arr = np.asarray(x, dtype=float)
        if arr.shape != (2 * self.n,) or not np.all(np.isfinite(arr)):
            raise ConfigError(
                f"{field}: must be a finite state [q; qd] of shape ({2 * self.n},) for {self.name}, got {x!r}"
            )
        return arr


class EulerModel:
    """The discrete model (3) ``x(k+1) = f(x(k), u(k))`` of a :class:`RobotModel` at period ``Tc``.

    Viscous friction only (the paper's prediction model). Generic NumPy implementation over the
    robot's accelerations and their derivatives; subclasses override with faster kernels.

    Parameters
    ----------
    robot : the continuous-time model.
    Tc : sampling period, also the Euler step [s].
    """

    def __init__(self, robot: RobotModel, Tc: float) -> None:
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        self.robot = robot
        self.Tc = float(Tc)
        self.n = robot.n
        self.nx = 2 * robot.n

    # -- one step --------------------------------------------------------------------------------
    def f(self, x: Sequence[float], u: Sequence[float]) -> np.ndarray:
        """``x(k+1) = f(x(k), u(k))`` of (3), (2n,)."""
        n, T = self.n, self.Tc
        x = np.asarray(x, dtype=float)
        q, qd = x[:n], x[n:]
        a = self.robot.forward_dynamics(q, qd, u, coulomb=False)
        return np.concatenate([q + T * qd, qd + T * a])

    def step_tuple(self, x: tuple[float, ...], u: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`f` on tuples of floats (the MPC's hot path for v(k))."""
        return tuple(self.f(x, u).tolist())

    # -- trajectories ----------------------------------------------------------------------------
    def free_trajectory(
        self, x: Sequence[float], u: Sequence[float], v: Sequence[float], N: int
    ) -> np.ndarray:
        """Outputs (13)-(14) for the input ``u`` held and the state disturbance ``v``: (N, n) [rad]."""
        xx = np.asarray(x, dtype=float)
        uu = np.asarray(u, dtype=float)
        vv = np.asarray(v, dtype=float)
        out = np.empty((N, self.n))
        for i in range(N):
            xx = self.f(xx, uu) + vv
            out[i] = xx[: self.n]
        return out

    def rollout(self, x: Sequence[float], U: np.ndarray, v: Sequence[float] | None = None) -> np.ndarray:
        """States ``x(k+p|k)``, p = 1..len(U), for inputs ``U`` (len, n) per (11): (len, 2n)."""
        xx = np.asarray(x, dtype=float)
        vv = np.zeros(self.nx) if v is None else np.asarray(v, dtype=float)
        U = np.asarray(U, dtype=float)
        out = np.empty((len(U), self.nx))
        for i, u in enumerate(U):
            xx = self.f(xx, u) + vv
            out[i] = xx
        return out

    def predict(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], n_var: int
    ) -> np.ndarray:
        """Outputs (11)-(12) for the inputs ``us`` (N rows), flat (N n,) [rad]; from row ``n_var`` on the
        input is held at ``us[-1]`` (the free trajectory of the last input takes over)."""
        N, n = len(us), self.n
        xs = tuple(float(a) for a in x)
        vs = tuple(float(a) for a in v)
        head: list[float] = []
        for p in range(n_var):
            xs = self.step_tuple(xs, tuple(us[p]))
            xs = tuple(a + b for a, b in zip(xs, vs, strict=True))
            head += xs[:n]
        if n_var == N:
            return np.array(head)
        tail = self.free_trajectory(xs, us[-1], vs, N - n_var).ravel()
        return np.concatenate([head, tail]) if head else tail

    def outputs(self, x: Sequence[float], U: np.ndarray, v: Sequence[float]) -> np.ndarray:
        """Outputs ``y(k+p|k)`` for inputs ``U`` (len, n), flat sample-major (len n,) [rad]."""
        return self.rollout(x, U, v)[:, : self.n].ravel()

    # -- linearisation ---------------------------------------------------------------------------
    def jacobians(self, x: Sequence[float], u: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """``A = df/dx`` (2n, 2n) and ``B = df/du`` (2n, n) of (3), see (19)-(20).

        ``A = I + Tc [[0, I], [da/dq, da/dqd]]``, ``B = [0; Tc M^-1]`` (eq. (20)'s top block [0 I]
        in its correct form [I, Tc I]).
        """
        n, T = self.n, self.Tc
        x = np.asarray(x, dtype=float)
        _, da_dq, da_dqd, Minv = self.robot.accel_derivatives(x[:n], x[n:], np.asarray(u, dtype=float))
        A = np.eye(2 * n)
        A[:n, n:] += T * np.eye(n)
        A[n:, :n] = T * da_dq
        A[n:, n:] += T * da_dqd
        B = np.zeros((2 * n, n))
        B[n:] = T * Minv
        return A, B

    def rollout_sens(
        self, x: Sequence[float], us: np.ndarray, v: Sequence[float], d: int, Nu: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``Y`` (N n,) and ``J = dY/dz`` (N n, n Nu) along the prediction (11).

        ``us`` (N, n) are the inputs acting over [k+p, k+p+1), p = 0..N-1: the ``d`` committed
        torques first, then ``u(k+j|k) = u(k-1) + sum_{i<=j} z_i`` held beyond ``Nu``, with
        ``z`` the increments (n Nu,). ``S(p+1) = A_p S(p) + B_p E_p``, ``S = dx/dz``; v is
        constant and does not enter S.
        """
        n, T = self.n, self.Tc
        N = len(us)
        nc = n * Nu
        S = np.zeros((2 * n, nc))
        Y = np.empty(N * n)
        J = np.zeros((N * n, nc))
        xx = np.asarray(x, dtype=float)
        vv = np.asarray(v, dtype=float)
        for p in range(N):
            q, qd = xx[:n], xx[n:]
            u = us[p]
            a, da_dq, da_dqd, Minv = self.robot.accel_derivatives(q, qd, u)
            if p >= d:
                n_act = n * (min(p - d, Nu - 1) + 1)
                top = S[:n] + T * S[n:]
                bottom = S[n:] + T * (da_dq @ S[:n] + da_dqd @ S[n:])
                for j in range(0, n_act, n):
                    bottom[:, j : j + n] += T * Minv
                S = np.vstack([top, bottom])
                J[p * n : (p + 1) * n] = top
            xx = np.concatenate([q + T * qd, qd + T * a]) + vv
            Y[p * n : (p + 1) * n] = xx[:n]
        return Y, J


def augment_delay(A: np.ndarray, B: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Delay-augmented linear model (32) for an input delay of ``d >= 0`` samples.

    The augmented state is ``[x; z_1; ...; z_d]`` where ``z_1`` is the torque acting now
    (computed d samples ago) and ``z_d = u(k-1)``; ``x(k+1) = f(x, z_1)``, ``z_i(k+1) =
    z_{i+1}(k)``, ``z_d(k+1) = u(k)``. Returns ``(A_aug, B_aug)`` of sizes (nx + nu d) square and
    (nx + nu d, nu); ``d = 0`` returns the inputs unchanged.
    """
    if d < 0:
        raise ConfigError(f"delay: must be an integer number of samples >= 0, got {d!r}")
    if d == 0:
        return A, B
    nx, nu = B.shape
    n = nx + nu * d
    A_aug = np.zeros((n, n))
    A_aug[:nx, :nx] = A
    A_aug[:nx, nx : nx + nu] = B
    for i in range(d - 1):
        r = nx + nu * i
        A_aug[r : r + nu, r + nu : r + 2 * nu] = np.eye(nu)
    B_aug = np.zeros((n, nu))
    B_aug[n - nu :, :] = np.eye(nu)
    return A_aug, B_aug


def as_robot(robot: object) -> RobotModel:
    """A RobotModel from ``robot``: itself, the EDDM's analytic model for None or a LumpedParams."""
    if isinstance(robot, RobotModel):
        return robot
    from models.eddm.analytic import EddmAnalytic
    from models.eddm.params import NOMINAL, LumpedParams

    if robot is None:
        return EddmAnalytic(NOMINAL)
    if isinstance(robot, LumpedParams):
        return EddmAnalytic(robot)
    raise ConfigError(f"robot: must be a models.robot.RobotModel (or LumpedParams for the EDDM), got {type(robot).__name__}")
