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
  ``models.eddm.analytic.coulomb_friction``. ``C`` has the physically consistent
  ``C21 = +p3 sin(q2) qd1`` (ASSUMPTIONS.md §5).

Diagnostics: status 'ok' (or 'failed', with zero torque and a fallback reason, when the state
or reference is not finite), 0 iterations, ``t_opt_us`` the time of the whole step [us].
The reference path (``kernel = 'python'``) is scalar arithmetic on Python floats: inputs are read
with ``.tolist()`` and the only NumPy call creates ``u``. The compiled path (``'compiled'``, the
EDDM arm) is one call of a :mod:`models.fast.ctc` kernel per sample on a single workspace array,
from a closure that the constructor binds as the instance's ``step``; the constructor also loads
the kernels, so that no timed step pays for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from time import perf_counter
from typing import Any, ClassVar

import numpy as np

from controllers.base import Diagnostics, Reference, StepResult, check_config_keys
from models.errors import ConfigError
from models.fast import resolve_kernel, warm_up
from models.robot import RobotModel, as_robot, coulomb, coulomb_vector
from models.validation import check_flag, check_float, joint_values, per_joint

_sin = math.sin
_cos = math.cos
_ACTIVE = ((), ("u_max[0]",), ("u_max[1]",), ("u_max[0]", "u_max[1]"))
"""``Diagnostics.active`` indexed by ``saturated_0 + 2 saturated_1``."""


