"""Per-step cost of the project's controllers through the real runner (the loop, plant and metrics of `run`).

:func:`run_all` (``bench perf``) times the paper's controllers at the paper's setting (EDDM, N = 18,
Nu = 2, Tc = 5 ms, MuJoCo plant, Cf + Zu, a train of 0.5 s cubic moves) with their QP backends, and
the 7-DOF Menagerie Panda at Tc = 1 ms when the ``arms`` extra is installed. Each case runs once to
warm up, then ``repeats`` timed runs; the row is the run with the lowest median (noise only ever adds
time).

Every row carries the Fig. 2 critical paths (:func:`critical_path`): from the measured phase
times of each step (free trajectory, linearisation, optimisation), the serial path, the two
processors of Fig. 2a (``max(free, lin) + opt``) and the supervisory structure of Fig. 2b
(the basic processor's ``free + opt``, the linearisation every N_rlin samples on the other one,
or amortised over them on one processor), each with median and p99, beside the measured total.

The kernels' first-call compile (or disk-cache load) time is measured once, before any timed
run, and reported apart (:func:`compile_seconds`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from controllers.qp import installed_solvers
from models.errors import ConfigError

TC = 0.005  # [s]
PANDA = "menagerie:franka_emika_panda"
"""The 7-DOF arm timed at Tc = 1 ms."""
PROXSUITE = "proxsuite"

CASES: tuple[tuple[str, str, dict[str, Any], float], ...] = (
    ("ctc-pid", "ctc-pid", {}, 15.0),
    ("ctc-pid2dof", "ctc-pid2dof", {}, 15.0),
    ("mpc-npla", "mpc-npla", {}, 100.0),
    ("mpc-npla k1 nrlin=10", "mpc-npla", {"nrlin": 10}, 30.0),
    ("mpc-npln", "mpc-npln", {}, 200.0),
    ("mpc-npln proxsuite", "mpc-npln", {"solver": PROXSUITE}, math.nan),
    ("mpc-npln daqp", "mpc-npln", {"solver": "daqp"}, math.nan),
    ("mpc-npln quadprog", "mpc-npln", {"solver": "quadprog"}, math.nan),
    ("mpc-npln delay=1", "mpc-npln", {"delay": 1}, math.nan),
    ("mpc-no", "mpc-no", {}, 2000.0),
    ("mpc-no proxsuite", "mpc-no", {"solver": PROXSUITE}, math.nan),
)
"""EDDM cases: (label, algo, options, target median [us] or nan)."""
ARM_CASES: tuple[tuple[str, str, dict[str, Any], float], ...] = (
    ("panda 1 kHz ctc-pid", "ctc-pid", {}, math.nan),
    ("panda 1 kHz mpc-npla", "mpc-npla", {}, math.nan),
    ("panda 1 kHz mpc-npln", "mpc-npln", {}, 200.0),
    ("panda 1 kHz mpc-npln proxsuite", "mpc-npln", {"solver": PROXSUITE}, math.nan),
    ("panda 1 kHz mpc-no", "mpc-no", {}, 200.0),
    ("panda 1 kHz mpc-no proxsuite", "mpc-no", {"solver": PROXSUITE}, math.nan),
)
"""Panda cases at Tc = 1 ms: (label, algo, options, target median [us] or nan)."""


# -- Fig. 2: critical paths --------------------------------------------------------------------------
def _stats(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {"median": math.nan, "p99": math.nan}
    return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99))}


def critical_path(result: RunResult) -> dict[str, Any]:
    """The critical path of each step under the paper's Fig. 2 structures, from its measured phases [us].

    Per step, with the phase times ``free``, ``lin`` and ``opt`` of the controller's diagnostics:

    - ``serial``: ``free + lin + opt`` (one processor, as run);
    - ``parallel`` (Fig. 2a, two processors): ``max(free, lin) + opt``;
    - ``supervisory`` (Fig. 2b): the basic processor's ``free + opt``; the supervisory processor
      computes M(k) and K1 every N_rlin samples (``supervisory_lin``: its work at those samples,
      k = 0, N_rlin, 2 N_rlin..., to be done within ``supervisory_deadline_us`` = N_rlin Tc);
    - ``supervisory_amortised``: one processor doing ``free + opt`` each sample plus the mean
      linearisation time per sample.

    Each is ``{median, p99}``; ``total`` is the measured step time (``compute_s``: phases plus the
    bookkeeping around them). ``nrlin`` is the controller's N_rlin (1 when it has none).
    """
    diags = result.diagnostics
    ph = np.array([(d.t_free_us, d.t_lin_us, d.t_opt_us) for d in diags], dtype=float).reshape(-1, 3)
    free, lin, opt = ph[:, 0], ph[:, 1], ph[:, 2]
    opts = result.spec.controller_options()
    nrlin = int(opts.get("nrlin", 1) or 1) if result.spec.algo.startswith("mpc") else 1
    total = result.compute_s[np.isfinite(result.compute_s)] * 1e6
    refresh = lin[np.arange(len(lin)) % nrlin == 0]  # the samples that relinearise (k = 0, N_rlin, ...)
    mean_lin = float(lin.mean()) if len(lin) else 0.0
    return {
        "serial": _stats(free + lin + opt),
        "parallel": _stats(np.maximum(free, lin) + opt),
        "supervisory": _stats(free + opt),
        "supervisory_amortised": _stats(free + opt + mean_lin),
        "supervisory_lin": _stats(refresh),
        "supervisory_deadline_us": nrlin * result.spec.scenario.Tc * 1e6,
        "total": _stats(total),
        "nrlin": nrlin,
    }


# -- compile time ------------------------------------------------------------------------------------
def compile_seconds() -> dict[str, float]:
    """Seconds of the kernels' first call in this process (compile, or load from numba's disk cache), per
    module."""
    from models.fast import warm_up

    return warm_up()


# -- bench perf --------------------------------------------------------------------------------------
def eddm_scenario(samples: int, delay: int = 0) -> Scenario:
    """The timing scenario: ``samples`` samples of Tc = 5 ms, a train of cubic moves, Cf + Zu (from 1.25 s,
    or from half the run when it is shorter than 2.5 s, so that Zu acts)."""
    t_end = samples * TC
    changes = tuple(0.15 + float(i) for i in range(max(1, int(math.ceil(t_end - 0.15)))) if 0.15 + i < t_end)
    levels = tuple((0.0, 0.0) if i % 2 == 0 else (1.13, 1.10) for i in range(len(changes) + 1))
    zu_time = min(Scenario.zu_time, round(0.5 * t_end / TC) * TC)
    return Scenario(
        dist="Cf+Zu", Tc=TC, t_end=t_end, t_changes=changes, levels=levels, delay=delay, zu_time=zu_time
    )


def arm_scenario(samples: int) -> Scenario:
    """The Panda's default reference at Tc = 1 ms over ``samples`` samples (at least its 2.5 s)."""
    Tc = 0.001
    return Scenario(robot=PANDA, dist="nominal", Tc=Tc, t_end=max(2.5, samples * Tc))


