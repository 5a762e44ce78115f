"""Compiled forward dynamics of a serial chain of hinges (the Menagerie arms), from a Pinocchio model.

:func:`aba` is Featherstone's articulated-body algorithm (Rigid Body Dynamics Algorithms, 2008,
Table 7.1) with every spatial quantity in world (base) coordinates (the algorithm is
coordinate-free; Pinocchio's ``aba`` offers the same choice as ``Convention.WORLD``): a spatial
vector or inertia then needs no transform between a link and its parent (the recursions become
sums), at the price of one rotation of each link's inertia into world axes, and in a serial chain
the articulated inertia is a running sum in local variables. Spatial vectors are angular part first,
Plücker coordinates at the world origin. It reads the same Pinocchio ``Model`` the controller's
:class:`models.pinocchio_model.PinocchioModel` wraps (joint placements, axes, link inertias,
armature, gravity) and equals ``pinocchio.aba`` to rounding (``tests/test_fast_chain.py``:
1e-12 relative). :class:`CompiledChainModel` puts it behind the :class:`models.robot.EulerModel`
interface for the Euler step, the free trajectory (13) and the rollouts, and puts the analytic
derivatives of :mod:`models.fast.chain_derivatives` behind its Jacobians (19)-(20) and the
rollout with sensitivities of MPC-NO.

Supported: every joint one-dof revolute (Pinocchio's RX, RY, RZ or RevoluteUnaligned), joint
i's parent joint i - 1, q in Pinocchio's joint order. :func:`chain_constants` returns None for
anything else, and the generic NumPy model is used.

Each joint's frame is re-chosen once, in :func:`chain_constants`, so that its axis is z: frame
i' = frame i Q_i with Q_i e_z = axis_i (a permutation for RX, RY, RZ, so no rounding),
placements and inertias expressed in the primed frames. Joint i's world rotation is then
``R_i = R_{i-1} Rp_i Rz(q_i)`` and its world axis ``z_i = (R_{i-1} Rp_i) e_z``.

Constants ``K`` per joint (``STRIDE`` values, primed frames): the placement's rotation Rp (3x3,
row-major) and translation r (3) in the parent's frame, mass m (1), centre of mass c (3),
rotational inertia about it (6: xx, xy, xz, yy, yz, zz), armature (1), viscous friction (1);
then gravity (3).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from models.fast import njit

STRIDE = 24
"""Constants per joint in ``K``; their offsets are the ``K_*`` below."""
K_ROT, K_POS, K_MASS, K_COM, K_INERTIA, K_ARMATURE, K_FV = 0, 9, 12, 13, 16, 22, 23

# Per-joint rows of the scratch ``W`` (n, WIDTH): the forward pass of :func:`kinematics` ...
W_ROT = 0
"""World rotation R_i of joint frame i' (9, row-major)."""
W_POS = 9
"""World position p_i of its origin (3)."""
W_AXIS = 12
"""Motion subspace S_i = [z_i; p_i x z_i] (6)."""
W_VEL = 18
"""Spatial velocity v_i (6)."""
W_DAXIS = 24
"""dS_i/dt = v_{i-1} x S_i (6); the velocity-product acceleration is c_i = (dS_i/dt) qd_i."""
W_INERTIA = 30
"""World inertia of link i: m, h = m c_w (3), rot. inertia about the origin I_O (6: xx xy xz yy yz zz)."""
W_MOMENTUM = 40
"""Its momentum I_i v_i (6)."""
W_BIAS = 46
"""v_i x* I_i v_i (6)."""
W_KIN = 52
"""Columns the forward pass fills; the algorithms keep their own quantities from here on."""
# ... then aba's backward pass.
W_U = 52
"""U_i = I^A_i S_i (6)."""
W_D = 58
"""1 / D_i, D_i = S_i' U_i + armature_i (1)."""
W_TAU = 59
"""u_i - U_i' c_i, u_i = tau_i - S_i' p^A_i (1)."""
WIDTH = 128
"""Columns of the scratch W (also room for :mod:`models.fast.chain_derivatives`)."""

