"""The two simulated plants behind one interface: MuJoCo, and the paper's explicit-Euler model.

Both hold the torque constant over a control interval of ``n`` substeps of ``Tp`` (zero-order
hold), clip it to the torque limits (as MuJoCo's ``ctrllimited`` actuators do) and add an
optional external joint torque that is not clipped. Both are deterministic: the same calls give
bit-identical states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np

from models.errors import ConfigError
from models.mjcf import build_model
from models.params import NOMINAL, LumpedParams, with_payload

TP_DEFAULT = 1e-4  # [s]
"""The paper's simulation step Tp [s]."""

_REL_TOL = 1e-9


@runtime_checkable
class Plant(Protocol):
    """A simulated arm advanced by zero-order-hold torque over whole control intervals."""

    dt: float
    """Simulation substep Tp [s]."""

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (2,), velocities ``qd`` [rad/s] (2,) and time ``t`` [s]."""
        ...

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` substeps with motor torque ``u`` [N m] (2,) held constant.

        ``u`` is clipped to the torque limits; ``tau_ext`` [N m] (2,) is an external joint
        torque added after clipping (``None`` means zero).
        """
        ...

    @property
    def state(self) -> np.ndarray:
        """``[q1, q2, qd1, qd2]`` ([rad], [rad/s]), (4,)."""
        ...

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        ...


def substeps(Tc: float, Tp: float = TP_DEFAULT) -> int:
    """Number of plant substeps in one control period; the one check that Tc is a multiple of Tp.

    Parameters
    ----------
    Tc : control period [s].
    Tp : plant substep [s].
    """
    if not (math.isfinite(Tp) and Tp > 0.0):
        raise ConfigError(f"Tp: must be a finite number > 0 [s], got {Tp!r}")
    if not (math.isfinite(Tc) and Tc > 0.0):
        raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
    n = round(Tc / Tp)
    if n < 1 or abs(n * Tp - Tc) > _REL_TOL * Tc:
        raise ConfigError(f"Tc: must be an integer multiple of Tp = {Tp:g} s, got {Tc!r} s")
    return int(n)


def _check_tp(Tp: float) -> float:
    if not (math.isfinite(Tp) and Tp > 0.0):
        raise ConfigError(f"Tp: must be a finite number > 0 [s], got {Tp!r}")
    return float(Tp)


def _check_n(n_substeps: int) -> int:
    if isinstance(n_substeps, bool) or int(n_substeps) != n_substeps or n_substeps < 1:
        raise ConfigError(f"n_substeps: must be an integer >= 1, got {n_substeps!r}")
    return int(n_substeps)


def _clip(u: float, limit: float) -> float:
    return min(max(u, -limit), limit)


def _torques(u: Sequence[float], tau_ext: Sequence[float] | None, u_max: tuple[float, float]):
    u1, u2 = float(u[0]), float(u[1])
    if not (math.isfinite(u1) and math.isfinite(u2)):
        raise ConfigError(f"u: must be two finite torques [N m], got {tuple(u)!r}")
    u1, u2 = _clip(u1, u_max[0]), _clip(u2, u_max[1])
    if tau_ext is None:
        return u1, u2, 0.0, 0.0
    e1, e2 = float(tau_ext[0]), float(tau_ext[1])
    if not (math.isfinite(e1) and math.isfinite(e2)):
        raise ConfigError(f"tau_ext: must be two finite torques [N m], got {tuple(tau_ext)!r}")
    return u1, u2, e1, e2


