"""Per-step cost of every controller on a realistic closed loop (paper settings n=2, N=18, Nu=2, Tc=5 ms).

The plant is the analytic model with Coulomb friction (the paper's Cf) integrated by Euler at
Tp = 0.1 ms, plus the Zu torque (+4 N m on joint 2) from half time; the reference is a train of
0.5 s cubic moves alternating between (0, 0) and (1.13, 1.10) rad, one per second, starting at
0.15 s. ``seed`` drives a small measurement noise (1e-5 rad, 1e-4 rad/s) so that consecutive
problems differ as they would on hardware. Each step is timed with ``perf_counter_ns``; the
controller's own phase split (free trajectory, linearisation, optimisation) comes from its
diagnostics. Compare figures by medians: the machine is shared and noisy.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from controllers.base import Reference
from controllers.ctc import CtcPid, CtcPid2dof, CtcPid2dofConfig, CtcPidConfig
from controllers.mpc import MpcConfig, MpcNO, MpcNPLa, MpcNPLn
from controllers.qp import installed_solvers
from models.dynamics import EddmModel
from models.params import NOMINAL

TC = 0.005  # [s]
TP = 1e-4  # [s]
LEVELS = ((0.0, 0.0), (1.13, 1.10))  # [rad]
ZU = 4.0  # [N m] on joint 2
WARMUP = 100  # samples run (and discarded) before timing

CASES: tuple[tuple[str, type, dict[str, Any], float], ...] = (
    ("ctc-pid", CtcPid, {}, 15.0),
    ("ctc-pid2dof", CtcPid2dof, {}, 15.0),
    ("mpc-npla", MpcNPLa, {}, 100.0),
    ("mpc-npla k1 nrlin=10", MpcNPLa, {"nrlin": 10}, 30.0),
    ("mpc-npln proxsuite", MpcNPLn, {}, 200.0),
    ("mpc-npln daqp", MpcNPLn, {"solver": "daqp"}, math.nan),
    ("mpc-npln quadprog", MpcNPLn, {"solver": "quadprog"}, math.nan),
    ("mpc-npln delay=1", MpcNPLn, {"delay": 1}, math.nan),
    ("mpc-no", MpcNO, {}, 2000.0),
)
"""(label, class, config options, target median [us] or nan)."""
CONFIGS = {CtcPid: CtcPidConfig, CtcPid2dof: CtcPid2dofConfig}
"""Config class of each non-MPC controller (MPC ones take MpcConfig)."""


def cubic_train(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration references at times t [s]: (len(t), 2) each."""
    a, b = np.array(LEVELS[0]), np.array(LEVELS[1])
    period, move, t0 = 1.0, 0.5, 0.15
    n = np.floor((t - t0) / period)
    tau = t - t0 - n * period
    s = np.clip(tau / move, 0.0, 1.0)[:, None]
    forward = (n % 2 == 0)[:, None]
    start = np.where(forward, a, b)
    delta = np.where(forward, b - a, a - b)
    moving = ((tau >= 0.0) & (tau < move) & (t >= t0))[:, None]
    before = (t < t0)[:, None]
    q = np.where(before, a, start + delta * (3 * s**2 - 2 * s**3))
    qd = np.where(moving, delta * (6 * s - 6 * s**2) / move, 0.0)
    qdd = np.where(moving, delta * (6 - 12 * s) / move**2, 0.0)
    return q, qd, qdd


def _plant_step(plant: EddmModel, x: tuple[float, ...], u: np.ndarray, tau2: float, n: int) -> tuple:
    p = plant.params
    q1, q2, w1, w2 = x
    u1, u2 = float(u[0]), float(u[1]) + tau2
    for _ in range(n):
        f1 = p.fc1_pos if w1 > 0.0 else (-p.fc1_neg if w1 < 0.0 else 0.0)  # Coulomb (35)
        f2 = math.copysign(p.fc2, w2) if w2 != 0.0 else 0.0
        q1, q2, w1, w2 = plant.step(q1, q2, w1, w2, u1 - f1, u2 - f2)
    return (q1, q2, w1, w2)


