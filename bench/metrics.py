"""Closed-loop performance metrics: ISE (37), overshoot, saturation, effort and compute time."""

from __future__ import annotations

import numpy as np

OVERSHOOT_MIN_MOVE = 0.2
"""Moves smaller than this [rad] are left out of the overshoot kappa reported per run."""


def ise(q: np.ndarray, q_ref: np.ndarray, Tc: float) -> tuple[float, np.ndarray]:
    """ISE (37): ``sum_{k=1}^{Nsym} sum_j e_j(k)^2 Tc`` and its per-joint parts.

    ``q`` and ``q_ref`` are (Nsym + 1, n) at samples k = 0..Nsym; sample 0 is excluded.
    """
    e = q_ref[1:] - q[1:]
    per_joint = (e * e).sum(axis=0) * Tc
    return float(per_joint.sum()), per_joint


def overshoot(
    t: np.ndarray,
    q: np.ndarray,
    levels: tuple[tuple[float, ...], ...],
    t_changes: tuple[float, ...],
    min_step: float = OVERSHOOT_MIN_MOVE,
) -> list[dict]:
    """Overshoot kappa [%] after each reference change, per joint.

    For the change from level a to level b at t0 (until the next change), kappa is the largest
    excursion of q beyond b, in the direction of the move, as a percentage of |b - a|. Joints
    whose move is smaller than ``min_step`` [rad] are skipped: there the percentage measures the
    coupling from the other joint, not an overshoot.
    """
    rows = []
    bounds = list(t_changes) + [np.inf]
    for i, t0 in enumerate(t_changes):
        mask = (t >= t0) & (t < bounds[i + 1])
        for j in range(q.shape[1]):
            a, b = levels[i][j], levels[i + 1][j]
            step = b - a
            if abs(step) < min_step or not mask.any():
                continue
            beyond = (q[mask, j] - b) * np.sign(step)
            kappa = max(0.0, float(beyond.max())) / abs(step) * 100
            rows.append({"change": i + 1, "joint": j + 1, "move_rad": float(step), "kappa_pct": kappa})
    return rows


def saturation_fraction(u: np.ndarray, u_max, tol: float = 1e-9) -> float:  # noqa: ANN001 - (n,) [N m]
    """Fraction of samples in which at least one torque is at its limit."""
    if len(u) == 0:
        return 0.0
    sat = np.abs(u) >= np.asarray(u_max) - tol
    return float(sat.any(axis=1).mean())


def total_variation(u: np.ndarray) -> np.ndarray:
    """Control total variation ``sum_k |u(k) - u(k-1)|`` per joint [N m], (n,), with u(-1) = 0."""
    if len(u) == 0:
        return np.zeros(u.shape[1] if u.ndim == 2 else 0)
    return np.abs(np.diff(np.vstack([np.zeros((1, u.shape[1])), u]), axis=0)).sum(axis=0)


def timing(compute_s: np.ndarray, Tc: float) -> dict:
    """Median, p99 and max compute time per step [us] and the real-time margin Tc / p99."""
    if len(compute_s) == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "rt_margin": float("nan")}
    us = compute_s * 1e6
    p99 = float(np.percentile(us, 99))
    return {
        "median": float(np.median(us)),
        "p99": p99,
        "max": float(us.max()),
        "rt_margin": Tc * 1e6 / p99 if p99 > 0 else float("inf"),
    }
