"""The paper's analytic model of the EDDM arm (33)-(36), as a plain NumPy statement and as a RobotModel.

The readable functions (``mass_matrix``, ``coriolis_matrix``, ``gravity``, ``friction``, ``bias``,
``forward_dynamics``) state the equations; the compiled kernels of :mod:`models.fast.eddm` are the
one implementation that runs (the Euler model (3), its Jacobians (20), the paper's plant) and are
tested against these. :class:`EddmAnalytic` is the controllers' model of the arm; it never imports
MuJoCo.

Conventions: state ``x = [q1, q2, qd1, qd2]`` ([rad], [rad/s]); torque ``u = [u1, u2]`` [N m].
Eq. (34) is used with the physically consistent sign ``C21 = +p3 sin(q2) qd1``
(ASSUMPTIONS.md §5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from models.eddm.params import NOMINAL, LumpedParams
from models.errors import ConfigError
from models.robot import RobotModel, coulomb

__all__ = [
    "EddmAnalytic",
    "as_robot",
    "bias",
    "coriolis_matrix",
    "coulomb_friction",
    "forward_dynamics",
    "friction",
    "gravity",
    "mass_matrix",
]

_sin = math.sin
_cos = math.cos


def mass_matrix(params: LumpedParams, q: Sequence[float]) -> np.ndarray:
    """Inertia matrix M(q) of (33) [N m s^2], (2, 2)."""
    c2 = _cos(q[1])
    m12 = params.p2 + params.p3 * c2
    return np.array([[params.p1 + 2.0 * params.p3 * c2, m12], [m12, params.p2]])


def coriolis_matrix(params: LumpedParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """Coriolis/centripetal matrix C(q, qd) of (34) with C21 = +p3 sin(q2) qd1 [N m s], (2, 2)."""
    h = params.p3 * _sin(q[1])
    return np.array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], 0.0]])


def gravity(params: LumpedParams, q: Sequence[float]) -> np.ndarray:
    """Gravity vector g(q) of (36) [N m], (2,)."""
    s12 = _sin(q[0] + q[1])
    return np.array([params.p4 * _sin(q[0]) + params.p5 * s12, params.p5 * s12])


def coulomb_friction(params: LumpedParams, qd: Sequence[float]) -> np.ndarray:
    """Coulomb part of (35), ``Fc sgn(qd)`` with joint 1's asymmetry [N m], (2,)."""
    return np.array(
        [coulomb(float(qd[0]), params.fc1_pos, params.fc1_neg), coulomb(float(qd[1]), params.fc2, params.fc2)]
    )


def friction(params: LumpedParams, qd: Sequence[float], coulomb: bool = True) -> np.ndarray:
    """Friction F(qd) of (35): viscous, plus Coulomb when ``coulomb`` [N m], (2,)."""
    viscous = np.array([params.fv1 * qd[0], params.fv2 * qd[1]])
    return viscous + coulomb_friction(params, qd) if coulomb else viscous


def bias(params: LumpedParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """``C(q, qd) qd + g(q)`` [N m], (2,) (MuJoCo's ``qfrc_bias``)."""
    return coriolis_matrix(params, q, qd) @ np.asarray(qd, dtype=float) + gravity(params, q)


def forward_dynamics(
    params: LumpedParams,
    q: Sequence[float],
    qd: Sequence[float],
    u: Sequence[float],
    coulomb: bool = False,
) -> np.ndarray:
    """Joint accelerations ``qdd = M^-1 (u - C qd - F(qd) - g)`` [rad/s^2], (2,)."""
    rhs = np.asarray(u, dtype=float) - bias(params, q, qd) - friction(params, qd, coulomb)
    return np.linalg.solve(mass_matrix(params, q), rhs)


class EddmAnalytic(RobotModel):
    """The paper's EDDM model (33)-(36) as a :class:`models.robot.RobotModel` (n = 2).

    Parameters
    ----------
    params : lumped parameters (the controller's belief, normally NOMINAL).
    """

    def __init__(self, params: LumpedParams = NOMINAL) -> None:
        if not isinstance(params, LumpedParams):
            raise ConfigError(f"params: must be a LumpedParams, got {type(params).__name__}")
        self.params = params
        self.name = "eddm"
        self.n = 2
        self.joint_names = ("shoulder", "elbow")
        self.u_max = np.array(params.u_max, dtype=float)
        self.q_min = np.full(2, -math.inf)
        self.q_max = np.full(2, math.inf)
        self.fv = np.array([params.fv1, params.fv2])
        self.fc_pos = np.array([params.fc1_pos, params.fc2])
        self.fc_neg = np.array([params.fc1_neg, params.fc2])

    def __repr__(self) -> str:
        return f"EddmAnalytic({self.params.name})"

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) of (33) [N m s^2], (2, 2)."""
        return mass_matrix(self.params, q)

    def kernel_constants(self) -> np.ndarray:
        """The parameter vector of :mod:`models.fast.eddm` (10,): p1..p5, fv1, fv2, fc1+, fc1-, fc2."""
        P = self.__dict__.get("_P")
        if P is None:
            from models.fast.eddm import params_array

            P = self._P = params_array(self.params)
        return P

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` of (34), (36) [N m], (2,)."""
        return bias(self.params, q, qd)

    def accel_derivatives(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(a, da/dq, da/dqd, M^-1)`` of the viscous-only model: the kernel's Jacobians (20) at T = 1."""
        from models.fast.eddm import jacobians_into

        A, B = np.empty((4, 4)), np.empty((4, 2))
        jacobians_into(self.kernel_constants(), 1.0, q[0], q[1], qd[0], qd[1], u[0], u[1], A, B)
        a = np.linalg.solve(self.mass_matrix(q), np.asarray(u, dtype=float) - self.bias(q, qd) - self.fv * qd)
        return a, A[2:, :2].copy(), A[2:, 2:] - np.eye(2), B[2:].copy()

    def simulate_euler(
        self, x: Sequence[float], u: Sequence[float], n_substeps: int, Tp: float
    ) -> tuple[float, ...]:
        """The paper's plant: ``n_substeps`` Euler steps of (1)-(3) at ``Tp`` with full friction (35)
        (:func:`models.fast.eddm.simulate_euler`)."""
        from models.fast.eddm import simulate_euler

        x = np.asarray(x, dtype=float)
        return simulate_euler(self.kernel_constants(), float(Tp), x, float(u[0]), float(u[1]), int(n_substeps))


def as_robot(robot: object) -> RobotModel:
    """A RobotModel from ``robot``: itself, or the EDDM's analytic model for None or a LumpedParams."""
    if isinstance(robot, RobotModel):
        return robot
    if robot is None:
        return EddmAnalytic(NOMINAL)
    if isinstance(robot, LumpedParams):
        return EddmAnalytic(robot)
    raise ConfigError(f"robot: must be a models.robot.RobotModel (or LumpedParams for the EDDM), got {type(robot).__name__}")