def _row(label: str, spec: RunSpec, target: float, res: RunResult) -> dict:
    us = res.compute_s[np.isfinite(res.compute_s)] * 1e6
    phases = np.array([(d.t_free_us, d.t_lin_us, d.t_opt_us) for d in res.diagnostics]).reshape(-1, 3)
    iters = np.array([d.iterations for d in res.diagnostics])
    med = float(np.median(us))
    sc = spec.scenario
    return {
        "controller": label,
        "algo": spec.algo,
        "robot": sc.robot,
        "Tc": sc.Tc,
        "options": dict(spec.options),
        "samples": int(len(us)),
        "status": res.status,
        "median_us": med,
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "free_us": float(np.median(phases[:, 0])),
        "lin_us": float(np.median(phases[:, 1])),
        "opt_us": float(np.median(phases[:, 2])),
        "other_us": med - float(np.median(phases.sum(axis=1))),
        "critical_path_us": critical_path(res),
        "iter_median": float(np.median(iters)),
        "iter_max": int(np.max(iters)),
        "iterations_mean": float(np.mean(iters)),
        "fallbacks": int(res.metrics["fallbacks"]),
        "ise": float(res.metrics["ise"]),
        "target_us": target,
        "meets_target": bool(med <= target) if math.isfinite(target) else None,
    }


def _warm(spec: RunSpec) -> None:
    sc = spec.scenario
    fields = _fields(sc)
    t_end = round(min(0.5, sc.t_end) / sc.Tc) * sc.Tc  # a whole number of samples
    fields.update(t_end=t_end, t_changes=(0.15,), levels=sc.levels[:2])
    if sc.has_external_torque:  # Zu must act within the short warm-up run
        fields["zu_time"] = min(sc.zu_time, 0.5 * t_end)
    run(RunSpec(spec.algo, Scenario(**fields), spec.options))