_TO_Z = {
    # Q with Q e_z = axis, a rotation (det +1) that only permutes: no rounding in Q' X Q.
    "JointModelRX": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "JointModelRY": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
    "JointModelRZ": np.eye(3),
}


def _frame_to_z(axis: np.ndarray) -> np.ndarray:
    """A rotation Q whose third column is the unit vector ``axis`` (Q e_z = axis)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def chain_constants(robot: Any) -> np.ndarray | None:
    """The kernel constants ``K`` of a :class:`models.pinocchio_model.PinocchioModel`, or None if
    unsupported."""
    model = getattr(robot, "_model", None)
    if model is None or not getattr(robot, "_identity", False):
        return None
    n = robot.n
    if model.njoints != n + 1 or model.nv != n:
        return None
    K = np.zeros(STRIDE * n + 3)
    Q_parent = np.eye(3)
    for i in range(1, n + 1):
        if model.parents[i] != i - 1:
            return None
        joint = model.joints[i]
        name = joint.shortname()
        if name in _TO_Z:
            Q = _TO_Z[name]
        elif name == "JointModelRevoluteUnaligned":
            Q = _frame_to_z(np.asarray(joint.extract().axis, dtype=float))
        else:
            return None
        pl = model.jointPlacements[i]
        inertia = model.inertias[i]
        o = STRIDE * (i - 1)
        K[o + K_ROT : o + K_ROT + 9] = (Q_parent.T @ np.asarray(pl.rotation, dtype=float) @ Q).ravel()
        K[o + K_POS : o + K_POS + 3] = Q_parent.T @ np.asarray(pl.translation, dtype=float)
        K[o + K_MASS] = inertia.mass
        K[o + K_COM : o + K_COM + 3] = Q.T @ np.asarray(inertia.lever, dtype=float)
        Ic = Q.T @ np.asarray(inertia.inertia, dtype=float) @ Q
        K[o + K_INERTIA : o + K_INERTIA + 6] = Ic[0, 0], Ic[0, 1], Ic[0, 2], Ic[1, 1], Ic[1, 2], Ic[2, 2]
        K[o + K_ARMATURE] = model.armature[i - 1]
        K[o + K_FV] = robot.fv[i - 1]
        Q_parent = Q
    K[STRIDE * n :] = np.asarray(model.gravity.linear, dtype=float)
    return K


@njit
def _cross(a0, a1, a2, b0, b1, b2):  # noqa: ANN001, ANN201
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit
def _dot6(a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5):  # noqa: ANN001, ANN201
    """a . b for 6-vectors, summed as a tree (three additions deep, not five: shorter dependency chains)."""
    return ((a0 * b0 + a1 * b1) + (a2 * b2 + a3 * b3)) + (a4 * b4 + a5 * b5)


@njit
def kinematics(K, n, q, qd, W):  # noqa: ANN001, ANN201
    """The forward pass both algorithms share: columns 0:W_KIN of each row of ``W`` (the ``W_*`` offsets).

    Per joint, from the base (RBDA Table 7.1's first loop, in world coordinates):
    ``G = R_{i-1} Rp_i``, ``R_i = G Rz(q_i)``, ``p_i = p_{i-1} + R_{i-1} r_i``,
    ``S_i = [z; p_i x z]`` with ``z = G e_z``, ``dS_i/dt = v_{i-1} x S_i``,
    ``v_i = v_{i-1} + S_i qd_i``; the link's inertia in world coordinates, about the origin,
    ``I_O = R Ic R' + m (|c_w|^2 1 - c_w c_w')`` with ``c_w = p_i + R_i c``, ``h = m c_w``
    (so that ``I v = [I_O w + h x nu; m nu - h x w]`` for ``v = [w; nu]``); the momentum
    ``I_i v_i`` and the bias force ``v_i x* I_i v_i``.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px, py, pz = 0.0, 0.0, 0.0
    w0, w1, w2, n0, n1, n2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0  # parent velocity [w; nu]
    for i in range(n):
        o = STRIDE * i
        # Origin, then G = R_{i-1} Rp_i (rows), then R_i = G Rz(q_i).
        t0, t1, t2 = K[o + K_POS], K[o + K_POS + 1], K[o + K_POS + 2]
        px += r00 * t0 + r01 * t1 + r02 * t2
        py += r10 * t0 + r11 * t1 + r12 * t2
        pz += r20 * t0 + r21 * t1 + r22 * t2
        k0, k1, k2 = K[o], K[o + 1], K[o + 2]
        k3, k4, k5 = K[o + 3], K[o + 4], K[o + 5]
        k6, k7, k8 = K[o + 6], K[o + 7], K[o + 8]
        g00 = r00 * k0 + r01 * k3 + r02 * k6
        g01 = r00 * k1 + r01 * k4 + r02 * k7
        g02 = r00 * k2 + r01 * k5 + r02 * k8
        g10 = r10 * k0 + r11 * k3 + r12 * k6
        g11 = r10 * k1 + r11 * k4 + r12 * k7
        g12 = r10 * k2 + r11 * k5 + r12 * k8
        g20 = r20 * k0 + r21 * k3 + r22 * k6
        g21 = r20 * k1 + r21 * k4 + r22 * k7
        g22 = r20 * k2 + r21 * k5 + r22 * k8
        s = math.sin(q[i])
        c = math.cos(q[i])
        r00, r01, r02 = c * g00 + s * g01, c * g01 - s * g00, g02
        r10, r11, r12 = c * g10 + s * g11, c * g11 - s * g10, g12
        r20, r21, r22 = c * g20 + s * g21, c * g21 - s * g20, g22
        j = W_ROT
        W[i, j], W[i, j + 1], W[i, j + 2] = r00, r01, r02
        W[i, j + 3], W[i, j + 4], W[i, j + 5] = r10, r11, r12
        W[i, j + 6], W[i, j + 7], W[i, j + 8] = r20, r21, r22
        W[i, W_POS], W[i, W_POS + 1], W[i, W_POS + 2] = px, py, pz
        # S = [z; p x z]; dS/dt = v_{i-1} x S = [w x z; w x m + nu x z].
        z0, z1, z2 = g02, g12, g22
        m0, m1, m2 = _cross(px, py, pz, z0, z1, z2)
        W[i, W_AXIS], W[i, W_AXIS + 1], W[i, W_AXIS + 2] = z0, z1, z2
        W[i, W_AXIS + 3], W[i, W_AXIS + 4], W[i, W_AXIS + 5] = m0, m1, m2
        a0, a1, a2 = _cross(w0, w1, w2, z0, z1, z2)
        b0, b1, b2 = _cross(w0, w1, w2, m0, m1, m2)
        e0, e1, e2 = _cross(n0, n1, n2, z0, z1, z2)
        W[i, W_DAXIS], W[i, W_DAXIS + 1], W[i, W_DAXIS + 2] = a0, a1, a2
        W[i, W_DAXIS + 3], W[i, W_DAXIS + 4], W[i, W_DAXIS + 5] = b0 + e0, b1 + e1, b2 + e2
        qdi = qd[i]
        w0, w1, w2 = w0 + z0 * qdi, w1 + z1 * qdi, w2 + z2 * qdi
        n0, n1, n2 = n0 + m0 * qdi, n1 + m1 * qdi, n2 + m2 * qdi
        W[i, W_VEL], W[i, W_VEL + 1], W[i, W_VEL + 2] = w0, w1, w2
        W[i, W_VEL + 3], W[i, W_VEL + 4], W[i, W_VEL + 5] = n0, n1, n2
        # World inertia: c_w = p + R c; T = R Ic; R Ic R' = T R'.
        mass = K[o + K_MASS]
        l0, l1, l2 = K[o + K_COM], K[o + K_COM + 1], K[o + K_COM + 2]
        cx = px + r00 * l0 + r01 * l1 + r02 * l2
        cy = py + r10 * l0 + r11 * l1 + r12 * l2
        cz = pz + r20 * l0 + r21 * l1 + r22 * l2
        j = o + K_INERTIA
        ixx, ixy, ixz, iyy, iyz, izz = K[j], K[j + 1], K[j + 2], K[j + 3], K[j + 4], K[j + 5]
        t00 = r00 * ixx + r01 * ixy + r02 * ixz
        t01 = r00 * ixy + r01 * iyy + r02 * iyz
        t02 = r00 * ixz + r01 * iyz + r02 * izz
        t10 = r10 * ixx + r11 * ixy + r12 * ixz
        t11 = r10 * ixy + r11 * iyy + r12 * iyz
        t12 = r10 * ixz + r11 * iyz + r12 * izz
        t20 = r20 * ixx + r21 * ixy + r22 * ixz
        t21 = r20 * ixy + r21 * iyy + r22 * iyz
        t22 = r20 * ixz + r21 * iyz + r22 * izz
        cc = cx * cx + cy * cy + cz * cz
        hx, hy, hz = mass * cx, mass * cy, mass * cz
        Ixx = t00 * r00 + t01 * r01 + t02 * r02 + mass * cc - hx * cx
        Ixy = t00 * r10 + t01 * r11 + t02 * r12 - hx * cy
        Ixz = t00 * r20 + t01 * r21 + t02 * r22 - hx * cz
        Iyy = t10 * r10 + t11 * r11 + t12 * r12 + mass * cc - hy * cy
        Iyz = t10 * r20 + t11 * r21 + t12 * r22 - hy * cz
        Izz = t20 * r20 + t21 * r21 + t22 * r22 + mass * cc - hz * cz
        W[i, W_INERTIA], W[i, W_INERTIA + 1], W[i, W_INERTIA + 2], W[i, W_INERTIA + 3] = mass, hx, hy, hz
        W[i, W_INERTIA + 4], W[i, W_INERTIA + 5], W[i, W_INERTIA + 6] = Ixx, Ixy, Ixz
        W[i, W_INERTIA + 7], W[i, W_INERTIA + 8], W[i, W_INERTIA + 9] = Iyy, Iyz, Izz
        # Momentum [I_O w + h x nu; m nu - h x w] and bias force [w x hn + nu x hf; w x hf].
        d0, d1, d2 = _cross(hx, hy, hz, n0, n1, n2)
        hn0 = Ixx * w0 + Ixy * w1 + Ixz * w2 + d0
        hn1 = Ixy * w0 + Iyy * w1 + Iyz * w2 + d1
        hn2 = Ixz * w0 + Iyz * w1 + Izz * w2 + d2
        d0, d1, d2 = _cross(hx, hy, hz, w0, w1, w2)
        hf0, hf1, hf2 = mass * n0 - d0, mass * n1 - d1, mass * n2 - d2
        W[i, W_MOMENTUM], W[i, W_MOMENTUM + 1], W[i, W_MOMENTUM + 2] = hn0, hn1, hn2
        W[i, W_MOMENTUM + 3], W[i, W_MOMENTUM + 4], W[i, W_MOMENTUM + 5] = hf0, hf1, hf2
        a0, a1, a2 = _cross(w0, w1, w2, hn0, hn1, hn2)
        b0, b1, b2 = _cross(n0, n1, n2, hf0, hf1, hf2)
        e0, e1, e2 = _cross(w0, w1, w2, hf0, hf1, hf2)
        W[i, W_BIAS], W[i, W_BIAS + 1], W[i, W_BIAS + 2] = a0 + b0, a1 + b1, a2 + b2
        W[i, W_BIAS + 3], W[i, W_BIAS + 4], W[i, W_BIAS + 5] = e0, e1, e2