class MujocoPlant:
    """The arm simulated by MuJoCo (``models/eddm.xml`` compiled by :func:`build_model`).

    Parameters
    ----------
    params : the plant's true lumped parameters.
    payload : optional point mass ``(mass [kg], distance from joint 2 [m])`` on link 2.
    Tp : MuJoCo timestep [s].

    Attributes ``model`` and ``data`` are the MuJoCo objects (for viewers and tests);
    ``params`` are the lumped parameters of the simulated arm (payload included).
    """

    def __init__(
        self,
        params: LumpedParams = NOMINAL,
        payload: tuple[float, float] | None = None,
        Tp: float = TP_DEFAULT,
    ) -> None:
        self.dt = _check_tp(Tp)
        self.model = build_model(params, payload)
        self.model.opt.timestep = self.dt
        self.data = mujoco.MjData(self.model)
        self.params = params if payload is None else with_payload(params, *payload)
        self.u_max = params.u_max
        m = self.model
        self._motors = tuple(m.actuator(n).id for n in ("shoulder_motor", "elbow_motor"))
        joints = (m.joint("shoulder"), m.joint("elbow"))
        self._qadr = tuple(int(j.qposadr[0]) for j in joints)
        self._vadr = tuple(int(j.dofadr[0]) for j in joints)
        self._t0 = 0.0
        self._k = 0
        self.reset((0.0, 0.0), (0.0, 0.0))

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (2,), velocities ``qd`` [rad/s] (2,) and time ``t`` [s]."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for i in range(2):
            d.qpos[self._qadr[i]] = float(q[i])
            d.qvel[self._vadr[i]] = float(qd[i])
        d.time = float(t)
        self._t0 = float(t)
        self._k = 0
        mujoco.mj_forward(m, d)

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` MuJoCo steps (one ``mj_step`` call) with torque ``u`` [N m] (2,)."""
        n = _check_n(n_substeps)
        u1, u2, e1, e2 = _torques(u, tau_ext, self.u_max)
        d = self.data
        d.ctrl[self._motors[0]] = u1
        d.ctrl[self._motors[1]] = u2
        d.qfrc_applied[self._vadr[0]] = e1
        d.qfrc_applied[self._vadr[1]] = e2
        mujoco.mj_step(self.model, d, nstep=n)
        self._k += n

    @property
    def state(self) -> np.ndarray:
        """``[q1, q2, qd1, qd2]`` ([rad], [rad/s]), (4,)."""
        d = self.data
        return np.array(
            [d.qpos[self._qadr[0]], d.qpos[self._qadr[1]], d.qvel[self._vadr[0]], d.qvel[self._vadr[1]]]
        )

    @property
    def time(self) -> float:
        """Simulated time [s] (``t0 + k Tp``, free of accumulated rounding)."""
        return self._t0 + self._k * self.dt


class EulerPlant:
    """The paper's plant: explicit Euler of (1)-(3) at ``Tp`` with full friction (35).

    Friction is viscous plus ``Fc sgn(qd)`` with joint 1's asymmetry (fc1_pos for qd1 > 0,
    fc1_neg for qd1 < 0) and ``sgn(0) = 0``. Eq. (34) is used with ``C21 = +p3 sin(q2) qd1``.

    Parameters
    ----------
    params : the plant's true lumped parameters.
    payload : optional point mass ``(mass [kg], distance from joint 2 [m])`` on link 2, applied
        through :func:`models.params.with_payload`.
    Tp : integration step [s].
    """

    def __init__(
        self,
        params: LumpedParams = NOMINAL,
        payload: tuple[float, float] | None = None,
        Tp: float = TP_DEFAULT,
    ) -> None:
        self.dt = _check_tp(Tp)
        self.params = params if payload is None else with_payload(params, *payload)
        self.u_max = params.u_max
        self._x = (0.0, 0.0, 0.0, 0.0)
        self._t0 = 0.0
        self._k = 0

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (2,), velocities ``qd`` [rad/s] (2,) and time ``t`` [s]."""
        self._x = (float(q[0]), float(q[1]), float(qd[0]), float(qd[1]))
        self._t0 = float(t)
        self._k = 0

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` Euler steps of (3) at ``Tp`` with torque ``u`` [N m] (2,) held."""
        n = _check_n(n_substeps)
        u1, u2, e1, e2 = _torques(u, tau_ext, self.u_max)
        u1 += e1
        u2 += e2
        p = self.params
        p1, p2, p3, p4, p5 = p.p1, p.p2, p.p3, p.p4, p.p5
        fv1, fv2, fc1p, fc1n, fc2 = p.fv1, p.fv2, p.fc1_pos, p.fc1_neg, p.fc2
        T = self.dt
        sin, cos = math.sin, math.cos
        q1, q2, w1, w2 = self._x
        for _ in range(n):
            s2 = sin(q2)
            c2 = cos(q2)
            g2 = p5 * sin(q1 + q2)
            h = p3 * s2
            m11 = p1 + 2.0 * p3 * c2
            m12 = p2 + p3 * c2
            f1 = fc1p if w1 > 0.0 else (-fc1n if w1 < 0.0 else 0.0)
            f2 = fc2 if w2 > 0.0 else (-fc2 if w2 < 0.0 else 0.0)
            # r = u - C qd - F(qd) - g
            r1 = u1 + h * (2.0 * w1 + w2) * w2 - fv1 * w1 - f1 - p4 * sin(q1) - g2
            r2 = u2 - h * w1 * w1 - fv2 * w2 - f2 - g2
            inv_det = T / (m11 * p2 - m12 * m12)
            q1, q2, w1, w2 = (
                q1 + T * w1,
                q2 + T * w2,
                w1 + (p2 * r1 - m12 * r2) * inv_det,
                w2 + (m11 * r2 - m12 * r1) * inv_det,
            )
        self._x = (q1, q2, w1, w2)
        self._k += n

    @property
    def state(self) -> np.ndarray:
        """``[q1, q2, qd1, qd2]`` ([rad], [rad/s]), (4,)."""
        return np.array(self._x)

    @property
    def time(self) -> float:
        """Simulated time [s] (``t0 + k Tp``)."""
        return self._t0 + self._k * self.dt


PLANTS: dict[str, type[MujocoPlant] | type[EulerPlant]] = {"mujoco": MujocoPlant, "euler": EulerPlant}
"""Plant kinds by name."""


def make_plant(
    kind: str,
    params: LumpedParams = NOMINAL,
    payload: tuple[float, float] | None = None,
    Tp: float = TP_DEFAULT,
) -> Plant:
    """A plant by name: ``"mujoco"`` (:class:`MujocoPlant`) or ``"euler"`` (:class:`EulerPlant`)."""
    try:
        cls = PLANTS[kind]
    except (KeyError, TypeError):
        raise ConfigError(f"plant: unknown kind {kind!r}; valid: {', '.join(sorted(PLANTS))}") from None
    return cls(params, payload=payload, Tp=Tp)