def _time(label: str, spec: RunSpec, target: float, repeats: int) -> dict:
    _warm(spec)
    best: dict | None = None
    for _ in range(repeats):
        row = _row(label, spec, target, run(spec))
        if best is None or row["median_us"] < best["median_us"]:
            best = row
    assert best is not None
    return best


def _fields(sc: Scenario) -> dict[str, Any]:
    import dataclasses

    return {f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)}


def arms_available() -> str | None:
    """None when the Panda can be loaded, else the reason it cannot."""
    try:
        from models.robots import load_robot

        load_robot(PANDA).controller_model()
    except ConfigError as exc:
        return str(exc)
    return None


def _have(options: dict[str, Any]) -> bool:
    from controllers.mpc.config import MpcConfig

    return options.get("solver", MpcConfig.solver) in installed_solvers()


def run_all(samples: int = 2000, repeats: int = 1, arms: bool = True) -> list[dict]:
    """Time every case; one row (dict) per case.

    Row keys: controller, algo, robot, Tc, options, samples, status, median_us, p99_us, max_us
    (per step [us]), free_us / lin_us / opt_us (median per phase [us]), other_us (median total
    minus the median sum of the phases: bookkeeping, the result records [us]), critical_path_us
    (:func:`critical_path`), iter_median, iter_max, iterations_mean, fallbacks, ise [rad^2 s],
    target_us, meets_target. Cases whose solver is not installed are skipped; so are the Panda's
    when it cannot be loaded.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 100:
        raise ConfigError(f"samples: must be a whole number >= 100, got {samples!r}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 100:
        raise ConfigError(f"repeats: must be a whole number in [1, 100], got {repeats!r}")
    compile_seconds()
    rows = []
    for label, algo, options, target in CASES:
        if not _have(options):
            continue
        scen = eddm_scenario(samples, delay=int(options.get("delay", 0)))
        rows.append(_time(label, RunSpec.make(algo, scen, **options), target, repeats))
    if arms and arms_available() is None:
        for label, algo, options, target in ARM_CASES:
            if _have(options):
                rows.append(
                    _time(label, RunSpec.make(algo, arm_scenario(samples), **options), target, repeats)
                )
    return rows


def run_arm_cases(samples: int = 2500, repeats: int = 3) -> list[dict]:
    """The Panda's MPC cases with a target (ARM_CASES), each timed as :func:`run_all` times it; [] when
    the Panda cannot be loaded."""
    if arms_available() is not None:
        return []
    compile_seconds()
    return [
        _time(label, RunSpec.make(algo, arm_scenario(samples), **options), target, repeats)
        for label, algo, options, target in ARM_CASES
        if math.isfinite(target) and _have(options)
    ]


def format_rows(rows: list[dict], compile_s: dict[str, float] | None = None) -> str:
    """A Markdown table of ``run_all`` rows (times in us), with the Fig. 2 critical paths (medians)."""
    head = (
        "| controller | robot | Tc [ms] | median | p99 | free | lin | opt | other | serial | parallel "
        "| supervisory | iters (med/max) | fallbacks | target | ok |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|\n"
    )
    lines = []
    for r in rows:
        target = f"{r['target_us']:.0f}" if math.isfinite(r["target_us"]) else "-"
        ok = {True: "yes", False: "NO", None: "-"}[r["meets_target"]]
        cp = r["critical_path_us"]
        lines.append(
            f"| {r['controller']} | {r['robot']} | {r['Tc'] * 1e3:g} | {r['median_us']:.1f} | "
            f"{r['p99_us']:.1f} | "
            f"{r['free_us']:.1f} | {r['lin_us']:.1f} | {r['opt_us']:.1f} | {r['other_us']:.1f} | "
            f"{cp['serial']['median']:.1f} | {cp['parallel']['median']:.1f} | "
            f"{cp['supervisory']['median']:.1f} | "
            f"{r['iter_median']:.0f}/{r['iter_max']} | {r['fallbacks']} | {target} | {ok} |"
        )
    text = head + "\n".join(lines) + "\n"
    if compile_s:
        total = sum(compile_s.values())
        parts = ", ".join(f"{k.rsplit('.', 1)[-1]} {v:.2f}" for k, v in compile_s.items())
        text += f"\nKernels' first call (compile or disk-cache load), not in the figures: {total:.2f} s "
        text += f"({parts}).\n"
    return text


