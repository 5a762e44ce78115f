"""The controllers' model of an n-joint rigid arm (1): M(q), C(q, qd) qd + g(q), F(qd).

A :class:`RobotModel` is what every controller is built on; it never imports MuJoCo. Two
implementations exist: :class:`models.eddm.analytic.EddmAnalytic` (the paper's two-link model) and
:class:`models.pinocchio_model.PinocchioModel` (any arm given as MJCF, through Pinocchio). The MPC's
discrete model (3) runs on the compiled kernels of :mod:`models.fast.model`, which take the constants
of :meth:`RobotModel.kernel_constants`.

Conventions: ``n`` joints; state ``x = [q; qd]`` (2n,) [rad], [rad/s]; torque ``u`` (n,) [N m];
output ``y = q``. Trajectories are time first, ``(samples, n)``. Friction (35) is viscous
``fv * qd`` plus Coulomb ``fc_pos`` for ``qd > deadband``, ``-fc_neg`` for ``qd < -deadband``,
0 otherwise (:func:`coulomb`, the one sign rule of the project).
"""

from __future__ import annotations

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

    def kernel_constants(self) -> np.ndarray | None:
        """The constants the compiled kernels take for this model (:mod:`models.fast.model`), or None
        when they do not cover it."""
        return None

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

    def check_state(self, x: np.ndarray, field: str = "x") -> np.ndarray:
        """``x`` as a finite float array of shape (2n,), or a ConfigError naming ``field``."""
        arr = np.asarray(x, dtype=float)
        if arr.shape != (2 * self.n,) or not np.all(np.isfinite(arr)):
            raise ConfigError(
                f"{field}: must be a finite state [q; qd] of shape ({2 * self.n},) for {self.name}, got {x!r}"
            )
        return arr