def triple_pole_gains(
    alpha: Sequence[float],
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """PID gains ``(kp, kd, ki)`` placing one triple pole at ``-alpha_j`` per joint (§3.3).

    ``alpha``: pole magnitude per joint [1/s], (n,). Returns ``kp = 3 alpha^2`` [1/s^2],
    ``kd = 3 alpha`` [1/s], ``ki = alpha^3`` [1/s^3], each per joint, so that
    ``s^3 + kd s^2 + kp s + ki = (s + alpha)^3``.
    """
    a = [float(v) for v in alpha]
    return tuple(3.0 * v * v for v in a), tuple(3.0 * v for v in a), tuple(v**3 for v in a)


MAX_ALPHA = 1e5  # [1/s]
"""Largest pole magnitude accepted: far beyond any sampling rate here (Tc >= 1e-4 s, Nyquist 3e4 rad/s),
and small enough that ki = alpha^3 stays a finite float (1e308 overflowed)."""


@dataclass(frozen=True)
class CtcPidConfig:
    """Settings of CTC-PID (40); defaults are the paper's Table 3 tuning."""

    alpha: tuple[float, ...] = (18.0, 20.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets every joint."""
    coulomb_compensation: bool = True
    """Include the Coulomb part of F(qd) (35), signed by the measured velocity."""
    anti_windup: bool = False
    """Conditional integration: freeze a joint's integral while its torque is driven into saturation."""
    coulomb_deadband: float = 0.0
    """Coulomb compensation acts only where |qd_j| exceeds this [rad/s]; 0 is the paper's sgn(qd)."""
    kernel: str = "auto"
    """Implementation: 'python' (the readable reference path), 'compiled' (one numba kernel per sample for
    the EDDM arm, the same numbers bit for bit) or 'auto' (compiled when numba is installed)."""

    def __post_init__(self) -> None:
        alpha = joint_values(self.alpha, "alpha", unit=" [1/s]")
        if max(alpha) > MAX_ALPHA:
            raise ConfigError(
                f"alpha: each value must be in (0, {MAX_ALPHA:g}] [1/s] (its cube is the integral gain), "
                f"got {self.alpha!r}"
            )
        object.__setattr__(self, "alpha", alpha)
        resolve_kernel(self.kernel)
        check_flag("coulomb_compensation", self.coulomb_compensation)
        check_flag("anti_windup", self.anti_windup)
        deadband = check_float("coulomb_deadband", self.coulomb_deadband, 0.0, 1e3, unit=" [rad/s]")
        object.__setattr__(self, "coulomb_deadband", deadband)

    @property
    def gains(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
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

    alpha: tuple[float, ...] = (16.0, 16.0)
    """Triple closed-loop pole magnitude per joint, alpha_j > 0 [1/s]; a scalar sets every joint."""
    t_f: float = 0.15
    """Time constant T_F of the prefilter 1/(T_F s + 1) on each joint's reference, T_F > 0 [s]."""
    feedforward: bool = True
    """Take the reference velocity and acceleration from the filter state (ASSUMPTIONS.md §7);
    False feeds the filtered position only (zero velocity and acceleration references)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_flag("feedforward", self.feedforward)
        object.__setattr__(self, "t_f", check_float("t_f", self.t_f, 0.0, 1e3, lo_open=True, unit=" [s]"))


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
        self._r: list[float] = []

    @property
    def state(self) -> tuple[float, ...]:
        """Filter state ``r_f`` for the next call of :meth:`step` [rad], (n,)."""
        return tuple(self._r)

    def reset(self, r0: Sequence[float]) -> None:
        """Start the filter at rest at ``r0`` [rad], (n,) (the arm's initial positions)."""
        self._r = [float(v) for v in r0]

    def step(self, r: Sequence[float]) -> tuple[list[float], list[float], list[float]]:
        """Input ``r(k)`` [rad] (n,) -> ``(r_f, rd_f, rdd_f)`` at k, each (n,); advances the state.

        Units: positions [rad], velocities [rad/s], accelerations [rad/s^2].
        """
        f = self._r
        inv_t = 1.0 / self.t_f
        a = self.a
        if len(f) == 2:  # the EDDM's hot path, the same arithmetic in scalars
            f1, f2 = f
            r1, r2 = r
            rd1 = (r1 - f1) * inv_t
            rd2 = (r2 - f2) * inv_t
            self._r = [a * f1 + (1.0 - a) * r1, a * f2 + (1.0 - a) * r2]
            return f, [rd1, rd2], [-rd1 * inv_t, -rd2 * inv_t]
        rd = [(rj - fj) * inv_t for rj, fj in zip(r, f, strict=True)]
        self._r = [a * fj + (1.0 - a) * rj for rj, fj in zip(r, f, strict=True)]
        return f, rd, [-v * inv_t for v in rd]


def _reference_eddm(robot: RobotModel) -> bool:
    """Whether ``robot`` is the EDDM's analytic model with its reference methods (the compiled law's twin)."""
    from models.eddm.analytic import EddmAnalytic, reference_unmodified

    return type(robot) is EddmAnalytic and reference_unmodified()


class _ArrayPrefilter(SetpointPrefilter):
    """SetpointPrefilter whose state lives in an array (2,) that the compiled CTC-PID2dof kernel advances."""

    def __init__(self, t_f: float, Tc: float, buf: np.ndarray) -> None:
        self.buf = buf
        super().__init__(t_f, Tc)

    @property
    def _r(self) -> list[float]:
        return self.buf.tolist()

    @_r.setter
    def _r(self, values: Sequence[float]) -> None:
        if len(values):
            self.buf[:] = values


class _CtcPidLaw:
    """The law (40) with PID state, shared by CTC-PID and CTC-PID2dof, over any RobotModel.

    For the EDDM model (which offers scalar ``ctc_terms``) the law runs in scalar arithmetic;
    for any other arm it runs on NumPy vectors of n joints. Both are the same equations.
    """

    horizon: int = 0

    def __init__(self, config: CtcPidConfig | CtcPid2dofConfig, Tc: float, robot: RobotModel) -> None:
        robot = as_robot(robot)
        if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0.0):
            raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
        if not isinstance(robot, RobotModel):
            raise ConfigError(f"robot: must be a models.robot.RobotModel, got {type(robot).__name__}")
        self.config = config
        self.Tc = float(Tc)
        self.robot = robot
        self.n = n = robot.n
        self.horizon = 0
        alpha = per_joint(config.alpha, n, "alpha")
        kp, kd, ki = triple_pole_gains(alpha)
        self.kp = kp
        """Proportional gains 3 alpha^2 [1/s^2], (n,)."""
        self.kd = kd
        """Derivative gains 3 alpha [1/s], (n,)."""
        self.ki = ki
        """Integral gains alpha^3 [1/s^3], (n,)."""
        fc = config.coulomb_compensation
        self._fc_pos = tuple(float(v) if fc else 0.0 for v in robot.fc_pos)
        self._fc_neg = tuple(float(v) if fc else 0.0 for v in robot.fc_neg)
        self._umax = tuple(float(v) for v in robot.u_max)
        self._anti_windup = config.anti_windup
        self._deadband = config.coulomb_deadband
        self._scalar = n == 2 and hasattr(robot, "ctc_terms")
        if self._scalar:  # constants of the two-joint hot path, unpacked once per step
            self._terms = robot.ctc_terms
            self._c2 = (*kp, *kd, *ki, *self._umax, self.Tc, self._deadband,
                        self._fc_pos[0], self._fc_neg[0], self._fc_pos[1], self._fc_neg[1])
        self._I = [0.0] * n
        self._kp_a, self._kd_a, self._ki_a = np.array(kp), np.array(kd), np.array(ki)
        self._umax_a = np.array(self._umax)
        self.kernel = resolve_kernel(config.kernel)
        """'python' (the readable reference path) or 'compiled' (models.fast.ctc; EDDM only, else
        'python')."""
        self._fast = None
        self._compiled = None
        """The compiled law's ``step(x, ref)`` (:meth:`_bind_compiled`), or None on the reference path."""
        if self.kernel == "compiled" and self._scalar and _reference_eddm(robot):
            from models.fast import ctc as fast_ctc
            from models.fast.eddm import params_array

            warm_up(("ctc",))  # compile or load the kernels now (once per process), not in the first step
            pf = getattr(config, "t_f", None)
            a = math.exp(-self.Tc / pf) if pf else 0.0
            self._W = fast_ctc.workspace(
                params_array(robot.params), kp, kd, ki, self._umax, self.Tc, self._deadband, self._fc_pos,
                self._fc_neg, self._anti_windup, a, pf or 1.0, getattr(config, "feedforward", True),
            )  # fmt: skip
            """The kernel's workspace: the constants, then the integral, the torque, the prefilter's state."""
            self._fast = fast_ctc
            self._compiled = self._bind_compiled(fast_ctc, pf is not None)
            self.step = self._compiled  # the instance's step is the closure (the class's step delegates)
        else:
            self.kernel = "python"

    @property
    def integral(self) -> tuple[float, ...]:
        """Integral of the error ``I(k)`` used at the last step [rad s], (n,)."""
        return tuple(self._W[self._fast.INTEGRAL].tolist()) if self._fast is not None else tuple(self._I)

    def _reset_pid(self) -> None:
        self._I = [0.0] * self.n
        if self._fast is not None:
            self._W[self._fast.INTEGRAL] = 0.0

    def _bind_compiled(self, fast_ctc: Any, two_dof: bool) -> Callable[[np.ndarray, Reference], StepResult]:
        """The compiled law's ``step(x, ref)``: one kernel call on the workspace, every constant bound once.

        A closure rather than a method, so that a sample costs no attribute look-ups; the torque is
        a fresh copy of the workspace's (the caller may keep it), the records are built by
        :func:`_ok_result`. ``t_opt_us`` is the whole step up to the records, as on the reference path.
        """
        W, u = self._W, self._W[fast_ctc.TORQUE]
        failed, clock, active, ok = self._failed, perf_counter, _ACTIVE, _ok_result
        nd, arr = _ND, _arr
        if two_dof:
            kernel2 = fast_ctc.ctc2dof_step

            def step2dof(x: np.ndarray, ref: Reference) -> StepResult:
                t0 = clock()
                q = ref.q
                if type(x) is not nd or type(q) is not nd:
                    x, q = arr(x), arr(q)
                sat = kernel2(W, x, q)
                if sat < 0:
                    return failed(t0)
                return ok(u.copy(), active[sat], (clock() - t0) * 1e6)

            return step2dof
        kernel = fast_ctc.ctc_step

        def step(x: np.ndarray, ref: Reference) -> StepResult:
            t0 = clock()
            q, qd, qdd = ref.q, ref.qd, ref.qdd
            if type(x) is not nd or type(q) is not nd or type(qd) is not nd or type(qdd) is not nd:
                x, q, qd, qdd = arr(x), arr(q), arr(qd), arr(qdd)
            sat = kernel(W, x, q, qd, qdd)
            if sat < 0:
                return failed(t0)
            return ok(u.copy(), active[sat], (clock() - t0) * 1e6)

        return step

    def _failed(self, t0: float) -> StepResult:
        return StepResult(
            u=np.zeros(self.n),
            diagnostics=Diagnostics(
                status="failed",
                t_opt_us=(perf_counter() - t0) * 1e6,
                fallback="non-finite torque (state or reference not finite): zero torque, PID state kept",
                degraded=True,
            ),
        )

    def _law(self, t0: float, x: list[float], r: list[float], rd: list[float], rdd: list[float]) -> StepResult:
        """Eq. (40) for the measured state and the reference at k; ``t0`` is the step's start time [s]."""
        if self._scalar:
            return self._law2(t0, x, r, rd, rdd)
        n = self.n
        robot = self.robot
        xa = np.asarray(x, dtype=float)
        q, qd = xa[:n], xa[n:]
        M = robot.mass_matrix(q)
        # nvec = C(q, qd) qd + F(qd) + g(q), Coulomb signed by the measured velocity.
        nvec = robot.bias(q, qd) + robot.fv * qd
        nvec = nvec + coulomb_vector(qd, np.array(self._fc_pos), np.array(self._fc_neg), self._deadband)
        e = np.asarray(r, dtype=float) - q
        I_old = np.array(self._I)
        I_new = I_old + self.Tc * e
        pd = np.asarray(rdd, dtype=float) + self._kp_a * e + self._kd_a * (np.asarray(rd, dtype=float) - qd)
        v = pd + self._ki_a * I_new
        u = M @ v + nvec
        umax = self._umax_a
        if self._anti_windup:
            hold = ((u > umax) & (e > 0.0)) | ((u < -umax) & (e < 0.0))
            if hold.any():
                I_new = np.where(hold, I_old, I_new)
                v = pd + self._ki_a * I_new
                u = M @ v + nvec
        if not np.all(np.isfinite(u)):
            return self._failed(t0)
        self._I = I_new.tolist()
        sat = np.abs(u) > umax
        u = np.clip(u, -umax, umax)
        active = tuple(f"u_max[{j}]" for j in range(n) if sat[j])
        return StepResult(u=u, diagnostics=Diagnostics(active=active, t_opt_us=(perf_counter() - t0) * 1e6))

    def _law2(self, t0: float, x: list[float], r: list[float], rd: list[float], rdd: list[float]) -> StepResult:
        """The two-joint law in scalar arithmetic (the EDDM's hot path)."""
        q1, q2, w1, w2 = x
        r1, r2 = r
        rd1, rd2 = rd
        rdd1, rdd2 = rdd
        kp1, kp2, kd1, kd2, ki1, ki2, um1, um2, T, db, fcp1, fcn1, fcp2, fcn2 = self._c2
        m11, m12, m22, n1, n2 = self._terms(q1, q2, w1, w2)
        n1 += coulomb(w1, fcp1, fcn1, db)
        n2 += coulomb(w2, fcp2, fcn2, db)
        e1 = r1 - q1
        e2 = r2 - q2
        i1_old, i2_old = self._I
        i1 = i1_old + T * e1
        i2 = i2_old + T * e2
        pd1 = rdd1 + kp1 * e1 + kd1 * (rd1 - w1)
        pd2 = rdd2 + kp2 * e2 + kd2 * (rd2 - w2)
        v1 = pd1 + ki1 * i1
        v2 = pd2 + ki2 * i2
        u1 = m11 * v1 + m12 * v2 + n1
        u2 = m12 * v1 + m22 * v2 + n2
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
                u2 = m12 * v1 + m22 * v2 + n2
        if not (math.isfinite(u1) and math.isfinite(u2)):
            return self._failed(t0)
        self._I = [i1, i2]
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
        return StepResult(
            u=np.array((u1, u2)),
            diagnostics=Diagnostics(active=_ACTIVE[sat], t_opt_us=(perf_counter() - t0) * 1e6),
        )


def _state(x: Any) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


_ND = np.ndarray
_new = object.__new__


def _ok_result(u: np.ndarray, active: tuple[str, ...], t_opt_us: float) -> StepResult:
    """``StepResult(u, Diagnostics(active=active, t_opt_us=t_opt_us))``, built fast (the compiled law's).

    The frozen dataclasses' ``__init__`` set every field through ``object.__setattr__`` (about
    1.8 us for the two records). Here the instances' ``__dict__`` get only the fields that differ
    from Diagnostics' defaults, ``active`` and ``t_opt_us`` (and StepResult's two): a dataclass
    keeps each plain default as a class attribute, so every other field reads its default (status
    'ok', 0 iterations, no fallback, NaN cost, not degraded), as the reference path's records do.
    About 0.4 us; nothing is validated (``tests/test_fast_ctc.py`` checks the records read as the
    dataclasses' own, field by field).
    """
    d = _new(Diagnostics)
    fields = d.__dict__
    fields["active"] = active
    fields["t_opt_us"] = t_opt_us
    res = _new(StepResult)
    fields = res.__dict__
    fields["u"] = u
    fields["diagnostics"] = d
    return res


def _arr(a: Any) -> np.ndarray:
    """``a`` as an array for a kernel (numba specialises on other dtypes or layouts itself)."""
    return a if type(a) is np.ndarray else np.asarray(a, dtype=float)


class CtcPid(_CtcPidLaw):
    """CTC-PID (40) with triple-pole PID tuning (§3.3, Table 3).

    Uses only row 0 of the reference window: ``q_ref(k)`` [rad], ``qd_ref(k)`` [rad/s],
    ``qdd_ref(k)`` [rad/s^2] (``horizon = 0``).

    Parameters
    ----------
    config : tuning and options.
    Tc : sampling period > 0 [s]; the integral's rectangle width.
    robot : the controller's model (normally the nominal one, also under a parametric change).
    """

    name: ClassVar[str] = "ctc-pid"

    def __init__(
        self, config: CtcPidConfig | None = None, Tc: float = 0.005, robot: RobotModel | None = None
    ) -> None:
        config = CtcPidConfig() if config is None else config
        if type(config) is not CtcPidConfig:
            raise ConfigError(f"config: must be a CtcPidConfig, got {type(config).__name__}")
        super().__init__(config, Tc, robot)

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Zero the integral; ``x0`` (2n,) and ``u_prev`` (n,) are not needed by this law."""
        self._reset_pid()

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured ``x(k) = [q; qd]`` (2n,) and the reference at k -> clipped torque [N m] (n,)."""
        if self._compiled is not None:  # normally not reached: the instance's step is this closure
            return self._compiled(x, ref)
        t0 = perf_counter()
        if self._scalar:
            return self._law2(t0, _state(x), ref.q[0].tolist(), ref.qd[0].tolist(), ref.qdd[0].tolist())
        return self._law(t0, _state(x), ref.q[0].tolist(), ref.qd[0].tolist(), ref.qdd[0].tolist())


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
    robot : the controller's model (normally the nominal one, also under a parametric change).
    """

    name: ClassVar[str] = "ctc-pid2dof"

    def __init__(
        self, config: CtcPid2dofConfig | None = None, Tc: float = 0.005, robot: RobotModel | None = None
    ) -> None:
        config = CtcPid2dofConfig() if config is None else config
        if not isinstance(config, CtcPid2dofConfig):
            raise ConfigError(f"config: must be a CtcPid2dofConfig, got {type(config).__name__}")
        super().__init__(config, Tc, robot)
        if self._fast is None:
            self.prefilter = SetpointPrefilter(config.t_f, self.Tc)
        else:
            self.prefilter = _ArrayPrefilter(config.t_f, self.Tc, self._W[self._fast.FILTER])
        self._feedforward = config.feedforward
        """The reference prefilter; its state is the filtered reference r_f [rad]."""

    def reset(self, x0: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Zero the integral and start the prefilter at rest at ``x0[:n]`` [rad]; ``u_prev`` is unused."""
        self._reset_pid()
        self.prefilter.reset(list(x0[: self.n]))

    def step(self, x: np.ndarray, ref: Reference) -> StepResult:
        """Measured ``x(k)`` (2n,) and ``q_ref(k)`` (row 0) -> clipped torque [N m]; advances the filter."""
        if self._compiled is not None:  # normally not reached: the instance's step is this closure
            return self._compiled(x, ref)
        t0 = perf_counter()
        f, fd, fdd = self.prefilter.step(ref.q[0].tolist())
        if not self._feedforward:
            fd = fdd = [0.0] * self.n
        if self._scalar:
            return self._law2(t0, _state(x), f, fd, fdd)
        return self._law(t0, _state(x), f, fd, fdd)