@njit
def aba(K, n, q, qd, tau, qdd, W):  # noqa: ANN001, ANN201
    """qdd = M(q)^-1 (tau - C(q, qd) qd - g(q)) (armature in M) into ``qdd`` (n,); ``W`` a (n, WIDTH) scratch.

    After :func:`kinematics`, from the tip (RBDA Table 7.1's second loop, in world coordinates,
    where a child's contribution is added to its parent's untransformed):
    ``I^A_i = I_i + (I^A_{i+1} - U U' / D)``, ``p^A_i = v_i x* I_i v_i + p^a_{i+1}``, with for
    each joint ``U = I^A S``, ``D = S' U + armature``, ``u = tau_i - S' p^A`` and
    ``p^a = p^A + (I^A - U U' / D) c + U u / D``, ``c = (dS/dt) qd_i``. In a chain the running
    I^A (symmetric: blocks A and C symmetric, B) and p^A are local variables. Then from the base,
    with the base acceleration -g: ``qdd_i = (u - U' (a_{i-1} + c)) / D`` and
    ``a_i = a_{i-1} + c + S qdd_i``, where ``u - U' c`` and 1 / D come from the backward pass
    (off the base-to-tip dependency chain). Nothing is allocated.
    """
    kinematics(K, n, q, qd, W)
    # What the child passes on: I^A - U U' / D as A (sym), B, C (sym) blocks, and p^a.
    A00 = A01 = A02 = A11 = A12 = A22 = 0.0
    B00 = B01 = B02 = B10 = B11 = B12 = B20 = B21 = B22 = 0.0
    C00 = C01 = C02 = C11 = C12 = C22 = 0.0
    p0 = p1 = p2 = p3 = p4 = p5 = 0.0
    for i in range(n - 1, -1, -1):
        # I^A_i = [[I_O, [h]x], [-[h]x, m 1]] + the child's part.
        j = W_INERTIA
        mass, hx, hy, hz = W[i, j], W[i, j + 1], W[i, j + 2], W[i, j + 3]
        A00 += W[i, j + 4]
        A01 += W[i, j + 5]
        A02 += W[i, j + 6]
        A11 += W[i, j + 7]
        A12 += W[i, j + 8]
        A22 += W[i, j + 9]
        B01 -= hz
        B02 += hy
        B10 += hz
        B12 -= hx
        B20 -= hy
        B21 += hx
        C00 += mass
        C11 += mass
        C22 += mass
        p0 += W[i, W_BIAS]
        p1 += W[i, W_BIAS + 1]
        p2 += W[i, W_BIAS + 2]
        p3 += W[i, W_BIAS + 3]
        p4 += W[i, W_BIAS + 4]
        p5 += W[i, W_BIAS + 5]
        # U = I^A S, D, u.
        z0, z1, z2 = W[i, W_AXIS], W[i, W_AXIS + 1], W[i, W_AXIS + 2]
        m0, m1, m2 = W[i, W_AXIS + 3], W[i, W_AXIS + 4], W[i, W_AXIS + 5]
        U0 = _dot6(A00, A01, A02, B00, B01, B02, z0, z1, z2, m0, m1, m2)
        U1 = _dot6(A01, A11, A12, B10, B11, B12, z0, z1, z2, m0, m1, m2)
        U2 = _dot6(A02, A12, A22, B20, B21, B22, z0, z1, z2, m0, m1, m2)
        U3 = _dot6(B00, B10, B20, C00, C01, C02, z0, z1, z2, m0, m1, m2)
        U4 = _dot6(B01, B11, B21, C01, C11, C12, z0, z1, z2, m0, m1, m2)
        U5 = _dot6(B02, B12, B22, C02, C12, C22, z0, z1, z2, m0, m1, m2)
        D = _dot6(z0, z1, z2, m0, m1, m2, U0, U1, U2, U3, U4, U5) + K[STRIDE * i + K_ARMATURE]
        ui = tau[i] - _dot6(z0, z1, z2, m0, m1, m2, p0, p1, p2, p3, p4, p5)
        W[i, W_U], W[i, W_U + 1], W[i, W_U + 2] = U0, U1, U2
        W[i, W_U + 3], W[i, W_U + 4], W[i, W_U + 5] = U3, U4, U5
        inv = 1.0 / D
        qdi = qd[i]
        c0, c1, c2 = W[i, W_DAXIS] * qdi, W[i, W_DAXIS + 1] * qdi, W[i, W_DAXIS + 2] * qdi
        c3, c4, c5 = W[i, W_DAXIS + 3] * qdi, W[i, W_DAXIS + 4] * qdi, W[i, W_DAXIS + 5] * qdi
        W[i, W_D] = inv
        W[i, W_TAU] = ui - _dot6(U0, U1, U2, U3, U4, U5, c0, c1, c2, c3, c4, c5)
        if i == 0:
            break
        # I^a = I^A - U U' / D, with V = U / D.
        V0, V1, V2, V3, V4, V5 = U0 * inv, U1 * inv, U2 * inv, U3 * inv, U4 * inv, U5 * inv
        A00 -= U0 * V0
        A01 -= U0 * V1
        A02 -= U0 * V2
        A11 -= U1 * V1
        A12 -= U1 * V2
        A22 -= U2 * V2
        B00 -= U0 * V3
        B01 -= U0 * V4
        B02 -= U0 * V5
        B10 -= U1 * V3
        B11 -= U1 * V4
        B12 -= U1 * V5
        B20 -= U2 * V3
        B21 -= U2 * V4
        B22 -= U2 * V5
        C00 -= U3 * V3
        C01 -= U3 * V4
        C02 -= U3 * V5
        C11 -= U4 * V4
        C12 -= U4 * V5
        C22 -= U5 * V5
        # p^a = p^A + I^a c + V u.
        p0 += _dot6(A00, A01, A02, B00, B01, B02, c0, c1, c2, c3, c4, c5) + V0 * ui
        p1 += _dot6(A01, A11, A12, B10, B11, B12, c0, c1, c2, c3, c4, c5) + V1 * ui
        p2 += _dot6(A02, A12, A22, B20, B21, B22, c0, c1, c2, c3, c4, c5) + V2 * ui
        p3 += _dot6(B00, B10, B20, C00, C01, C02, c0, c1, c2, c3, c4, c5) + V3 * ui
        p4 += _dot6(B01, B11, B21, C01, C11, C12, c0, c1, c2, c3, c4, c5) + V4 * ui
        p5 += _dot6(B02, B12, B22, C02, C12, C22, c0, c1, c2, c3, c4, c5) + V5 * ui
    # From the base: a_0 = -gravity.
    g = STRIDE * n
    a0, a1, a2, a3, a4, a5 = 0.0, 0.0, 0.0, -K[g], -K[g + 1], -K[g + 2]
    for i in range(n):
        U0, U1, U2 = W[i, W_U], W[i, W_U + 1], W[i, W_U + 2]
        U3, U4, U5 = W[i, W_U + 3], W[i, W_U + 4], W[i, W_U + 5]
        Ua = _dot6(U0, U1, U2, U3, U4, U5, a0, a1, a2, a3, a4, a5)
        qddi = (W[i, W_TAU] - Ua) * W[i, W_D]
        qdd[i] = qddi
        qdi = qd[i]
        a0 += W[i, W_DAXIS] * qdi + W[i, W_AXIS] * qddi
        a1 += W[i, W_DAXIS + 1] * qdi + W[i, W_AXIS + 1] * qddi
        a2 += W[i, W_DAXIS + 2] * qdi + W[i, W_AXIS + 2] * qddi
        a3 += W[i, W_DAXIS + 3] * qdi + W[i, W_AXIS + 3] * qddi
        a4 += W[i, W_DAXIS + 4] * qdi + W[i, W_AXIS + 4] * qddi
        a5 += W[i, W_DAXIS + 5] * qdi + W[i, W_AXIS + 5] * qddi


