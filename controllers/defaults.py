"""Default tuning: the paper's for the EDDM arm, and derived from the arm for any other (no hand tuning).

- Prediction horizon: the paper's N for Tc in {10, 5, 2.5} ms (12, 18, 26), else
  ``ceil(HORIZON_S / Tc)``: the same 0.09 s horizon.
- MPC weights on an arm other than the EDDM: ``psi_j = PSI`` [1/rad^2] on every joint, and
  ``lam_j = psi_j * LAMBDA_SCALE * (LAMBDA_TC / Tc)^2 * (T_h^2 / (2 M_jj))^2`` [1/(N m)^2], with
  ``T_h = N Tc`` and ``M_jj`` the diagonal of M(q) at the run's start configuration (else the
  middle of the ranges): at Tc = LAMBDA_TC = 5 ms a torque increment on joint j weighs as much as
  the position error it makes within the horizon (``T_h^2 / (2 M_jj)`` rad per N m), times
  LAMBDA_SCALE. ``(LAMBDA_TC / Tc)^2`` keeps that balance the same in time at any Tc: the output
  term sums the error over N = T_h / Tc samples (a factor 1 / Tc), and the same torque rate makes
  increments proportional to Tc (a factor 1 / Tc once more in the optimum's increment). Without it,
  at Tc = 1 ms (N = 90) MPC-NPLn and MPC-NPLa diverge on the Gen3 (joints 1 and 3 have nearly
  aligned axes; while they turn at 1.5 rad/s, their relative velocity grows sevenfold within the
  90 ms horizon under a held torque); with 1 / Tc alone they still diverge, and on the Gen3 they diverge up to 15 times the
  5 ms weight and track from 25 times (1 / Tc^2) on.
  (For the EDDM the rule gives other weights than the paper's 1e-4 and 1e-3; the paper's stay its
  defaults.)
- CTC-PID and CTC-PID2dof on an arm other than the EDDM: a triple pole per joint, as fast as the
  sampling and the joint's torque limit allow (:func:`ctc_tuning`). Every joint starts at the
  sampling bound ``ALPHA_TC / ((1 + d) Tc)`` (d the loop's delay in samples); while some joint's
  torque demand along the run's reference, on the controllers' own model, plus a Coulomb
  compensation error of ``FRICTION_MARGIN fc_j``, exceeds ``TORQUE_SHARE u_max_j``, the pole
  that adds most to that joint's peak torque is lowered by one of ALPHA_CANDIDATES geometric
  steps, down to the floor (``ALPHA`` = 20 rad/s for CTC-PID, ``ALPHA_2DOF`` = 16 rad/s for
  CTC-PID2dof). Why:

  * *Error.* On an exact model every joint's error obeys ``(s + alpha)^3 e = -s a_j`` for a
    torque mismatch that the model gets wrong (friction compensated with the wrong sign, a payload,
    an external torque), seen as the acceleration ``a_j = (M^-1 dtau)_j``. A step of ``a_j`` gives
    a peak error ``2 e^-2 a_j / alpha^2 = 0.27 a_j / alpha^2``: light joints (large ``M^-1``) and
    joints with friction need a faster pole, and every doubling of alpha quarters the error.
  * *Sampling.* The torque is held over Tc (and acts d samples late). For the exact loop (a double
    integrator per joint) with this PID the discrete poles stay positive and real up to
    ``alpha Tc = 0.42``, and the loop is stable up to ``alpha Tc = 0.67`` with no delay, ``0.27``
    with one sample, ``0.165`` with two, ``0.12`` with three: ``alpha (1 + d) Tc <= ALPHA_TC = 0.2``
    keeps 2.4-3.3 times from instability.
  * *Torque.* The sampled loop sees each change of the reference one sample late, and its PID
    answers with ``kd e_dot + kp e`` on top of the feed-forward ``M qdd_ref``: at alpha Tc = 0.2 the
    torque at the start of a cubic move is up to 1.7 times the feed-forward's. The demand is that
    of the *ideal* sampled loop (the controllers' model as the plant, with the law's own integral
    and hold; CTC-PID2dof on its prefiltered reference), which equals the MuJoCo runs' peak torques
    of the six frictionless shipped arms within 1 % of each limit; ``TORQUE_SHARE`` leaves a
    quarter of every limit to what the model does not know (the ``Zu`` disturbance is 25 % of a
    limit), and ``FRICTION_MARGIN fc_j`` covers the Coulomb compensation, signed by the measured
    velocity, being wrong by up to 2 fc_j around a breakaway or a reversal.
  * *Floor.* A joint whose demand cannot be brought within the share keeps the floor, the former
    default (steps: the PID sees a whole move as error at once), and saturates briefly as it did.

  On the seven shipped arms this gives the sampling bound (40 rad/s at Tc = 5 ms, 200 at 1 ms) on
  every joint except CTC-PID's on the xArm7's joints 1 and 3 (27.8 and 20 rad/s at 5 ms, 142 and
  95 at 1 ms), whose reference torque is already near the share; see docs/ASSUMPTIONS.md §12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models.robot import RobotModel

PAPER_N = {0.01: 12, 0.005: 18, 0.0025: 26}
"""The paper's prediction horizon for each sampling period (Table 5)."""
HORIZON_S = 0.09  # [s]
"""The prediction horizon in seconds behind PAPER_N (N Tc ~= 0.09 s), used for other Tc [s]."""
PSI = 10.0  # [1/rad^2]
"""Output weight of every joint of an arm other than the EDDM (the paper's value)."""
LAMBDA_SCALE = 0.1
"""Move weight relative to the position error a torque increment makes within the horizon."""
LAMBDA_TC = 0.005  # [s]
"""Sampling period at which the move weight is LAMBDA_SCALE times that error; lam scales with (LAMBDA_TC / Tc)^2 [s]."""
V_SMOOTHING = 0.5
"""First-order smoothing of v(k) on an arm other than the EDDM (the paper's v(k), smoothing 0, stays the
EDDM default). Without it the Menagerie Gen3, whose model has no armature, oscillates into
divergence: joints 1 and 3 have nearly aligned axes and form a mode of 6e-4 kg m^2."""
ALPHA = 20.0  # [1/s]
"""CTC-PID's lowest triple-pole magnitude on an arm other than the EDDM [1/s] (see :func:`ctc_tuning`)."""
ALPHA_2DOF = 16.0  # [1/s]
"""CTC-PID2dof's lowest triple-pole magnitude on an arm other than the EDDM [1/s] (the paper's)."""
ALPHA_TC = 0.2
"""Sampling bound of the CTC poles: ``alpha_j (1 + delay) Tc <= ALPHA_TC`` (dimensionless)."""
TORQUE_SHARE = 0.75
"""Share of each joint's torque limit that the CTC law's demand along the reference may use."""
FRICTION_MARGIN = 2.0
"""Coulomb compensation error allowed for in the torque demand, in units of the joint's fc."""
ALPHA_CANDIDATES = 41
"""Candidate poles per joint, geometric from the floor to the sampling bound."""
PEAK_ERROR_GAIN = 2.0 * math.exp(-2.0)
"""Peak of e(t) for a unit step of acceleration mismatch through (s + alpha)^3, times alpha^2 (0.271)."""


