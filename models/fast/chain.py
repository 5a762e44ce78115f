"""Compiled forward dynamics of a serial chain of hinges (the Menagerie arms), from a Pinocchio model.

:func:`aba` is Featherstone's articulated-body algorithm (Rigid Body Dynamics Algorithms, 2008,
Table 7.1) in scalar loops over 3-vectors and 3x3 blocks, spatial vectors angular part first.
It reads the same Pinocchio ``Model`` the controller's :class:`models.pinocchio_model.PinocchioModel`
wraps (joint placements, axes, link inertias, armature, gravity) and equals ``pinocchio.aba``
to rounding (``tests/test_fast_chain.py``: 1e-12 relative). :class:`CompiledChainModel` puts
it behind the :class:`models.robot.EulerModel` interface for the Euler step, the free
trajectory (13) and the rollouts; the Jacobians and sensitivities stay Pinocchio's analytic
derivatives (``computeABADerivatives``).

Supported: every joint one-dof revolute (Pinocchio's RX, RY, RZ or RevoluteUnaligned), joint
i's parent joint i - 1, q in Pinocchio's joint order. :func:`chain_constants` returns None for
anything else, and the generic NumPy model is used.

Constants ``K`` per joint (``STRIDE`` values): the placement's rotation (3x3, row-major) and
translation (3), the axis (3), mass (1), centre of mass (3), rotational inertia about it (3x3),
armature (1), viscous friction (1); then gravity (3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from models.fast import njit
from models.robot import EulerModel

STRIDE = 30
WIDTH = 200
"""Columns of aba's scratch W."""
_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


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
    for i in range(1, n + 1):
        if model.parents[i] != i - 1:
            return None
        joint = model.joints[i]
        name = joint.shortname()
        if name in _AXES:
            axis = np.array(_AXES[name])
        elif name == "JointModelRevoluteUnaligned":
            axis = np.array(joint.extract().axis, dtype=float)
        else:
            return None
        pl = model.jointPlacements[i]
        inertia = model.inertias[i]
        o = STRIDE * (i - 1)
        K[o : o + 9] = np.asarray(pl.rotation, dtype=float).ravel()
        K[o + 9 : o + 12] = np.asarray(pl.translation, dtype=float)
        K[o + 12 : o + 15] = axis
        K[o + 15] = inertia.mass
        K[o + 16 : o + 19] = np.asarray(inertia.lever, dtype=float)
        K[o + 19 : o + 28] = np.asarray(inertia.inertia, dtype=float).ravel()
        K[o + 28] = model.armature[i - 1]
        K[o + 29] = robot.fv[i - 1]
    K[STRIDE * n :] = np.asarray(model.gravity.linear, dtype=float)
    return K