@njit
def _euler(K, n, T, q, qd, u, v, W, tau, a, qn, qdn):  # noqa: ANN001, ANN201
    """One step of (3) with viscous friction (tau = u - fv qd), ``v`` added: into qn, qdn."""
    for j in range(n):
        tau[j] = u[j] - K[STRIDE * j + K_FV] * qd[j]
    aba(K, n, q, qd, tau, a, W)
    for j in range(n):
        qn[j] = q[j] + T * qd[j] + v[j]
        qdn[j] = qd[j] + T * a[j] + v[n + j]


@njit
def step(K, n, T, x, u, v, out):  # noqa: ANN001, ANN201
    """(3): ``out`` (2n,) = f(x, u) + v."""
    W = np.empty((n, WIDTH))
    buf = np.empty((4, n))
    _euler(K, n, T, x[:n], x[n:], u, v, W, buf[0], buf[1], buf[2], buf[3])
    out[:n] = buf[2]
    out[n:] = buf[3]


@njit
def free_trajectory(K, n, T, x, u, v, N, out):  # noqa: ANN001, ANN201
    """(13)-(14) for the input ``u`` held and the disturbance ``v``: outputs into ``out`` (N, n)."""
    W = np.empty((n, WIDTH))
    tau = np.empty(n)
    a = np.empty(n)
    q = x[:n].copy()
    qd = x[n:].copy()
    qn = np.empty(n)
    qdn = np.empty(n)
    for i in range(N):
        _euler(K, n, T, q, qd, u, v, W, tau, a, qn, qdn)
        for j in range(n):
            q[j] = qn[j]
            qd[j] = qdn[j]
            out[i, j] = qn[j]