def default_horizon(Tc: float) -> int:
    """The paper's N for Tc in {0.01, 0.005, 0.0025} s, else ceil(0.09 s / Tc)."""
    for tc, n in PAPER_N.items():
        if abs(Tc - tc) < 1e-12:
            return n
    return max(1, math.ceil(HORIZON_S / Tc - 1e-9))


def reference_configuration(robot: RobotModel) -> np.ndarray:
    """The middle of each joint's range (0 where unlimited) [rad], (n,)."""
    lo, hi = np.asarray(robot.q_min, dtype=float), np.asarray(robot.q_max, dtype=float)
    finite = np.isfinite(lo) & np.isfinite(hi)
    return np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)


def mpc_weights(
    robot: RobotModel, Tc: float, N: int, q0: np.ndarray | None = None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(psi, lam) per joint for an arm other than the EDDM (see the module docstring); M at q0 if given."""
    q = reference_configuration(robot) if q0 is None else np.asarray(q0, dtype=float)
    M = robot.mass_matrix(q)
    th = N * Tc
    gain = th * th / (2.0 * np.diag(M))  # [rad / (N m)]
    psi = tuple(PSI for _ in range(robot.n))
    scale = PSI * LAMBDA_SCALE * (LAMBDA_TC / Tc) ** 2
    lam = tuple(float(scale * g * g) for g in gain)
    return psi, lam


@dataclass(frozen=True)
class CtcTuning:
    """Per-joint CTC poles of :func:`ctc_tuning`, with what set each of them."""

    alpha: tuple[float, ...]
    """Triple-pole magnitude per joint [1/s], (n,)."""
    demand: tuple[float, ...]
    """Peak torque demand of the ideal sampled loop along the reference, plus FRICTION_MARGIN fc [N m], (n,)."""
    u_max: tuple[float, ...]
    """Torque limits [N m], (n,)."""
    bound: tuple[str, ...]
    """Per joint: 'sampling' (alpha at the sampling bound, or below the floor where that bound is lower),
    'torque' (lowered to keep a demand within TORQUE_SHARE) or 'floor' (lowered to the floor)."""
    friction_error: tuple[float, ...]
    """Predicted peak error from a step of Coulomb mismatch fc on every joint [rad], (n,):
    ``PEAK_ERROR_GAIN sum_i |M^-1(q0)_ji| fc_i / alpha_j^2``."""


def ideal_ctc_accelerations(
    q_r: np.ndarray, qd_r: np.ndarray, qdd_r: np.ndarray, Tc: float, alphas: np.ndarray, delay: int = 0
) -> np.ndarray:
    """The CTC-PID law's commanded accelerations ``v(k)`` on an exact model, per joint and candidate pole.

    With an exact model, u = M (qdd_ref + u_PID) + n makes every joint a double integrator driven by
    ``v(k)``, held over Tc and acting ``delay`` samples late. The law is :mod:`controllers.ctc`'s:
    ``I(k) = I(k-1) + Tc e(k)``, ``v = qdd_ref + kp e + kd (qd_ref - qd) + ki I`` with the
    triple-pole gains. ``q_r, qd_r, qdd_r``: the reference at the samples, (K, n) [rad, rad/s,
    rad/s^2]; ``alphas``: candidate poles (C,) [1/s]. Returns ``v``, (K, n, C) [rad/s^2].
    """
    K, n = q_r.shape
    a = np.asarray(alphas, dtype=float)[None, :]
    kp, kd, ki = 3.0 * a * a, 3.0 * a, a**3
    q = np.repeat(q_r[0][:, None], a.shape[1], axis=1)
    qd = np.zeros_like(q)
    integral = np.zeros_like(q)
    pending = [np.zeros_like(q) for _ in range(delay)]
    out = np.empty((K, n, a.shape[1]))
    h2 = 0.5 * Tc * Tc
    for k in range(K):
        e = q_r[k][:, None] - q
        integral = integral + Tc * e
        v = qdd_r[k][:, None] + kp * e + kd * (qd_r[k][:, None] - qd) + ki * integral
        out[k] = v
        if delay:
            pending.append(v)
            v = pending.pop(0)
        q = q + Tc * qd + h2 * v
        qd = qd + Tc * v
    return out


_TUNING_CACHE: dict[tuple, CtcTuning] = {}


def ctc_tuning(
    robot: RobotModel,
    Tc: float,
    reference: tuple[np.ndarray, np.ndarray, np.ndarray],
    floor: float,
    delay: int = 0,
    coulomb_compensation: bool = True,
    prefilter_t_f: float | None = None,
    feedforward: bool = True,
    cache_key: str | None = None,
) -> CtcTuning:
    """Per-joint CTC poles for an arm other than the EDDM (the rule of the module docstring).

    Parameters
    ----------
    robot : the controllers' model (M, bias, friction, torque limits).
    Tc : sampling period [s].
    reference : the run's reference at the samples k = 0..K-1, ``(q, qd, qdd)`` each (K, n).
    floor : the lowest pole [1/s] (ALPHA or ALPHA_2DOF).
    delay : the loop's computational delay [samples] (the law does not model it).
    coulomb_compensation : whether the law compensates the model's Coulomb friction.
    prefilter_t_f : CTC-PID2dof: the prefilter's T_F [s]; the loop then follows the prefiltered reference.
    feedforward : CTC-PID2dof: whether the prefilter's velocity and acceleration are fed forward.
    cache_key : a name of ``robot`` (the runs' robot key): equal calls are then computed once per process.
    """
    q_r, qd_r, qdd_r = (np.asarray(a, dtype=float) for a in reference)
    n = robot.n
    key = None
    if cache_key is not None:
        digest = np.concatenate([q_r.ravel(), qd_r.ravel(), qdd_r.ravel()]).tobytes()
        key = (cache_key, float(Tc), float(floor), int(delay), bool(coulomb_compensation), prefilter_t_f,
               bool(feedforward), hash(digest), robot.mass_matrix(q_r[0]).tobytes())  # fmt: skip
        if key in _TUNING_CACHE:
            return _TUNING_CACHE[key]
    if prefilter_t_f is not None:
        from controllers.ctc.kernels import prefiltered

        q_r, qd_r, qdd_r = prefiltered(prefilter_t_f, Tc, q_r, feedforward)
    u_max = np.asarray(robot.u_max, dtype=float)
    fc = np.maximum(np.asarray(robot.fc_pos, dtype=float), np.asarray(robot.fc_neg, dtype=float))
    top = ALPHA_TC / ((1 + delay) * Tc)
    if top <= floor:
        alphas = np.array([top])
    else:
        alphas = floor * (top / floor) ** np.linspace(0.0, 1.0, ALPHA_CANDIDATES)
    V = ideal_ctc_accelerations(q_r, qd_r, qdd_r, Tc, alphas, delay)
    # M and the rest of the law along the reference (the ideal loop stays within a fraction of a
    # mrad of it), evaluated once per distinct sample.
    M = np.empty((len(q_r), n, n))
    h = np.empty((len(q_r), n))
    coul = fc if coulomb_compensation else np.zeros(n)
    last = None
    for k in range(len(q_r)):
        state = (q_r[k].tobytes(), qd_r[k].tobytes())
        if state != last:
            Mk = robot.mass_matrix(q_r[k])
            hk = robot.bias(q_r[k], qd_r[k]) + robot.fv * qd_r[k] + coul * np.sign(qd_r[k])
            last = state
        M[k], h[k] = Mk, hk
    limit = TORQUE_SHARE * u_max
    margin = FRICTION_MARGIN * fc
    idx = np.full(n, len(alphas) - 1)
    cols = np.arange(n)

    def torques(index: np.ndarray) -> np.ndarray:
        return h + np.einsum("kji,ki->kj", M, V[:, cols, index])

    # Start every joint at the sampling bound; while a joint's demand exceeds its share, lower by one
    # candidate the pole of the joint that adds most to that joint's peak torque (often itself).
    stuck = np.zeros(n, dtype=bool)
    tau = torques(idx)
    d = np.abs(tau).max(axis=0) + margin
    while True:
        over = (d > limit) & ~stuck
        if not over.any():
            break
        j = int(np.argmax(np.where(over, d / limit, -np.inf)))
        k = int(np.argmax(np.abs(tau[:, j])))
        push = M[k, j, :] * V[k, cols, idx] * np.sign(tau[k, j])
        push = np.where(idx > 0, push, -np.inf)
        i = int(np.argmax(push))
        if not push[i] > 0.0:
            stuck[j] = True  # no pole left to lower that adds to this joint's torque
            continue
        idx[i] -= 1
        tau = torques(idx)
        d = np.abs(tau).max(axis=0) + margin
    alpha = alphas[idx]
    top = len(alphas) - 1
    bound = tuple("sampling" if i == top else ("floor" if i == 0 else "torque") for i in idx.tolist())
    Minv = np.linalg.inv(robot.mass_matrix(q_r[0]))
    err = PEAK_ERROR_GAIN * (np.abs(Minv) @ fc) / alpha**2
    out = CtcTuning(
        alpha=tuple(float(v) for v in alpha),
        demand=tuple(float(v) for v in d),
        u_max=tuple(float(v) for v in u_max),
        bound=bound,
        friction_error=tuple(float(v) for v in err),
    )
    if key is not None:
        _TUNING_CACHE[key] = out
    return out