@njit
def _cross(a0, a1, a2, b0, b1, b2):  # noqa: ANN001, ANN201
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit
def aba(K, n, q, qd, tau, qdd, W):  # noqa: ANN001, ANN201
    """qdd = M(q)^-1 (tau - C(q, qd) qd - g(q)) (armature in M) into ``qdd`` (n,); ``W`` a (n, WIDTH) scratch.

    Per joint, W holds E (0:9, the parent -> child rotation), r (9:12), v (12:18), c (18:24), the
    articulated inertia's blocks A (24:33), B (33:42) and C (43:52), the bias force (52:58), U
    (58:64), D (64) and u (65); row 0's columns 66: hold the per-call temporaries. Nothing is allocated.
    """
    g0, g1, g2 = K[STRIDE * n], K[STRIDE * n + 1], K[STRIDE * n + 2]
    P = W[:, 52:58]  # articulated bias forces
    U = W[:, 58:64]
    D = W[:, 64]
    uu = W[:, 65]
    Z = W[0, 66:]
    wp = Z[0:6]  # parent velocity
    wp[:] = 0.0
    Ia = Z[6:42].reshape((6, 6))
    pa = Z[42:48]
    R = Z[48:84].reshape((6, 6))
    Bn = Z[84:93].reshape((3, 3))
    ap = Z[93:99]
    T3 = Z[99:108].reshape((3, 3))
    for i in range(n):
        o = STRIDE * i
        ax0, ax1, ax2 = K[o + 12], K[o + 13], K[o + 14]
        s = math.sin(q[i])
        c = math.cos(q[i])
        t = 1.0 - c
        # Rotation about the axis (Rodrigues), then the child's axes in parent coordinates Rc = Rp RJ.
        RJ = (
            c + t * ax0 * ax0,
            t * ax0 * ax1 - s * ax2,
            t * ax0 * ax2 + s * ax1,
            t * ax1 * ax0 + s * ax2,
            c + t * ax1 * ax1,
            t * ax1 * ax2 - s * ax0,
            t * ax2 * ax0 - s * ax1,
            t * ax2 * ax1 + s * ax0,
            c + t * ax2 * ax2,
        )
        for a in range(3):
            for b in range(3):
                # E = Rc' (parent -> child coordinates): E[a, b] = Rc[b, a] = sum_k Rp[b, k] RJ[k, a]
                W[i, 3 * a + b] = (
                    K[o + 3 * b] * RJ[a] + K[o + 3 * b + 1] * RJ[3 + a] + K[o + 3 * b + 2] * RJ[6 + a]
                )
        r0, r1, r2 = K[o + 9], K[o + 10], K[o + 11]
        W[i, 9], W[i, 10], W[i, 11] = r0, r1, r2
        # v = X v_parent + S qd: w_c = E w_p, v_c = E (v_p + w_p x r)
        wx, wy, wz = wp[0], wp[1], wp[2]
        cx, cy, cz = _cross(wx, wy, wz, r0, r1, r2)
        lx, ly, lz = wp[3] + cx, wp[4] + cy, wp[5] + cz
        E = W[i, 0:9]
        w0 = E[0] * wx + E[1] * wy + E[2] * wz
        w1 = E[3] * wx + E[4] * wy + E[5] * wz
        w2 = E[6] * wx + E[7] * wy + E[8] * wz
        v0 = E[0] * lx + E[1] * ly + E[2] * lz
        v1 = E[3] * lx + E[4] * ly + E[5] * lz
        v2 = E[6] * lx + E[7] * ly + E[8] * lz
        qdi = qd[i]
        j0, j1, j2 = ax0 * qdi, ax1 * qdi, ax2 * qdi
        w0 += j0
        w1 += j1
        w2 += j2
        W[i, 12], W[i, 13], W[i, 14], W[i, 15], W[i, 16], W[i, 17] = w0, w1, w2, v0, v1, v2
        # c = v x (S qd) = [w x j; v x j]
        c0, c1, c2 = _cross(w0, w1, w2, j0, j1, j2)
        c3, c4, c5 = _cross(v0, v1, v2, j0, j1, j2)
        W[i, 18], W[i, 19], W[i, 20], W[i, 21], W[i, 22], W[i, 23] = c0, c1, c2, c3, c4, c5
        # Rigid-body inertia about the child's origin: A = Ic - m [c]x[c]x, B = m [c]x, C = m 1.
        m = K[o + 15]
        p0, p1, p2 = K[o + 16], K[o + 17], K[o + 18]
        cc = p0 * p0 + p1 * p1 + p2 * p2
        pc = (p0, p1, p2)
        for a in range(3):
            for b in range(3):
                W[i, 24 + 3 * a + b] = K[o + 19 + 3 * a + b] + m * ((cc if a == b else 0.0) - pc[a] * pc[b])
        # B = m [c]x
        W[i, 33], W[i, 34], W[i, 35] = 0.0, -m * p2, m * p1
        W[i, 36], W[i, 37], W[i, 38] = m * p2, 0.0, -m * p0
        W[i, 39], W[i, 40], W[i, 41] = -m * p1, m * p0, 0.0
        W[i, 42] = m  # C = m 1 (its diagonal, kept in the full block below as IA evolves)
        for a in range(9):
            W[i, 43 + a] = 0.0
        W[i, 43] = m
        W[i, 47] = m
        W[i, 51] = m
        # pA = v x* (I v): h = [A w + B v; B' w + C v]
        A = W[i, 24:33]
        B = W[i, 33:42]
        h0 = A[0] * w0 + A[1] * w1 + A[2] * w2 + B[0] * v0 + B[1] * v1 + B[2] * v2
        h1 = A[3] * w0 + A[4] * w1 + A[5] * w2 + B[3] * v0 + B[4] * v1 + B[5] * v2
        h2 = A[6] * w0 + A[7] * w1 + A[8] * w2 + B[6] * v0 + B[7] * v1 + B[8] * v2
        h3 = B[0] * w0 + B[3] * w1 + B[6] * w2 + m * v0
        h4 = B[1] * w0 + B[4] * w1 + B[7] * w2 + m * v1
        h5 = B[2] * w0 + B[5] * w1 + B[8] * w2 + m * v2
        # v x* h = [w x h_n + v x h_f; w x h_f]
        a0, a1, a2 = _cross(w0, w1, w2, h0, h1, h2)
        b0, b1, b2 = _cross(v0, v1, v2, h3, h4, h5)
        d0, d1, d2 = _cross(w0, w1, w2, h3, h4, h5)
        P[i, 0], P[i, 1], P[i, 2] = a0 + b0, a1 + b1, a2 + b2
        P[i, 3], P[i, 4], P[i, 5] = d0, d1, d2
        for k in range(6):
            wp[k] = W[i, 12 + k]
    # Pass 2: articulated inertias and bias forces, from the tip.
    for i in range(n - 1, -1, -1):
        o = STRIDE * i
        ax0, ax1, ax2 = K[o + 12], K[o + 13], K[o + 14]
        A = W[i, 24:33]
        B = W[i, 33:42]
        Cm = W[i, 43:52]
        # U = IA S = [A ax; B' ax]
        U0 = A[0] * ax0 + A[1] * ax1 + A[2] * ax2
        U1 = A[3] * ax0 + A[4] * ax1 + A[5] * ax2
        U2 = A[6] * ax0 + A[7] * ax1 + A[8] * ax2
        U3 = B[0] * ax0 + B[3] * ax1 + B[6] * ax2
        U4 = B[1] * ax0 + B[4] * ax1 + B[7] * ax2
        U5 = B[2] * ax0 + B[5] * ax1 + B[8] * ax2
        Di = ax0 * U0 + ax1 * U1 + ax2 * U2 + K[o + 28]
        ui = tau[i] - (ax0 * P[i, 0] + ax1 * P[i, 1] + ax2 * P[i, 2])
        U[i, 0], U[i, 1], U[i, 2], U[i, 3], U[i, 4], U[i, 5] = U0, U1, U2, U3, U4, U5
        D[i] = Di
        uu[i] = ui
        if i == 0:
            break
        # Ia = IA - U U' / D ; pa = pA + Ia c + U u / D
        Uv = (U0, U1, U2, U3, U4, U5)
        for a in range(3):
            for b in range(3):
                Ia[a, b] = A[3 * a + b]
                Ia[a, 3 + b] = B[3 * a + b]
                Ia[3 + a, b] = B[3 * b + a]
                Ia[3 + a, 3 + b] = Cm[3 * a + b]
        inv = 1.0 / Di
        for a in range(6):
            for b in range(6):
                Ia[a, b] -= Uv[a] * Uv[b] * inv
        cv = W[i, 18:24]
        for a in range(6):
            s_ = P[i, a] + Uv[a] * ui * inv
            for b in range(6):
                s_ += Ia[a, b] * cv[b]
            pa[a] = s_
        # To the parent: I_p += X' Ia X, p_p += X' pa, with X from the rotation E and the shift r.
        E = W[i, 0:9]
        r0, r1, r2 = W[i, 9], W[i, 10], W[i, 11]
        # Rotate the blocks into parent axes: A' = E' A E etc. (E' maps child -> parent coordinates).
        for blk_r in range(2):
            for blk_c in range(2):
                # T = Y E, then R = E' T: 54 products instead of 162.
                for k in range(3):
                    for b in range(3):
                        T3[k, b] = (
                            Ia[3 * blk_r + k, 3 * blk_c] * E[b]
                            + Ia[3 * blk_r + k, 3 * blk_c + 1] * E[3 + b]
                            + Ia[3 * blk_r + k, 3 * blk_c + 2] * E[6 + b]
                        )
                for a in range(3):
                    for b in range(3):
                        R[3 * blk_r + a, 3 * blk_c + b] = (
                            E[a] * T3[0, b] + E[3 + a] * T3[1, b] + E[6 + a] * T3[2, b]
                        )
        # Shift by r: A'' = A' + [r]x B'^T - (B' + [r]x C')[r]x ; B'' = B' + [r]x C' ; C'' = C'.
        rx = ((0.0, -r2, r1), (r2, 0.0, -r0), (-r1, r0, 0.0))
        for a in range(3):
            for b in range(3):
                s_ = R[a, 3 + b]
                for k in range(3):
                    s_ += rx[a][k] * R[3 + k, 3 + b]
                Bn[a, b] = s_
        pidx = i - 1
        Ap = W[pidx, 24:33]
        Bp = W[pidx, 33:42]
        Cp = W[pidx, 43:52]
        for a in range(3):
            for b in range(3):
                s_ = R[a, b]
                for k in range(3):
                    s_ += rx[a][k] * R[b, 3 + k]  # [r]x B'^T
                    s_ -= Bn[a, k] * rx[k][b]
                Ap[3 * a + b] += s_
                Bp[3 * a + b] += Bn[a, b]
                Cp[3 * a + b] += R[3 + a, 3 + b]
        # Forces to the parent: f_p = E' f_f ; n_p = E' n + r x f_p.
        fx = E[0] * pa[3] + E[3] * pa[4] + E[6] * pa[5]
        fy = E[1] * pa[3] + E[4] * pa[4] + E[7] * pa[5]
        fz = E[2] * pa[3] + E[5] * pa[4] + E[8] * pa[5]
        nx_ = E[0] * pa[0] + E[3] * pa[1] + E[6] * pa[2]
        ny_ = E[1] * pa[0] + E[4] * pa[1] + E[7] * pa[2]
        nz_ = E[2] * pa[0] + E[5] * pa[1] + E[8] * pa[2]
        t0, t1, t2 = _cross(r0, r1, r2, fx, fy, fz)
        P[pidx, 0] += nx_ + t0
        P[pidx, 1] += ny_ + t1
        P[pidx, 2] += nz_ + t2
        P[pidx, 3] += fx
        P[pidx, 4] += fy
        P[pidx, 5] += fz
    # Pass 3: accelerations from the base, a_0 = -gravity.
    ap[0], ap[1], ap[2] = 0.0, 0.0, 0.0
    ap[3], ap[4], ap[5] = -g0, -g1, -g2
    for i in range(n):
        o = STRIDE * i
        E = W[i, 0:9]
        r0, r1, r2 = W[i, 9], W[i, 10], W[i, 11]
        wx, wy, wz = ap[0], ap[1], ap[2]
        cx, cy, cz = _cross(wx, wy, wz, r0, r1, r2)
        lx, ly, lz = ap[3] + cx, ap[4] + cy, ap[5] + cz
        a0 = E[0] * wx + E[1] * wy + E[2] * wz + W[i, 18]
        a1 = E[3] * wx + E[4] * wy + E[5] * wz + W[i, 19]
        a2 = E[6] * wx + E[7] * wy + E[8] * wz + W[i, 20]
        a3 = E[0] * lx + E[1] * ly + E[2] * lz + W[i, 21]
        a4 = E[3] * lx + E[4] * ly + E[5] * lz + W[i, 22]
        a5 = E[6] * lx + E[7] * ly + E[8] * lz + W[i, 23]
        qddi = (
            uu[i] - (U[i, 0] * a0 + U[i, 1] * a1 + U[i, 2] * a2 + U[i, 3] * a3 + U[i, 4] * a4 + U[i, 5] * a5)
        ) / D[i]
        qdd[i] = qddi
        ap[0] = a0 + K[o + 12] * qddi
        ap[1] = a1 + K[o + 13] * qddi
        ap[2] = a2 + K[o + 14] * qddi
        ap[3], ap[4], ap[5] = a3, a4, a5


