"""The MPC's prediction model, the Euler step (3) with viscous friction only, as CasADi functions.

Two sources of the rigid-body model (1):

- :class:`models.eddm.analytic.EddmAnalytic`: the paper's two-link model (33)-(36) with
  ``C21 = +p3 sin(q2) qd1``, written in the same scalar form as the kernel :func:`models.fast.eddm.step`;
- any object with a ``pin_model`` attribute (a ``pinocchio.Model``), and
  ``models.pinocchio_model.PinocchioModel``: a symbolic recursive Newton-Euler algorithm for the
  bias ``C(q, qd) qd + g(q)`` and a composite-rigid-body algorithm for ``M(q)`` (armature
  included), written here from the model's joint placements, joint axes and link inertias,
  because the ``pin`` wheel ships without ``pinocchio.casadi``. Supported joints: revolute
  (RX, RY, RZ, unaligned) and prismatic (PX, PY, PZ, unaligned), each with nq = nv = 1; any other
  type is a ConfigError naming the joint. The robot's joint order (``joint_names``, if it names
  every joint) is mapped to Pinocchio's by name; gravity is the model's ``gravity``.

Conventions: state ``x = [q; qd]`` (2n,) [rad], [rad/s]; torque ``u`` (n,) [N m]; Euler step
``x+ = [q + Tc qd; qd + Tc M(q)^-1 (u - C(q, qd) qd - Fv qd - g(q))]``. Spatial vectors follow
Pinocchio: motion ``(v, w)`` and force ``(f, tau)``, linear part first, each expressed in the
joint's frame. CasADi is imported lazily (the peers are optional).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from models.errors import ConfigError

INSTALL_HINT = 'pip install -e ".[peers]"'
"""How to install the optional dependencies of the peer controllers (casadi, do-mpc)."""

_REVOLUTE = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
}
_PRISMATIC = {
    "JointModelPX": (1.0, 0.0, 0.0),
    "JointModelPY": (0.0, 1.0, 0.0),
    "JointModelPZ": (0.0, 0.0, 1.0),
}
_SUPPORTED = (*_REVOLUTE, "JointModelRevoluteUnaligned", *_PRISMATIC, "JointModelPrismaticUnaligned")


def import_casadi() -> Any:
    """The ``casadi`` module, or a ConfigError with the install hint."""
    try:
        import casadi
    except ImportError:
        raise ConfigError(
            f"casadi: the peer controllers need CasADi; install it with {INSTALL_HINT}"
        ) from None
    return casadi


# -- which model -----------------------------------------------------------------------------------
def _is_eddm(robot: Any) -> bool:
    from models.eddm.analytic import EddmAnalytic

    return isinstance(robot, EddmAnalytic)


def pin_model_of(robot: Any) -> Any:
    """The ``pinocchio.Model`` behind ``robot``: its ``pin_model`` attribute, or a ConfigError.

    :class:`models.pinocchio_model.PinocchioModel` has no public accessor for its model (yet); its
    private ``_model`` is used for it.
    """
    pin_model = getattr(robot, "pin_model", None)
    if pin_model is None and type(robot).__name__ == "PinocchioModel":
        pin_model = getattr(robot, "_model", None)
    if pin_model is None or not hasattr(pin_model, "jointPlacements"):
        raise ConfigError(
            "robot: must be an EddmAnalytic or have a pinocchio.Model as attribute pin_model, "
            f"got {type(robot).__name__}"
        )
    return pin_model


def joint_index(robot: Any, pin_model: Any) -> np.ndarray:
    """Pinocchio's velocity index of each of the robot's joints, (n,).

    By name when the robot has ``joint_names`` naming every joint of the model, else identity.
    """
    n = int(pin_model.nv)
    names = getattr(robot, "joint_names", None)
    pin_names = [str(pin_model.names[i]) for i in range(1, pin_model.njoints)]
    if names is not None and len(names) == n and set(map(str, names)) == set(pin_names):
        return np.array([pin_model.joints[pin_model.getJointId(str(j))].idx_v for j in names], dtype=int)
    return np.arange(n)


def n_joints(robot: Any) -> int:
    """Number of joints of an EddmAnalytic or of an object with ``pin_model``."""
    if _is_eddm(robot):
        return 2
    return int(pin_model_of(robot).nv)


def viscous_friction(robot: Any) -> np.ndarray:
    """Viscous friction ``fv`` (n,) [N m s]: the robot's ``fv``, else the Pinocchio model's damping."""
    n = n_joints(robot)
    fv = getattr(robot, "fv", None)
    if fv is None:
        pin_model = pin_model_of(robot)
        fv = np.asarray(pin_model.damping, dtype=float)[joint_index(robot, pin_model)]
    fv = np.asarray(fv, dtype=float).reshape(-1)
    if fv.shape != (n,) or not np.all(np.isfinite(fv)) or np.any(fv < 0):
        raise ConfigError(f"fv: must be {n} finite numbers >= 0 [N m s], got {fv!r}")
    return fv


# -- the EDDM ----------------------------------------------------------------------------------------
def _eddm_terms(params: Any, q: Any, qd: Any) -> tuple[Any, Any]:
    """M (2, 2) of (33) and ``C qd + g`` (2,) of (34), (36) as CasADi expressions."""
    ca = import_casadi()
    c2 = ca.cos(q[1])
    h = params.p3 * ca.sin(q[1])
    s12 = ca.sin(q[0] + q[1])
    m12 = params.p2 + params.p3 * c2
    M = ca.vertcat(ca.horzcat(params.p1 + 2.0 * params.p3 * c2, m12), ca.horzcat(m12, params.p2))
    b1 = -h * (2.0 * qd[0] + qd[1]) * qd[1] + params.p4 * ca.sin(q[0]) + params.p5 * s12
    b2 = h * qd[0] * qd[0] + params.p5 * s12
    return M, ca.vertcat(b1, b2)


def _eddm_accel(params: Any, q: Any, qd: Any, u: Any) -> Any:
    """Accelerations of the viscous-only EDDM model, in the scalar form of :func:`models.fast.eddm.step`."""
    ca = import_casadi()
    M, b = _eddm_terms(params, q, qd)
    r1 = u[0] - b[0] - params.fv1 * qd[0]
    r2 = u[1] - b[1] - params.fv2 * qd[1]
    m11, m12, m22 = M[0, 0], M[0, 1], M[1, 1]
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return ca.vertcat((m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det)


# -- spatial algebra on CasADi 3-vectors (Pinocchio's conventions, linear part first) -----------------
def _cross(a: Any, b: Any) -> Any:
    ca = import_casadi()
    return ca.vertcat(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rotation(axis: np.ndarray, angle: Any) -> Any:
    """Rotation matrix about a constant unit ``axis`` by a symbolic ``angle`` (Rodrigues)."""
    ca = import_casadi()
    K = _skew(axis)
    return ca.DM.eye(3) + ca.sin(angle) * ca.DM(K) + (1.0 - ca.cos(angle)) * ca.DM(K @ K)


class _Placement:
    """A rigid transform ``(R, p)`` from a child frame to its parent (Pinocchio's liMi)."""

    def __init__(self, R: Any, p: Any) -> None:
        self.R, self.p = R, p

    def act_motion(self, v: Any, w: Any) -> tuple[Any, Any]:
        Rw = self.R @ w
        return self.R @ v + _cross(self.p, Rw), Rw

    def act_inv_motion(self, v: Any, w: Any) -> tuple[Any, Any]:
        Rt = self.R.T
        return Rt @ (v - _cross(self.p, w)), Rt @ w

    def act_force(self, f: Any, n: Any) -> tuple[Any, Any]:
        Rf = self.R @ f
        return Rf, self.R @ n + _cross(self.p, Rf)

    def motion_matrix(self) -> Any:
        """The 6x6 action matrix on motions, ``[[R, [p]x R], [0, R]]``."""
        ca = import_casadi()
        px = ca.vertcat(
            ca.horzcat(0.0, -self.p[2], self.p[1]),
            ca.horzcat(self.p[2], 0.0, -self.p[0]),
            ca.horzcat(-self.p[1], self.p[0], 0.0),
        )
        Z = ca.DM.zeros(3, 3)
        return ca.vertcat(ca.horzcat(self.R, px @ self.R), ca.horzcat(Z, self.R))


class _Body:
    """One joint of the kinematic tree with its constant data (placement, axis, inertia)."""

    def __init__(self, index: int, parent: int, iv: int, placement: Any, kind: str, axis, inertia) -> None:
        self.index, self.parent, self.iv = index, parent, iv
        self.R0 = np.asarray(placement.rotation, dtype=float).copy()
        self.p0 = np.asarray(placement.translation, dtype=float).copy()
        self.kind = kind  # 'revolute' or 'prismatic'
        self.axis = np.asarray(axis, dtype=float)
        self.S = np.concatenate([np.zeros(3), self.axis] if kind == "revolute" else [self.axis, np.zeros(3)])
        self.mass = float(inertia.mass)
        self.lever = np.asarray(inertia.lever, dtype=float).copy()
        self.I_com = np.asarray(inertia.inertia, dtype=float).copy()
        self.Y = np.asarray(inertia.matrix(), dtype=float).copy()  # spatial inertia (6, 6), linear first

    def placement(self, qi: Any) -> _Placement:
        """liMi(q_i) = placement * joint transform(q_i)."""
        ca = import_casadi()
        R0, p0 = ca.DM(self.R0), ca.DM(self.p0)
        if self.kind == "revolute":
            return _Placement(R0 @ _rotation(self.axis, qi), p0)
        return _Placement(R0, p0 + R0 @ (ca.DM(self.axis) * qi))

    def inertia_times(self, v: Any, w: Any) -> tuple[Any, Any]:
        """Momentum ``I (v, w)``: ``f = m (v - c x w)``, ``tau = I_c w + c x f``."""
        ca = import_casadi()
        c = ca.DM(self.lever)
        f = self.mass * (v - _cross(c, w))
        return f, ca.DM(self.I_com) @ w + _cross(c, f)


def _joint_kind(jmodel: Any, name: str) -> tuple[str, np.ndarray]:
    short = jmodel.shortname()
    if jmodel.nq != 1 or jmodel.nv != 1 or short not in _SUPPORTED:
        raise ConfigError(
            f"joint {name!r}: type {short} (nq={jmodel.nq}, nv={jmodel.nv}) is not supported by the CasADi "
            f"model; supported: {', '.join(_SUPPORTED)} (one coordinate per joint)"
        )
    if short in _REVOLUTE:
        return "revolute", np.array(_REVOLUTE[short])
    if short in _PRISMATIC:
        return "prismatic", np.array(_PRISMATIC[short])
    axis = np.asarray(jmodel.extract().axis, dtype=float)
    norm = float(np.linalg.norm(axis))
    if not (math.isfinite(norm) and norm > 0.0):
        raise ConfigError(f"joint {name!r}: axis must be a finite non-zero vector, got {axis!r}")
    return ("revolute" if short == "JointModelRevoluteUnaligned" else "prismatic"), axis / norm


def _bodies(pin_model: Any) -> list[_Body]:
    """The tree's joints 1..njoints-1 with their data; a ConfigError for an unsupported joint."""
    bodies = []
    for i in range(1, pin_model.njoints):
        jm = pin_model.joints[i]
        kind, axis = _joint_kind(jm, pin_model.names[i])
        bodies.append(
            _Body(
                i,
                int(pin_model.parents[i]),
                int(jm.idx_v),
                pin_model.jointPlacements[i],
                kind,
                axis,
                pin_model.inertias[i],
            )
        )
    return bodies


def _pin_bias(pin_model: Any, bodies: list[_Body], q: Any, qd: Any) -> tuple[Any, list[_Placement]]:
    """RNEA with zero acceleration: ``C(q, qd) qd + g(q)`` (n,) and the placements liMi(q)."""
    ca = import_casadi()
    n = int(pin_model.nv)
    g_lin = np.asarray(pin_model.gravity.linear, dtype=float)
    zero = ca.DM.zeros(3)
    vel: dict[int, tuple[Any, Any]] = {0: (zero, zero)}
    acc: dict[int, tuple[Any, Any]] = {0: (ca.DM(-g_lin), zero)}  # the base accelerates against gravity
    X: list[_Placement] = []
    forces: dict[int, list[Any]] = {}
    for b in bodies:
        Xi = b.placement(q[b.iv])
        X.append(Xi)
        S_v, S_w = ca.DM(b.S[:3]), ca.DM(b.S[3:])
        vj_v, vj_w = S_v * qd[b.iv], S_w * qd[b.iv]
        pv, pw = Xi.act_inv_motion(*vel[b.parent])
        v, w = pv + vj_v, pw + vj_w
        av, aw = Xi.act_inv_motion(*acc[b.parent])
        # a_i = X^-1 a_parent + v_i x (S qd_i)  (no qdd, constant axis)
        av = av + _cross(w, vj_v) + _cross(v, vj_w)
        aw = aw + _cross(w, vj_w)
        vel[b.index], acc[b.index] = (v, w), (av, aw)
        hv, hw = b.inertia_times(v, w)
        fa, na = b.inertia_times(av, aw)
        # f_i = I a_i + v_i x* (I v_i)
        f = fa + _cross(w, hv)
        nn = na + _cross(w, hw) + _cross(v, hv)
        forces[b.index] = [f, nn]
    tau = [None] * n
    for b, Xi in zip(reversed(bodies), reversed(X), strict=True):
        f, nn = forces[b.index]
        tau[b.iv] = ca.dot(ca.DM(b.S[:3]), f) + ca.dot(ca.DM(b.S[3:]), nn)
        if b.parent > 0:
            pf, pn = Xi.act_force(f, nn)
            forces[b.parent][0] = forces[b.parent][0] + pf
            forces[b.parent][1] = forces[b.parent][1] + pn
    return ca.vertcat(*tau), X


def _pin_mass_matrix(pin_model: Any, bodies: list[_Body], X: list[_Placement]) -> Any:
    """CRBA: ``M(q)`` (n, n) from the placements liMi(q), with the armature on the diagonal."""
    ca = import_casadi()
    n = int(pin_model.nv)
    Yc = {b.index: ca.DM(b.Y) for b in bodies}
    Xf = {b.index: _force_matrix(Xi) for b, Xi in zip(bodies, X, strict=True)}
    by_index = {b.index: b for b in bodies}
    for b, Xi in zip(reversed(bodies), reversed(X), strict=True):
        if b.parent > 0:
            # Composite inertia in the parent's frame: X* Yc X^-1 = (X^-1)^T Yc X^-1.
            Xinv = _inverse_motion_matrix(Xi)
            Yc[b.parent] = Yc[b.parent] + Xinv.T @ Yc[b.index] @ Xinv
    M = [[ca.SX(0.0) for _ in range(n)] for _ in range(n)]
    armature = np.asarray(pin_model.armature, dtype=float)
    for b in bodies:
        F = Yc[b.index] @ ca.DM(b.S)
        M[b.iv][b.iv] = ca.dot(ca.DM(b.S), F) + float(armature[b.iv])
        j = b.index
        while by_index[j].parent > 0:
            F = Xf[j] @ F
            j = by_index[j].parent
            bj = by_index[j]
            M[bj.iv][b.iv] = M[b.iv][bj.iv] = ca.dot(ca.DM(bj.S), F)
    return ca.vertcat(*[ca.horzcat(*row) for row in M])


def _inverse_motion_matrix(Xi: _Placement) -> Any:
    """The action matrix of liMi^-1 on motions, ``[[R^T, -R^T [p]x], [0, R^T]]``."""
    return _Placement(Xi.R.T, -(Xi.R.T @ Xi.p)).motion_matrix()


def _force_matrix(Xi: _Placement) -> Any:
    """The action matrix of liMi on forces, ``[[R, 0], [[p]x R, R]]`` (= the motion matrix^-T)."""
    ca = import_casadi()
    Xm = Xi.motion_matrix()
    R, PR = Xm[:3, :3], Xm[:3, 3:]
    return ca.vertcat(ca.horzcat(R, ca.DM.zeros(3, 3)), ca.horzcat(PR, R))


def _ldlt_solve(M: Any, rhs: Any) -> Any:
    """``M^-1 rhs`` for a symmetric positive definite M by a symbolic LDL^T without pivoting."""
    ca = import_casadi()
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * D[k]
            L[i][j] = s / d
    y = [None] * n
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s
    z = [y[i] / D[i] for i in range(n)]
    x = [None] * n
    for i in reversed(range(n)):
        s = z[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s
    return ca.vertcat(*x)


# -- public functions --------------------------------------------------------------------------------
def dynamics_expressions(robot: Any, q: Any, qd: Any) -> tuple[Any, Any]:
    """CasADi expressions of ``M(q)`` (n, n) [kg m^2] and ``C(q, qd) qd + g(q)`` (n,) [N m]."""
    if _is_eddm(robot):
        return _eddm_terms(robot.params, q, qd)
    ca = import_casadi()
    pin_model = pin_model_of(robot)
    n = int(pin_model.nv)
    idx = joint_index(robot, pin_model)
    q_pin, qd_pin = [None] * n, [None] * n
    for i, k in enumerate(idx):  # robot joint i is Pinocchio's coordinate k
        q_pin[k], qd_pin[k] = q[i], qd[i]
    bodies = _bodies(pin_model)
    b, X = _pin_bias(pin_model, bodies, ca.vertcat(*q_pin), ca.vertcat(*qd_pin))
    M = _pin_mass_matrix(pin_model, bodies, X)
    if np.array_equal(idx, np.arange(n)):
        return M, b
    return M[idx.tolist(), idx.tolist()], b[idx.tolist()]


def mass_matrix_function(robot: Any) -> Any:
    """``casadi.Function('M', [q], [M(q)])``, M (n, n) [kg m^2] with the armature."""
    ca = import_casadi()
    n = n_joints(robot)
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    M, _ = dynamics_expressions(robot, q, qd)
    return ca.Function("M", [q], [M], ["q"], ["M"])


def bias_function(robot: Any) -> Any:
    """``casadi.Function('bias', [q, qd], [C(q, qd) qd + g(q)])`` (n,) [N m] (MuJoCo's qfrc_bias)."""
    ca = import_casadi()
    n = n_joints(robot)
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    _, b = dynamics_expressions(robot, q, qd)
    return ca.Function("bias", [q, qd], [b], ["q", "qd"], ["bias"])


def accel_expression(robot: Any, q: Any, qd: Any, u: Any) -> Any:
    """Accelerations ``M^-1 (u - C qd - Fv qd - g)`` (n,) [rad/s^2] of the viscous-only model."""
    if _is_eddm(robot):
        return _eddm_accel(robot.params, q, qd, u)
    fv = viscous_friction(robot)
    M, b = dynamics_expressions(robot, q, qd)
    return _ldlt_solve(M, u - b - fv * qd)


def euler_step_function(robot_model: Any, Tc: float) -> Any:
    """The Euler model (3) of period ``Tc`` [s] as ``casadi.Function('f', [x, u], [x+])``.

    ``x+ = [q + Tc qd; qd + Tc M(q)^-1 (u - C(q, qd) qd - Fv qd - g(q))]`` (2n,), viscous friction
    only (the paper's prediction model). ``robot_model`` is an
    :class:`models.eddm.analytic.EddmAnalytic` or any object with a ``pinocchio.Model`` as
    ``pin_model`` (and optionally ``fv`` (n,) [N m s]; else the model's damping is used).
    An SX function: calling it on SX arguments inlines the expression.
    """
    ca = import_casadi()
    if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
        raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
    n = n_joints(robot_model)
    x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
    q, qd = x[:n], x[n:]
    a = accel_expression(robot_model, q, qd, u)
    x_next = ca.vertcat(q + Tc * qd, qd + Tc * a)
    return ca.Function("f", [x, u], [x_next], ["x", "u"], ["x_next"])
