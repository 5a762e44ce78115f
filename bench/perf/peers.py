"""``bench perf --peers``: our controllers and the NMPC tools a user would otherwise pick, in one process.

:func:`peers_table` times our five controllers, their other QP backends and the peers of
:mod:`controllers.peers` (CasADi + IPOPT, CasADi SQP and RTI, do-mpc; Crocoddyl and mim-solvers with
the ``croc`` extra), interleaved over ``repeats`` rounds on cubic and step references; each row pools
the rounds' steps.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from models.errors import ConfigError

from bench.perf.controllers import PROXSUITE, _fields, _have, _warm, compile_seconds, critical_path

# -- bench perf --peers ------------------------------------------------------------------------------
OURS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("mpc-no", "mpc-no", {}),
    ("mpc-no proxsuite", "mpc-no", {"solver": PROXSUITE}),
    ("mpc-npln", "mpc-npln", {}),
    ("mpc-npln daqp", "mpc-npln", {"solver": "daqp"}),
    ("mpc-npln proxsuite", "mpc-npln", {"solver": PROXSUITE}),
    ("mpc-npla", "mpc-npla", {}),
    ("mpc-npla k1", "mpc-npla", {"nrlin": 10}),
    ("ctc-pid", "ctc-pid", {}),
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
    ("crocoddyl-fddp", "crocoddyl-fddp", {}),
    ("crocoddyl-fddp converged", "crocoddyl-fddp", {"max_iter": 100}),
    ("crocoddyl-boxfddp", "crocoddyl-boxfddp", {}),
    ("crocoddyl-boxfddp converged", "crocoddyl-boxfddp", {"max_iter": 100}),
    ("mim-sqp", "mim-sqp", {}),
    ("mim-csqp", "mim-csqp", {}),
    ("mim-csqp converged", "mim-csqp", {"max_iter": 100}),
)
"""The peers (Gauss-Newton Hessians are casadi-sqp's default; casadi-rti is Gauss-Newton by construction).
The Crocoddyl and mim-solvers peers (the 'croc' extra) run one iteration per sample unless labelled
'converged' (up to 100 iterations, to their stopping rule)."""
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
    if algo.startswith(("crocoddyl", "mim")):
        from controllers.peers.crocoddyl_mpc import install_problem

        return install_problem()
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
    ``p99_us`` over all of them, ``round_medians_us`` per round; ``ise`` and ``max_abs_error`` (per
    joint [rad]) are the last round's (the runs are deterministic); ``ratio_no`` and ``ratio_npln``
    divide the median by the default mpc-no's and mpc-npln's on the same reference. ``options``
    (e.g. N, Nu) go to every case.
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
                "max_abs_error": [float(v) for v in res.metrics["max_abs_error"]],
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


