"""The project's speed targets, as ratios of rows measured in one run (``bench perf --peers``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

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
    add("MPC-NO >= 3x faster than Crocoddyl FDDP (one iteration)", no, "crocoddyl-fddp", "speedup", 3.0)
    add("MPC-NPLn <= 1/3 of casadi-rti (Gauss-Newton, JIT)", npln, "casadi-rti gn jit", "fraction", 1.0 / 3.0)
    add("MPC-NPLn on proxsuite, for comparison", "mpc-npln proxsuite", "casadi-rti gn jit", "info", math.nan)
    add("MPC-NO on proxsuite, for comparison", "mpc-no proxsuite", "casadi-sqp gn jit", "info", math.nan)
    return out


ARM_TARGETS_US = {"mpc-npln": (150.0, 1000.0), "mpc-no": (700.0, 1000.0)}
"""Real time at 1 kHz on one core: the Panda's (N = 90) median and p99 per step [us] by controller."""
GRID_TARGET = 1.0
"""The paper grid's wall time against another checkout's: no more than it."""


def arm_targets(rows: list[dict]) -> list[dict]:
    """The 1 kHz Panda targets from the Panda rows (:func:`bench.perf.controllers.run_arm_cases`): for MPC-NPLn
    and MPC-NO, the default configuration's median and p99 per step (ARM_TARGETS_US). A missing case gives
    NaN and met None."""
    out = []
    for algo, name in (("mpc-npln", "MPC-NPLn"), ("mpc-no", "MPC-NO")):
        label = f"panda 1 kHz {algo}"
        best = next((r for r in rows if r.get("controller") == label and r.get("Tc") == 0.001), None)
        median, p99 = ARM_TARGETS_US[algo]
        bounds = (("median_us", median, "median"), ("p99_us", p99, "p99"))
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


def grid_baseline_target(g: dict[str, Any]) -> dict:
    """The throughput target against another checkout (``grid_wall_time(baseline=...)``): this tree's
    median wall time no more than that tree's (GRID_TARGET), both in fresh interpreters."""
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