@njit
def rollout(K, n, T, x, U, v, out):  # noqa: ANN001, ANN201
    """States for inputs ``U`` (len, n) per (11) into ``out`` (len, 2n)."""
    W = np.empty((n, WIDTH))
    tau = np.empty(n)
    a = np.empty(n)
    q = x[:n].copy()
    qd = x[n:].copy()
    qn = np.empty(n)
    qdn = np.empty(n)
    for i in range(U.shape[0]):
        _euler(K, n, T, q, qd, U[i], v, W, tau, a, qn, qdn)
        for j in range(n):
            q[j] = qn[j]
            qd[j] = qdn[j]
            out[i, j] = qn[j]
            out[i, n + j] = qdn[j]


@njit
def predict_into(K, n, T, x, us, v, n_var, out):  # noqa: ANN001, ANN201
    """Outputs (11)-(12) flat into ``out`` (N n,) for the inputs ``us`` (N, n): the first ``n_var`` vary,
    then the last is held (the same steps as :func:`rollout` then :func:`free_trajectory`)."""
    N = us.shape[0]
    W = np.empty((n, WIDTH))
    tau = np.empty(n)
    a = np.empty(n)
    q = x[:n].copy()
    qd = x[n:].copy()
    qn = np.empty(n)
    qdn = np.empty(n)
    for i in range(N):
        _euler(K, n, T, q, qd, us[i] if i < n_var else us[N - 1], v, W, tau, a, qn, qdn)
        for j in range(n):
            q[j] = qn[j]
            qd[j] = qdn[j]
            out[i * n + j] = qn[j]