@njit
def _euler(K, n, T, q, qd, u, v, W, a, qn, qdn):  # noqa: ANN001, ANN201
    """One step of (3) with viscous friction (tau = u - fv qd), ``v`` added: into qn, qdn."""
    tau = W[n - 1, 66 : 66 + n] if n > 1 else W[0, 180 : 180 + n]
    for j in range(n):
        tau[j] = u[j] - K[STRIDE * j + 29] * qd[j]
    aba(K, n, q, qd, tau, a, W)
    for j in range(n):
        qn[j] = q[j] + T * qd[j] + v[j]
        qdn[j] = qd[j] + T * a[j] + v[n + j]


@njit
def step(K, n, T, x, u, v, out):  # noqa: ANN001, ANN201
    """(3): ``out`` (2n,) = f(x, u) + v."""
    W = np.empty((n, WIDTH))
    a = np.empty(n)
    qn = np.empty(n)
    qdn = np.empty(n)
    _euler(K, n, T, x[:n], x[n:], u, v, W, a, qn, qdn)
    out[:n] = qn
    out[n:] = qdn


@njit
def free_trajectory(K, n, T, x, u, v, N, out):  # noqa: ANN001, ANN201
    """(13)-(14) for the input ``u`` held and the disturbance ``v``: outputs into ``out`` (N, n)."""
    W = np.empty((n, WIDTH))
    a = np.empty(n)
    q = x[:n].copy()
    qd = x[n:].copy()
    qn = np.empty(n)
    qdn = np.empty(n)
    for i in range(N):
        _euler(K, n, T, q, qd, u, v, W, a, qn, qdn)
        for j in range(n):
            q[j] = qn[j]
            qd[j] = qdn[j]
            out[i, j] = qn[j]


