"""Per-step cost of every controller through the real runner (the loop, plant and metrics of `run`).

Three benchmarks, each through :func:`bench.runner.run`, compared side by side in one process:

- :func:`run_all` (``bench perf``): the paper's controllers at the paper's setting (EDDM, N = 18,
  Nu = 2, Tc = 5 ms, MuJoCo plant, Cf + Zu, a train of 0.5 s cubic moves), on both kernels where
  it matters ('python', the readable reference path, and 'compiled'), and the 7-DOF Menagerie
  Panda at Tc = 1 ms when the ``arms`` extra is installed. Each case runs once to warm up, then
  ``repeats`` timed runs; the row is the run with the lowest median (noise only ever adds time).
- :func:`peers_table` (``bench perf --peers``): our five controllers, their other variants and
  the peers of :mod:`controllers.peers` (CasADi + IPOPT, CasADi SQP and RTI, do-mpc), interleaved
  over ``repeats`` rounds on cubic and step references; each row pools the rounds' steps.
- :func:`targets` (``bench perf --peers``): the speed targets of the project, as ratios of rows
  measured in that same run.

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
import time
from pathlib import Path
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
    ("ctc-pid python", "ctc-pid", {"kernel": "python"}, math.nan),
    ("ctc-pid2dof", "ctc-pid2dof", {}, 15.0),
    ("mpc-npla", "mpc-npla", {}, 100.0),
    ("mpc-npla python", "mpc-npla", {"kernel": "python"}, math.nan),
    ("mpc-npla k1 nrlin=10", "mpc-npla", {"nrlin": 10}, 30.0),
    ("mpc-npla k1 nrlin=10 python", "mpc-npla", {"nrlin": 10, "kernel": "python"}, math.nan),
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


# -- bench perf --peers ------------------------------------------------------------------------------
OURS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("mpc-no", "mpc-no", {}),
    ("mpc-no proxsuite", "mpc-no", {"solver": PROXSUITE}),
    ("mpc-npln", "mpc-npln", {}),
    ("mpc-npln daqp", "mpc-npln", {"solver": "daqp"}),
    ("mpc-npln proxsuite", "mpc-npln", {"solver": PROXSUITE}),
    ("mpc-npla", "mpc-npla", {}),
    ("mpc-npla python", "mpc-npla", {"kernel": "python"}),
    ("mpc-npla k1", "mpc-npla", {"nrlin": 10}),
    ("mpc-npla k1 python", "mpc-npla", {"nrlin": 10, "kernel": "python"}),
    ("ctc-pid", "ctc-pid", {}),
    ("ctc-pid python", "ctc-pid", {"kernel": "python"}),
    ("ctc-pid2dof", "ctc-pid2dof", {}),
)
"""Our controllers in the peers table: (label, algo, options); labels without an option are the defaults."""
PEERS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("casadi-ipopt", "casadi-ipopt", {}),
    ("casadi-sqp gn", "casadi-sqp", {}),
    ("casadi-sqp gn jit", "casadi-sqp", {"jit": True}),
    ("casadi-rti gn", "casadi-rti", {}),
    ("casadi-rti gn jit", "casadi-rti", {"jit": True}),
    ("do-mpc", "do-mpc", {}),
)
"""The peers (Gauss-Newton Hessians are casadi-sqp's default; casadi-rti is Gauss-Newton by construction)."""
REFS = ("cubic", "step")


def peer_cases(only: str | None = None) -> list[tuple[str, str, dict[str, Any]]]:
    """The cases of the peers table whose label or algorithm is in ``only`` (comma-separated), installed
    ones."""
    from controllers.registry import algorithms

    cases = [c for c in OURS + PEERS if _have(c[2]) and c[1] in algorithms()]
    if only:
        want = {s.strip() for s in only.split(",") if s.strip()}
        valid = sorted({c[0] for c in OURS + PEERS} | {c[1] for c in OURS + PEERS})
        unknown = sorted(w for w in want if w not in valid)
        if unknown:
            raise ConfigError(f"only: unknown controller {unknown[0]!r}; valid: {', '.join(valid)}")
        cases = [c for c in cases if c[0] in want or c[1] in want]
    return cases


def _peer_ready(algo: str, options: dict[str, Any]) -> str | None:
    """None when the case can run here, else why not (a missing extra, no C compiler for JIT)."""
    if not algo.startswith(("casadi", "do-mpc")):
        return None
    try:
        from controllers.peers.problem import c_compiler

        if options.get("jit") and c_compiler() is None:
            return "no C compiler on PATH for JIT"
        if algo == "do-mpc":
            import do_mpc  # noqa: F401
        else:
            import casadi  # noqa: F401
    except ImportError as exc:
        return f'not installed ({exc.name}); pip install -e ".[peers]"'
    return None


def peers_table(
    base: Scenario,
    repeats: int = 3,
    only: str | None = None,
    refs: tuple[str, ...] = REFS,
    options: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[dict]:
    """Our controllers and the peers on ``base`` for each reference, interleaved over ``repeats`` rounds.

    Each round runs every (case, reference) once, in the same order, so that a change of the
    machine's load hits every case alike. A row pools the steps of its rounds: ``median_us`` and
    ``p99_us`` over all of them, ``round_medians_us`` per round; ``ise`` is the last round's (the
    runs are deterministic); ``ratio_no`` and ``ratio_npln`` divide the median by the default
    mpc-no's and mpc-npln's on the same reference. ``options`` (e.g. N, Nu) go to every case.
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 100:
        raise ConfigError(f"repeats: must be a whole number in [1, 100], got {repeats!r}")
    import warnings

    compile_seconds()
    warnings.filterwarnings("ignore", module="do_mpc")  # its optional features' import-time notices
    common = dict(options or {})
    cases = peer_cases(only)
    skipped = {c[0]: why for c in cases if (why := _peer_ready(c[1], c[2]))}
    cases = [c for c in cases if c[0] not in skipped]
    specs = {}
    for label, algo, opts in cases:
        for ref in refs:
            fields = _fields(base)
            fields["ref"] = ref
            specs[label, ref] = RunSpec.make(algo, Scenario(**fields), **{**common, **opts})
    for spec in specs.values():
        _warm(spec)
    samples: dict[tuple[str, str], list[np.ndarray]] = {k: [] for k in specs}
    last: dict[tuple[str, str], RunResult] = {}
    build: dict[tuple[str, str], list[float]] = {k: [] for k in specs}
    for rnd in range(repeats):
        for key, spec in specs.items():
            t0 = time.perf_counter()
            res = run(spec)
            build[key].append(time.perf_counter() - t0 - float(np.nansum(res.compute_s)))
            samples[key].append(res.compute_s[np.isfinite(res.compute_s)] * 1e6)
            last[key] = res
            if progress:
                print(
                    f"round {rnd + 1}/{repeats}: {key[0]} {key[1]} "
                    f"median {np.median(samples[key][-1]):.1f} us",
                    flush=True,
                )
    rows = []
    for (label, ref), spec in specs.items():
        res = last[label, ref]
        us = np.concatenate(samples[label, ref])
        iters = [d.iterations for d in res.diagnostics]
        rows.append(
            {
                "algo": spec.algo,
                "label": label,
                "ref": ref,
                "robot": spec.scenario.robot,
                "Tc": spec.scenario.Tc,
                "options": dict(spec.options),
                "status": res.status,
                "ise": float(res.metrics["ise"]),
                "median_us": float(np.median(us)),
                "p99_us": float(np.percentile(us, 99)),
                "round_medians_us": [float(np.median(s)) for s in samples[label, ref]],
                "iterations_mean": float(np.mean(iters)) if iters else 0.0,
                "fallbacks": int(res.metrics["fallbacks"]),
                "critical_path_us": critical_path(res),
                "loop_other_s": float(np.median(build[label, ref])),
            }
        )
    for ref in refs:
        base_no = next((r["median_us"] for r in rows if r["label"] == "mpc-no" and r["ref"] == ref), math.nan)
        base_npln = next(
            (r["median_us"] for r in rows if r["label"] == "mpc-npln" and r["ref"] == ref), math.nan
        )
        for r in rows:
            if r["ref"] == ref:
                r["ratio_no"] = r["median_us"] / base_no
                r["ratio_npln"] = r["median_us"] / base_npln
    for label, why in skipped.items():
        rows.append({"algo": label, "label": label, "ref": "-", "skipped": why, "options": {}})
    return rows


def format_peers(rows: list[dict]) -> str:
    """The peers table in Markdown: ISE, median and p99 [us], ratios to our mpc-no and mpc-npln,
    iterations."""
    head = (
        "| controller | ref | ISE | median [us] | p99 [us] | / mpc-no | / mpc-npln | iterations "
        "| fallbacks |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['label']} | - | skipped: {r['skipped']} | | | | | | |")
            continue
        lines.append(
            f"| {r['label']} | {r['ref']} | {r['ise']:.6g} | {r['median_us']:.1f} | {r['p99_us']:.1f} | "
            f"{r['ratio_no']:.3f} | {r['ratio_npln']:.3f} | {r['iterations_mean']:.2f} | {r['fallbacks']} |"
        )
    return head + "\n".join(lines) + "\n"


def _median(rows: list[dict], label: str, ref: str, key: str = "median_us") -> float:
    return next(
        (r[key] for r in rows if r.get("label") == label and r.get("ref") == ref and key in r), math.nan
    )


def targets(rows: list[dict], ref: str = "cubic") -> list[dict]:
    """The speed targets as ratios of ``peers_table`` rows on ``ref`` (NaN where a case is missing).

    Each target: ``name``, ``ours`` and ``theirs`` (labels), their medians [us], ``value`` (the
    ratio as the target states it), ``bound`` and ``met``. Every target is met by the defaults (what
    ``run --algo X`` gives); the proxsuite rows are for comparison.
    """
    no, npln = "mpc-no", "mpc-npln"
    out = []

    def add(name: str, ours: str, theirs: str, kind: str, bound: float) -> None:
        a, b = _median(rows, ours, ref), _median(rows, theirs, ref)
        value = a / b if kind in ("fraction", "info") else b / a
        met = bool(value <= bound) if kind == "fraction" else bool(value >= bound)
        if math.isnan(value) or kind == "info":
            met = None
        out.append(
            {
                "name": name,
                "ours": ours,
                "theirs": theirs,
                "ours_us": a,
                "theirs_us": b,
                "kind": kind,
                "value": value,
                "bound": bound,
                "met": met,
            }
        )

    add("MPC-NO <= 1/3 of casadi-sqp (Gauss-Newton, JIT)", no, "casadi-sqp gn jit", "fraction", 1.0 / 3.0)
    add("MPC-NO >= 20x faster than casadi-ipopt", no, "casadi-ipopt", "speedup", 20.0)
    add("MPC-NPLn <= 1/3 of casadi-rti (Gauss-Newton, JIT)", npln, "casadi-rti gn jit", "fraction", 1.0 / 3.0)
    add("MPC-NPLn on proxsuite, for comparison", "mpc-npln proxsuite", "casadi-rti gn jit", "info", math.nan)
    add("MPC-NO on proxsuite, for comparison", "mpc-no proxsuite", "casadi-sqp gn jit", "info", math.nan)
    add(
        "MPC-NPLa >= 5x faster than the reference (python) path",
        "mpc-npla",
        "mpc-npla python",
        "speedup",
        5.0,
    )
    add(
        "K1 (nrlin=10) >= 5x faster than the reference path",
        "mpc-npla k1",
        "mpc-npla k1 python",
        "speedup",
        5.0,
    )
    add("CTC-PID >= 2x faster than the reference path", "ctc-pid", "ctc-pid python", "speedup", 2.0)
    return out


ARM_TARGET_MEDIAN_US = 200.0
ARM_TARGET_P99_US = 1000.0
"""Real time at 1 kHz on one core: the Panda's MPC-NPLn and MPC-NO median and p99 per step [us]."""
GRID_TARGET = 0.5
"""The paper grid's wall time on the compiled kernels, as a fraction of the reference (python) path's."""


def arm_targets(rows: list[dict]) -> list[dict]:
    """The 1 kHz Panda targets from :func:`run_all`'s Panda rows: for MPC-NPLn and MPC-NO, the default
    configuration's median (<= 200 us) and p99 (<= 1 ms) per step. A missing case gives NaN and met None."""
    out = []
    for algo, name in (("mpc-npln", "MPC-NPLn"), ("mpc-no", "MPC-NO")):
        label = f"panda 1 kHz {algo}"
        best = next((r for r in rows if r.get("controller") == label and r.get("Tc") == 0.001), None)
        bounds = (("median_us", ARM_TARGET_MEDIAN_US, "median"), ("p99_us", ARM_TARGET_P99_US, "p99"))
        for key, bound, what in bounds:
            value = float(best[key]) if best else math.nan
            out.append(
                {
                    "name": f"Panda at Tc = 1 ms: {name} {what} <= {bound:g} us",
                    "ours": label,
                    "theirs": "-",
                    "ours_us": value,
                    "theirs_us": math.nan,
                    "kind": "absolute",
                    "value": value,
                    "bound": bound,
                    "met": None if math.isnan(value) else bool(value <= bound),
                }
            )
    return out


def _grid_row(g: dict[str, Any], than: str, ours: str, theirs: str, ours_s: float, theirs_s: float) -> dict:
    """A throughput target row: ``ours_s / theirs_s`` [s] <= GRID_TARGET."""
    value = float(ours_s) / float(theirs_s)
    return {
        "name": f"Paper grid ({g['runs']} runs, {g['jobs']} jobs) wall time <= {GRID_TARGET:g} of {than}",
        "ours": ours,
        "theirs": theirs,
        "ours_us": float(ours_s),
        "theirs_us": float(theirs_s),
        "kind": "fraction",
        "value": value,
        "bound": GRID_TARGET,
        "met": bool(value <= GRID_TARGET),
    }


def grid_target(g: dict[str, Any]) -> dict:
    """The throughput target from :func:`grid_wall_time`: compiled wall time <= 1/2 of the python path's."""
    return _grid_row(g, "the reference path's", "compiled [s]", "python [s]", g["compiled_s"], g["python_s"])


def grid_baseline_target(g: dict[str, Any]) -> dict:
    """The throughput target against another checkout (``grid_wall_time(baseline=...)``): this tree's
    median wall time <= 1/2 of that tree's, both in fresh interpreters."""
    name = Path(g["baseline"]).name
    return _grid_row(g, f"{name}'s", "this tree [s]", f"{name} [s]", g["current_s"], g["baseline_s"])


def format_targets(items: list[dict]) -> str:
    """The targets table in Markdown (the grid's row gives seconds, not microseconds)."""
    head = "| target | ours [us] | theirs [us] | value | bound | met |\n|---|---:|---:|---:|---:|:-:|\n"
    lines = []
    for t in items:
        kind = {"speedup": "x", "absolute": " us"}.get(t["kind"], "")
        bound = {
            "speedup": f">= {t['bound']:g}x",
            "fraction": f"<= {t['bound']:.3f}",
            "absolute": f"<= {t['bound']:g} us",
        }.get(t["kind"], "-")
        met = {True: "yes", False: "NO", None: "-"}[t["met"]]
        theirs = "-" if math.isnan(t["theirs_us"]) else f"{t['theirs_us']:.1f}"
        value = f"{t['value']:.1f}" if t["kind"] == "absolute" else f"{t['value']:.3f}"
        lines.append(
            f"| {t['name']} ({t['ours']} vs {t['theirs']}) | {t['ours_us']:.1f} | {theirs} | "
            f"{value}{kind} | {bound} | {met} |"
        )
    return head + "\n".join(lines) + "\n"


def grid_wall_time(jobs: int = 2, repeats: int = 1, baseline: str | None = None) -> dict[str, Any]:
    """Wall time of the paper grid (MuJoCo plant, ``jobs`` workers) on each kernel, interleaved over
    ``repeats``.

    The 'python' figure forces ``kernel = 'python'`` on every run (today's reference path); the
    'compiled' one is the default. Returns the lowest wall time of each [s] and their ratio.

    ``baseline``: the folder of another checkout of this project (e.g. a ``git worktree`` of an
    older commit). Then this tree and that one are also timed side by side: after one untimed
    sweep in each, ``repeats`` times each, alternating which goes first, each sweep in a fresh
    interpreter of this Python with the tree first on ``sys.path`` (and its working folder),
    timing the ``sweep()`` call alone (after the imports, the worker start-up included). Added
    keys: ``baseline_s`` and ``current_s`` (medians [s]), ``baseline_ratio`` (current /
    baseline), ``baseline_all`` and ``current_all`` (every time) and the 1-minute loads seen
    after each (``load_1min``). A sweep that fails, or a tree that imports another tree's code,
    raises ConfigError.
    """
    import json
    import os
    import statistics
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from bench.paper import paper_grid
    from bench.sweep import sweep

    specs = paper_grid("mujoco")
    forced = [
        RunSpec(s.algo, s.scenario, tuple(sorted(dict(s.options, kernel="python").items()))) for s in specs
    ]
    walls: dict[str, list[float]] = {"python": [], "compiled": []}
    for _ in range(repeats):
        for name, batch in (("python", forced), ("compiled", specs)):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                sweep(batch, Path(tmp), grid=f"perf-{name}", jobs=jobs, progress=False)
                walls[name].append(time.perf_counter() - t0)
    py, co = min(walls["python"]), min(walls["compiled"])
    out: dict[str, Any] = {
        "runs": len(specs),
        "jobs": jobs,
        "python_s": py,
        "compiled_s": co,
        "ratio": co / py,
        "all": walls,
    }
    if baseline is None:
        return out

    # One sweep of the tree on sys.path, in a fresh interpreter: what `bench sweep` costs there
    # after its imports. The same text runs in both trees (their sweep() and paper_grid() agree).
    child = (
        "import json, sys, tempfile, time\n"
        "from pathlib import Path\n"
        "import bench\n"
        "from bench.paper import paper_grid\n"
        "from bench.sweep import sweep\n"
        "specs = paper_grid('mujoco')\n"
        "with tempfile.TemporaryDirectory() as tmp:\n"
        "    t0 = time.perf_counter()\n"
        f"    rows = sweep(specs, Path(tmp), grid='perf', jobs={int(jobs)}, progress=False)\n"
        "    wall = time.perf_counter() - t0\n"
        "bad = sum(r['status'] == 'failed' for r in rows)\n"
        "print(json.dumps({'file': bench.__file__, 'wall': wall, 'rows': len(rows), 'failed': bad}))\n"
    )
    trees = {"baseline": Path(baseline).resolve(), "current": Path(__file__).resolve().parents[1]}
    if not (trees["baseline"] / "bench" / "__init__.py").is_file():
        raise ConfigError(f"baseline: {baseline} is not a checkout of this project (no bench/__init__.py)")
    timed: dict[str, list[float]] = {name: [] for name in trees}
    loads: list[float] = []
    for r in range(-1, repeats):  # r = -1: one untimed sweep each (fills numba's and Python's caches)
        for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
            tree = trees[name]
            env = dict(os.environ, PYTHONPATH=str(tree))
            proc = subprocess.run(
                [sys.executable, "-c", child], cwd=tree, env=env, capture_output=True, text=True
            )
            try:
                doc = json.loads(proc.stdout.strip().splitlines()[-1])
            except (IndexError, ValueError):
                tail = " ".join(proc.stderr.strip().splitlines()[-1:])
                raise ConfigError(f"baseline: the sweep in {tree} did not finish: {tail}") from None
            if not Path(doc["file"]).resolve().is_relative_to(tree):
                raise ConfigError(f"baseline: the sweep run in {tree} imported {doc['file']}")
            if doc["failed"] or doc["rows"] != len({s.run_id() for s in specs}):
                what = f"{doc['rows']} rows, {doc['failed']} failed"
                raise ConfigError(f"baseline: the sweep in {tree} gave {what}, not every run ok")
            if r >= 0:
                timed[name].append(float(doc["wall"]))
                loads.append(os.getloadavg()[0])
    base, cur = statistics.median(timed["baseline"]), statistics.median(timed["current"])
    out.update(
        baseline=str(trees["baseline"]),
        baseline_s=base,
        current_s=cur,
        baseline_ratio=cur / base,
        baseline_all=timed["baseline"],
        current_all=timed["current"],
        load_1min=loads,
    )
    return out

if __name__ == "__main__":
    print(format_rows(run_all(), compile_seconds()))