@njit
def accelerations(K, n, q, qd, tau, out):  # noqa: ANN001, ANN201
    """:func:`aba` as an entry point (tests, forward dynamics)."""
    aba(K, n, q, qd, tau, out, np.empty((n, WIDTH)))


def unit_chain() -> np.ndarray:
    """The constants of a one-joint chain (a unit mass and inertia, gravity along -z): the warm-ups' arm."""
    K = np.zeros(STRIDE + 3)
    K[K_ROT], K[K_ROT + 4], K[K_ROT + 8] = 1.0, 1.0, 1.0
    K[K_MASS] = 1.0
    K[K_INERTIA], K[K_INERTIA + 3], K[K_INERTIA + 5] = 1.0, 1.0, 1.0
    K[STRIDE + 2] = -9.81
    return K


def warm_up() -> None:
    """Compile (or load) this module's kernels for float64 arrays (a one-joint chain)."""
    K = unit_chain()
    x, u, v = np.zeros(2), np.zeros(1), np.zeros(2)
    step(K, 1, 0.001, x, u, v, np.empty(2))
    free_trajectory(K, 1, 0.001, x, u, v, 2, np.empty((2, 1)))
    rollout(K, 1, 0.001, x, np.zeros((2, 1)), v, np.empty((2, 2)))
    accelerations(K, 1, x[:1], x[1:], u, np.empty(1))