def _run_case(
    label: str, cls: type, options: dict[str, Any], target: float, samples: int, seed: int, repeats: int
) -> dict:
    cfg = CONFIGS.get(cls, MpcConfig)(**options)
    ctrl = cls(cfg, TC, NOMINAL)
    plant = EddmModel(NOMINAL, TP)
    n_sub = round(TC / TP)
    H = ctrl.horizon
    t = np.arange(samples + H + 1) * TC
    q_r, qd_r, qdd_r = cubic_train(t)
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((samples, 4)) * np.array([1e-5, 1e-5, 1e-4, 1e-4])
    delay = getattr(cfg, "delay", 0)  # the loop delays the torque as the controller expects
    best: dict | None = None
    for rep in range(repeats + 1):  # rep 0 is the warm-up
        n = min(WARMUP, samples) if rep == 0 else samples
        total = np.empty(n)
        phases = np.empty((n, 3))
        iters = np.empty(n)
        notes = 0
        ise = 0.0
        x = (0.0, 0.0, 0.0, 0.0)
        pending = [np.zeros(2)] * delay
        ctrl.reset(np.zeros(4), np.zeros(2))
        for k in range(n):
            ref = Reference(q_r[k : k + H + 1], qd_r[k : k + H + 1], qdd_r[k : k + H + 1])
            xm = np.array(x) + noise[k]
            t0 = time.perf_counter_ns()
            res = ctrl.step(xm, ref)
            t1 = time.perf_counter_ns()
            tau2 = ZU if k * TC >= 0.5 * samples * TC else 0.0
            pending.append(res.u)
            x = _plant_step(plant, x, pending.pop(0), tau2, n_sub)
            dg = res.diagnostics
            total[k] = (t1 - t0) * 1e-3
            phases[k] = (dg.t_free_us, dg.t_lin_us, dg.t_opt_us)
            iters[k] = dg.iterations
            notes += dg.fallback is not None
            e = np.array(x[:2]) - q_r[k + 1]
            ise += float(e @ e) * TC
        if rep > 0 and (best is None or np.median(total) < best["median_us"]):
            best = _row(label, cls, options, target, samples, total, phases, iters, notes, ise)
    assert best is not None
    return best


def _row(
    label: str,
    cls: type,
    options: dict[str, Any],
    target: float,
    samples: int,
    total: np.ndarray,
    phases: np.ndarray,
    iters: np.ndarray,
    notes: int,
    ise: float,
) -> dict:
    med = float(np.median(total))
    return {
        "controller": label,
        "algo": cls.name,
        "options": options,
        "samples": samples,
        "median_us": med,
        "p99_us": float(np.percentile(total, 99)),
        "max_us": float(np.max(total)),
        "free_us": float(np.median(phases[:, 0])),
        "lin_us": float(np.median(phases[:, 1])),
        "opt_us": float(np.median(phases[:, 2])),
        "other_us": med - float(np.median(phases.sum(axis=1))),
        "iter_median": float(np.median(iters)),
        "iter_max": int(np.max(iters)),
        "fallbacks": notes,
        "ise": ise,
        "target_us": target,
        "meets_target": bool(med <= target) if math.isfinite(target) else None,
    }


def run(samples: int = 2000, seed: int = 0, repeats: int = 1) -> list[dict]:
    """Time every MPC case over ``samples`` closed-loop steps; one row (dict) per case.

    Each case runs a 100-sample warm-up, then ``repeats`` timed runs; the row is the timed run with
    the lowest median (on a shared machine, noise only ever adds time).

    Row keys: controller, algo, options, samples, median_us, p99_us, max_us (per step [us]),
    free_us / lin_us / opt_us (median per phase [us]), other_us (median total minus the median
    sum of the phases: bookkeeping, v(k), the result records [us]), iter_median, iter_max,
    fallbacks (steps whose diagnostics carry a fallback or QP-retry note), ise [rad^2 s],
    target_us, meets_target. Cases whose solver is not installed are skipped.
    """
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples!r}")
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    have = set(installed_solvers())
    rows = []
    for label, cls, options, target in CASES:
        if options.get("solver", "proxsuite") not in have:
            continue
        rows.append(_run_case(label, cls, options, target, samples, seed, repeats))
    return rows


def format_rows(rows: list[dict]) -> str:
    """A Markdown table of ``run`` rows (times in us)."""
    head = (
        "| controller | median | p99 | free | lin | opt | other | iters (med/max) | fallbacks "
        "| target | ok |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|\n"
    )
    lines = []
    for r in rows:
        target = f"{r['target_us']:.0f}" if math.isfinite(r["target_us"]) else "-"
        ok = {True: "yes", False: "NO", None: "-"}[r["meets_target"]]
        lines.append(
            f"| {r['controller']} | {r['median_us']:.1f} | {r['p99_us']:.1f} | {r['free_us']:.1f} | "
            f"{r['lin_us']:.1f} | {r['opt_us']:.1f} | {r['other_us']:.1f} | "
            f"{r['iter_median']:.0f}/{r['iter_max']} | {r['fallbacks']} | {target} | {ok} |"
        )
    return head + "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(format_rows(run()))
