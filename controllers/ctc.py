"""CTC-PID (40) with triple-pole tuning, and CTC-PID2dof with a first-order setpoint prefilter (§3.3).

The law (40) is

.. math::

    u = M(q)\\,(\\ddot q^{ref} + u_{PID}) + C(q, \\dot q)\\,\\dot q + F(\\dot q) + g(q),
    \\qquad u_{PID} = K_p e + K_d \\dot e + K_i \\textstyle\\int e,

with ``e = q_ref - q`` and ``ė = qd_ref - qd`` (derivative on the measured velocity,
ASSUMPTIONS.md §7). On an exact model every joint's error obeys
``e''' + kd e'' + kp e' + ki e = 0``; one triple real pole ``-alpha`` per joint gives
``kp = 3 alpha^2``, ``kd = 3 alpha``, ``ki = alpha^3``, i.e. ``(s + alpha)^3``.

Discrete-time conventions (period ``Tc``):

* Integral, backward rectangle rule: ``I(k) = I(k-1) + Tc e(k)`` is updated with the current
  error *before* it is used, so ``u(k)`` contains ``ki I(k)``; ``I(-1) = 0`` after ``reset``.
* Torque is clipped to ``|u_j| <= u_max_j`` after the law; a clipped joint is reported as
  ``'u_max[j]'`` in ``Diagnostics.active``.
* Optional anti-windup by conditional integration (clamping): if joint j's unclipped torque
  exceeds its limit and ``e_j(k)`` has the sign that drives it further into that limit, joint
  j's integral keeps ``I_j(k) = I_j(k-1)``; the torque is then recomputed once and clipped.
* Coulomb compensation uses the sign of the measured velocity with joint 1's asymmetry
  (``+fc1_pos`` for ``qd1 > 0``, ``-fc1_neg`` for ``qd1 < 0``, 0 at rest), as in
  ``models.dynamics.coulomb_friction``. ``C`` has the physically consistent
  ``C21 = +p3 sin(q2) qd1`` (ASSUMPTIONS.md §5).

Diagnostics: status 'ok' (or 'failed', with zero torque and a fallback reason, when the state
or reference is not finite), 0 iterations, ``t_opt_us`` the time of the whole step [us].
The hot path is scalar arithmetic on Python floats: inputs are read with ``.tolist()`` and the
only NumPy call creates ``u``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from time import perf_counter
from typing import Any, ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult, check_config_keys, pair
from models.errors import ConfigError
from models.params import NOMINAL, LumpedParams

_sin = math.sin
_cos = math.cos
_ACTIVE = ((), ("u_max[0]",), ("u_max[1]",), ("u_max[0]", "u_max[1]"))
"""``Diagnostics.active`` indexed by ``saturated_0 + 2 saturated_1``."""


def _check_flag(value: Any, field: str) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{field}: must be True or False, got {value!r}")


def _check_deadband(value: Any) -> None:
    ok = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value >= 0
    )
    if not ok:
        raise ConfigError(f"coulomb_deadband: must be a finite number >= 0 [rad/s], got {value!r}")


def triple_pole_gains(
    alpha: Sequence[float],
) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """PID gains ``(kp, kd, ki)`` placing one triple pole at ``-alpha_j`` per joint (§3.3).

    ``alpha``: pole magnitude per joint [1/s], (2,). Returns ``kp = 3 alpha^2`` [1/s^2],
    ``kd = 3 alpha`` [1/s], ``ki = alpha^3`` [1/s^3], each a per-joint pair, so that
    ``s^3 + kd s^2 + kp s + ki = (s + alpha)^3``.
    """
    a1, a2 = (float(a) for a in alpha)
    return (3.0 * a1 * a1, 3.0 * a2 * a2), (3.0 * a1, 3.0 * a2), (a1**3, a2**3)


@dataclass(frozen=True)
class CtcPidConfig:
    """Settings of CTC-PID (40); defaults are the paper's Table 3 tuning."""

    alpha: tuple[float, float] = (18.0, 20.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets both."""
    coulomb_compensation: bool = True
    """Include the Coulomb part of F(qd) (35), signed by the measured velocity."""
    anti_windup: bool = False
    """Conditional integration: freeze a joint's integral while its torque is driven into saturation."""
    coulomb_deadband: float = 0.0
    """Coulomb compensation acts only where |qd_j| exceeds this [rad/s]; 0 is the paper's sgn(qd)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", pair(self.alpha, "alpha"))
        _check_flag(self.coulomb_compensation, "coulomb_compensation")
        _check_flag(self.anti_windup, "anti_windup")
        _check_deadband(self.coulomb_deadband)
        object.__setattr__(self, "coulomb_deadband", float(self.coulomb_deadband))

    @property
    def gains(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """``(kp, kd, ki)`` per joint from :func:`triple_pole_gains` [1/s^2], [1/s], [1/s^3]."""
        return triple_pole_gains(self.alpha)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CtcPidConfig:
        """A config from a mapping; unknown keys raise ConfigError listing the valid ones."""
        check_config_keys(cls, dict(d))
        return cls(**d)


@dataclass(frozen=True)
class CtcPid2dofConfig(CtcPidConfig):
    """Settings of CTC-PID2dof: CTC-PID (40) behind a first-order setpoint prefilter (Table 4).

    The CTC-PID fields are inherited; only the tuning default differs (alpha = 16, 16, from the
    settling time t_s = 0.5 s).
    """

    alpha: tuple[float, float] = (16.0, 16.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets both."""
    t_f: float = 0.15
    """Time constant T_F of the prefilter 1/(T_F s + 1) on each joint's reference, T_F > 0 [s]."""
    feedforward: bool = True
    """Take the reference velocity and acceleration from the filter state (ASSUMPTIONS.md §7);
    False feeds the filtered position only (zero velocity and acceleration references)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_flag(self.feedforward, "feedforward")
        t_f = self.t_f
        if isinstance(t_f, bool) or not isinstance(t_f, (int, float)) or not (math.isfinite(t_f) and t_f > 0):
            raise ConfigError(f"t_f: must be a finite number > 0 [s], got {t_f!r}")
        object.__setattr__(self, "t_f", float(t_f))


class SetpointPrefilter:
    """First-order lag ``1/(T_F s + 1)`` per joint, discretised exactly for a held input.

    With the input ``r(k)`` held over ``[k Tc, (k+1) Tc)`` the continuous filter
    ``T_F r_f' = r - r_f`` gives, exactly,

    * ``r_f(k+1) = a r_f(k) + (1 - a) r(k)``, ``a = exp(-Tc / T_F)``;
    * ``rd_f(k) = (r(k) - r_f(k)) / T_F`` and ``rdd_f(k) = -rd_f(k) / T_F``, the derivatives
      at ``t = k Tc^+`` (just after the input took the value ``r(k)``).

    :meth:`step` at sample k takes ``r(k)`` and returns ``r_f(k)`` (which depends on
    ``r(0..k-1)`` only), ``rd_f(k)``, ``rdd_f(k)`` (which see ``r(k)``), then advances the
    state to ``r_f(k+1)``. A reference step at k thus enters the feed-forward velocity and
    acceleration at once and the filtered position one sample later, as in continuous time.

    Parameters
    ----------
    t_f : time constant T_F > 0 [s].
    Tc : sampling period > 0 [s].
    """

    def __init__(self, t_f: float, Tc: float) -> None:
        if not (math.isfinite(t_f) and t_f > 0.0):
            raise ConfigError(f"t_f: must be a finite number > 0 [s], got {t_f!r}")
        if not (math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        self.t_f = float(t_f)
        self.Tc = float(Tc)
        self.a = math.exp(-self.Tc / self.t_f)
        """Pole of the discrete filter, exp(-Tc / T_F) (dimensionless)."""
        self._r1 = 0.0
        self._r2 = 0.0

    @property
    def state(self) -> tuple[float, float]:
        """Filter state ``r_f`` for the next call of :meth:`step` [rad], (2,)."""
        return (self._r1, self._r2)

    def reset(self, r0: Sequence[float]) -> None:
        """Start the filter at rest at ``r0`` [rad], (2,) (the arm's initial positions)."""
        self._r1 = float(r0[0])
        self._r2 = float(r0[1])

    def step(self, r1: float, r2: float) -> tuple[float, float, float, float, float, float]:
        """Input ``r(k)`` [rad] -> ``(rf1, rf2, rdf1, rdf2, rddf1, rddf2)`` at k; advances the state.

        Units: positions [rad], velocities [rad/s], accelerations [rad/s^2].
        """
        f1 = self._r1
        f2 = self._r2
        inv_t = 1.0 / self.t_f
        rd1 = (r1 - f1) * inv_t
        rd2 = (r2 - f2) * inv_t
        a = self.a
        self._r1 = a * f1 + (1.0 - a) * r1
        self._r2 = a * f2 + (1.0 - a) * r2
        return f1, f2, rd1, rd2, -rd1 * inv_t, -rd2 * inv_t


class _CtcPidLaw:
    """The law (40) with PID state, shared by CTC-PID and CTC-PID2dof."""

    horizon: int = 0

    def __init__(self, config: CtcPidConfig | CtcPid2dofConfig, Tc: float, params: LumpedParams) -> None:
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        self.config = config
        self.Tc = float(Tc)
        self.params = params
        self.horizon = 0
        kp, kd, ki = config.gains
        self.kp = kp
        """Proportional gains 3 alpha^2 [1/s^2], (2,)."""
        self.kd = kd
        """Derivative gains 3 alpha [1/s], (2,)."""
        self.ki = ki
        """Integral gains alpha^3 [1/s^3], (2,)."""
        p = params
        fc = config.coulomb_compensation
        # Constants of the hot path, unpacked once.
        self._c = (
            p.p1,
            p.p2,
            p.p3,
            p.p4,
            p.p5,
            p.fv1,
            p.fv2,
            p.fc1_pos if fc else 0.0,
            p.fc1_neg if fc else 0.0,
            p.fc2 if fc else 0.0,
            p.u_max[0],
            p.u_max[1],
            kp[0],
            kp[1],
            kd[0],
            kd[1],
            ki[0],
            ki[1],
            self.Tc,
        )
        self._anti_windup = config.anti_windup
        self._deadband = config.coulomb_deadband
        self._i1 = 0.0
        self._i2 = 0.0

    @property
    def integral(self) -> tuple[float, float]:
        """Integral of the error ``I(k)`` used at the last step [rad s], (2,)."""
        return (self._i1, self._i2)

    def _reset_pid(self) -> None:
        self._i1 = 0.0
        self._i2 = 0.0

    def _law(
        self,
        t0: float,
        q1: float,
        q2: float,
        w1: float,
        w2: float,
        r1: float,
        r2: float,
        rd1: float,
        rd2: float,
        rdd1: float,
        rdd2: float,
    ) -> StepResult:
        """Eq. (40) for the measured state and the reference at k; ``t0`` is the step's start time [s]."""
        p1, p2, p3, p4, p5, fv1, fv2, fc1p, fc1n, fc2, um1, um2, kp1, kp2, kd1, kd2, ki1, ki2, T = self._c
        s2 = _sin(q2)
        c2 = _cos(q2)
        s12 = _sin(q1 + q2)
        h = p3 * s2
        m11 = p1 + 2.0 * p3 * c2
        m12 = p2 + p3 * c2
        # n = C(q, qd) qd + F(qd) + g(q), with C21 = +p3 sin(q2) qd1.
        n1 = -h * (2.0 * w1 + w2) * w2 + fv1 * w1 + p4 * _sin(q1) + p5 * s12
        n2 = h * w1 * w1 + fv2 * w2 + p5 * s12
        db = self._deadband
        if w1 > db:
            n1 += fc1p
        elif w1 < -db:
            n1 -= fc1n
        if w2 > db:
            n2 += fc2
        elif w2 < -db:
            n2 -= fc2
        e1 = r1 - q1
        e2 = r2 - q2
        i1_old = self._i1
        i2_old = self._i2
        i1 = i1_old + T * e1
        i2 = i2_old + T * e2
        pd1 = rdd1 + kp1 * e1 + kd1 * (rd1 - w1)
        pd2 = rdd2 + kp2 * e2 + kd2 * (rd2 - w2)
        v1 = pd1 + ki1 * i1
        v2 = pd2 + ki2 * i2
        u1 = m11 * v1 + m12 * v2 + n1
        u2 = m12 * v1 + p2 * v2 + n2
        if self._anti_windup:
            hold1 = (u1 > um1 and e1 > 0.0) or (u1 < -um1 and e1 < 0.0)
            hold2 = (u2 > um2 and e2 > 0.0) or (u2 < -um2 and e2 < 0.0)
            if hold1 or hold2:
                if hold1:
                    i1 = i1_old
                    v1 = pd1 + ki1 * i1
                if hold2:
                    i2 = i2_old
                    v2 = pd2 + ki2 * i2
                u1 = m11 * v1 + m12 * v2 + n1
                u2 = m12 * v1 + p2 * v2 + n2
        if not (math.isfinite(u1) and math.isfinite(u2)):
            return StepResult(
                u=np.zeros(2),
                diagnostics=Diagnostics(
                    status="failed",
                    t_opt_us=(perf_counter() - t0) * 1e6,
                    fallback="non-finite torque (state or reference not finite): zero torque, PID state kept",
                ),
            )
        self._i1 = i1
        self._i2 = i2
        sat = 0
        if u1 > um1:
            u1 = um1
            sat = 1
        elif u1 < -um1:
            u1 = -um1
            sat = 1
        if u2 > um2:
            u2 = um2
            sat += 2
        elif u2 < -um2:
            u2 = -um2
            sat += 2
        u = np.array((u1, u2))
        return StepResult(
            u=u,
            diagnostics=Diagnostics(active=_ACTIVE[sat], t_opt_us=(perf_counter() - t0) * 1e6),
        )


def _state(x: Any) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


class CtcPid(_CtcPidLaw):
    """CTC-PID (40) with triple-pole PID tuning (§3.3, Table 3).

    Uses only row 0 of the reference window: ``q_ref(k)`` [rad], ``qd_ref(k)`` [rad/s],
    ``qdd_ref(k)`` [rad/s^2] (``horizon = 0``).

    Parameters
    ----------
    config : tuning and options.
    Tc : sampling period > 0 [s]; the integral's rectangle width.
    params : the controller's model (normally NOMINAL, also under the P1 disturbance).
    """

    name: ClassVar[str] = "ctc-pid"

    def __init__(
        self, config: CtcPidConfig = CtcPidConfig(), Tc: float = 0.005, params: LumpedParams = NOMINAL
    ) -> None:
        if type(config) is not CtcPidConfig:
            raise ConfigError(f"config: must be a CtcPidConfig, got {type(config).__name__}")
        super().__init__(config, Tc, params)

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Zero the integral; ``x0`` (4,) and ``u_prev`` (2,) are not needed by this law."""
        self._reset_pid()

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured ``x(k) = [q1, q2, qd1, qd2]`` (4,) and the reference at k -> clipped torque [N m]."""
        t0 = perf_counter()
        q1, q2, w1, w2 = _state(x)
        r1, r2 = ref.q[0].tolist()
        rd1, rd2 = ref.qd[0].tolist()
        rdd1, rdd2 = ref.qdd[0].tolist()
        return self._law(t0, q1, q2, w1, w2, r1, r2, rd1, rd2, rdd1, rdd2)


class CtcPid2dof(_CtcPidLaw):
    """CTC-PID2dof: CTC-PID (40) fed by a first-order prefilter of the position reference (Table 4).

    Each joint's ``q_ref(k)`` passes through :class:`SetpointPrefilter` (``T_F = config.t_f``);
    the law uses the filter's ``r_f(k)``, ``rd_f(k)``, ``rdd_f(k)`` as position, velocity and
    acceleration reference. The window's velocity and acceleration rows are ignored: the
    reference is treated as piecewise constant (held over each period). ``reset`` starts the
    filter at rest at the arm's positions ``x0[:2]``.

    Parameters
    ----------
    config : tuning, options and T_F.
    Tc : sampling period > 0 [s]; the integral's rectangle width and the filter's step.
    params : the controller's model (normally NOMINAL, also under the P1 disturbance).
    """

    name: ClassVar[str] = "ctc-pid2dof"

    def __init__(
        self,
        config: CtcPid2dofConfig = CtcPid2dofConfig(),
        Tc: float = 0.005,
        params: LumpedParams = NOMINAL,
    ) -> None:
        if not isinstance(config, CtcPid2dofConfig):
            raise ConfigError(f"config: must be a CtcPid2dofConfig, got {type(config).__name__}")
        super().__init__(config, Tc, params)
        self.prefilter = SetpointPrefilter(config.t_f, self.Tc)
        self._feedforward = config.feedforward
        """The reference prefilter; its state is the filtered reference r_f [rad]."""

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Zero the integral and start the prefilter at rest at ``x0[:2]`` [rad]; ``u_prev`` is unused."""
        self._reset_pid()
        self.prefilter.reset(x0[:2])

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured ``x(k)`` (4,) and ``q_ref(k)`` (row 0) -> clipped torque [N m]; advances the filter."""
        t0 = perf_counter()
        q1, q2, w1, w2 = _state(x)
        r1, r2 = ref.q[0].tolist()
        f1, f2, fd1, fd2, fdd1, fdd2 = self.prefilter.step(r1, r2)
        if not self._feedforward:
            fd1 = fd2 = fdd1 = fdd2 = 0.0
        return self._law(t0, q1, q2, w1, w2, f1, f2, fd1, fd2, fdd1, fdd2)