@njit
def rollout(K, n, T, x, U, v, out):  # noqa: ANN001, ANN201
    """States for inputs ``U`` (len, n) per (11) into ``out`` (len, 2n)."""
    W = np.empty((n, WIDTH))
    a = np.empty(n)
    q = x[:n].copy()
    qd = x[n:].copy()
    qn = np.empty(n)
    qdn = np.empty(n)
    for i in range(U.shape[0]):
        _euler(K, n, T, q, qd, U[i], v, W, a, qn, qdn)
        for j in range(n):
            q[j] = qn[j]
            qd[j] = qdn[j]
            out[i, j] = qn[j]
            out[i, n + j] = qdn[j]


@njit
def accelerations(K, n, q, qd, tau, out):  # noqa: ANN001, ANN201
    """:func:`aba` as an entry point (tests, forward dynamics)."""
    aba(K, n, q, qd, tau, out, np.empty((n, WIDTH)))


def _f64(a: Any) -> np.ndarray:
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


class CompiledChainModel(EulerModel):
    """The Euler model (3) of a serial revolute chain with the compiled ABA for steps, free trajectory and
    rollouts.

    Jacobians and sensitivities are the generic ones (Pinocchio's analytic ABA derivatives).

    Parameters
    ----------
    robot : a :class:`models.pinocchio_model.PinocchioModel` that :func:`chain_constants` supports.
    Tc : sampling period, also the Euler step [s].
    K : its constants (from :func:`chain_constants`).
    """

    compiled = True

    def __init__(self, robot: Any, Tc: float, K: np.ndarray) -> None:
        super().__init__(robot, Tc)
        self.K = K
        self._zero = np.zeros(self.nx)

    def f(self, x: Sequence[float], u: Sequence[float]) -> np.ndarray:
        """``x(k+1) = f(x(k), u(k))`` of (3), (2n,)."""
        out = np.empty(self.nx)
        step(self.K, self.n, self.Tc, _f64(x), _f64(u), self._zero, out)
        return out

    def free_trajectory(
        self, x: Sequence[float], u: Sequence[float], v: Sequence[float], N: int
    ) -> np.ndarray:
        """Outputs (13)-(14): (N, n) [rad]."""
        out = np.empty((N, self.n))
        free_trajectory(self.K, self.n, self.Tc, _f64(x), _f64(u), _f64(v), int(N), out)
        return out

    def rollout(self, x: Sequence[float], U: np.ndarray, v: Sequence[float] | None = None) -> np.ndarray:
        """States ``x(k+p|k)``, p = 1..len(U): (len, 2n)."""
        U = np.ascontiguousarray(U, dtype=float).reshape(-1, self.n)
        out = np.empty((len(U), self.nx))
        rollout(self.K, self.n, self.Tc, _f64(x), U, self._zero if v is None else _f64(v), out)
        return out

    def predict(
        self, x: Sequence[float], us: Sequence[Sequence[float]], v: Sequence[float], n_var: int
    ) -> np.ndarray:
        """Outputs (11)-(12), flat (N n,): ``n_var`` varying inputs, then the last one held."""
        U = np.ascontiguousarray(us, dtype=float).reshape(-1, self.n)
        N = len(U)
        head = self.rollout(x, U[:n_var], v) if n_var else np.empty((0, self.nx))
        x_var = head[-1] if n_var else _f64(x)
        tail = self.free_trajectory(x_var, U[-1], v, N - n_var) if n_var < N else np.empty((0, self.n))
        return np.concatenate([head[:, : self.n].ravel(), tail.ravel()])


def warm_up() -> None:
    """Compile (or load) this module's kernels for float64 arrays (a one-joint chain)."""
    K = np.zeros(STRIDE + 3)
    K[0], K[4], K[8] = 1.0, 1.0, 1.0
    K[14] = 1.0
    K[15] = 1.0
    K[19], K[23], K[27] = 1.0, 1.0, 1.0
    K[STRIDE + 2] = -9.81
    x, u, v = np.zeros(2), np.zeros(1), np.zeros(2)
    step(K, 1, 0.001, x, u, v, np.empty(2))
    free_trajectory(K, 1, 0.001, x, u, v, 2, np.empty((2, 1)))
    rollout(K, 1, 0.001, x, np.zeros((2, 1)), v, np.empty((2, 2)))
    accelerations(K, 1, x[:1], x[1:], u, np.empty(1))
