"""Status margins: how far each run of a grid is from the bounds that would make it unstable.

A status flips with rounding only where a metric sits within rounding of its bound. This module
measures the distance: for every run, each ``unstable`` criterion of :func:`bench.runner.classify`
as metric / bound (below 1 passes). Run it under several numeric environments and compare::

    python -m bench.margins grids/arms.toml --out m_default.jsonl
    OPENBLAS_CORETYPE=Prescott python -m bench.margins grids/arms.toml --out m_prescott.jsonl
    NUMBA_CPU_NAME=generic python -m bench.margins grids/arms.toml --out m_generic.jsonl
    python -m bench.margins --compare m_default.jsonl m_prescott.jsonl m_generic.jsonl

``--compare`` lists every run whose status differs between the files (exit code 3 if any), the
largest relative ISE spread and the runs closest to a bound. Runs execute one after another in
this process (no workers), so that the environment is the one given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from bench import runner

CRITERIA = ("settle_error", "overshoot", "saturation", "range")
"""The unstable criteria of :func:`bench.runner.classify`, in the order of its checks."""


def status_margins(result: runner.RunResult) -> dict[str, float]:
    """Each ``unstable`` criterion of a completed run as metric / bound (below 1 passes; NaN if not measurable).

    ``settle_error``: the final window's largest |e| over UNSTABLE_ERROR (0 when the run has no settled
    window); ``overshoot``: the overshoot over UNSTABLE_OVERSHOOT_PCT; ``saturation``: the final window's
    share of saturated samples over SUSTAINED_SATURATION (0 without a settled window); ``range``: the
    largest excursion beyond a joint limit over RANGE_MARGIN (negative inside the range). The windows
    are :func:`bench.runner.classify`'s.
    """
    sc = result.spec.scenario
    robot = sc.robot_obj
    last_move_end = (sc.t_changes[-1] + (sc.t_move if sc.ref == "cubic" else 0.0)) if sc.t_changes else 0.0
    window = max(1, int(round(min(runner.SETTLE_WINDOW, 0.1 * sc.t_end) / sc.Tc)))
    settled = sc.t_end - last_move_end >= runner.SETTLE_TIME
    with np.errstate(invalid="ignore"):
        e = np.abs(result.q_ref[-window:] - result.q[-window:])
        sat = np.abs(result.u[-window:]) >= robot.u_max - 1e-9
        beyond = np.maximum(robot.q_min - result.q, result.q - robot.q_max)  # -inf on unlimited joints
    return {
        "settle_error": _max(e) / runner.UNSTABLE_ERROR if settled else 0.0,
        "overshoot": float(result.metrics.get("overshoot_pct", math.nan)) / runner.UNSTABLE_OVERSHOOT_PCT,
        "saturation": float(sat.any(axis=1).mean()) / runner.SUSTAINED_SATURATION if settled and len(sat) else 0.0,
        "range": _max(beyond) / runner.RANGE_MARGIN,
    }


def _max(a: np.ndarray) -> float:
    """The largest entry (-inf where none is finite, e.g. unlimited joints), NaN if any entry is NaN (a failed run's
    unsimulated samples)."""
    return math.nan if not a.size or np.isnan(a).any() else float(a.max())


def margin_row(result: runner.RunResult) -> dict[str, Any]:
    """One JSON-able row: the run's id, label, status, reason, ISE and :func:`status_margins`."""
    return {
        "run_id": result.spec.run_id(),
        "label": result.spec.label(),
        "status": result.status,
        "reason": result.reason,
        "ise": result.metrics.get("ise", math.nan),
        **status_margins(result),
    }


def closest(row: dict[str, Any]) -> tuple[float, str]:
    """The criterion nearest its bound (largest metric / bound) and its value; NaN counts as nearest."""
    values = [(row[c], c) for c in CRITERIA]
    worst = [(v, c) for v, c in values if not (isinstance(v, float) and math.isnan(v))]
    if len(worst) < len(values):
        return math.inf, next(c for v, c in values if isinstance(v, float) and math.isnan(v))
    return max(worst)


def compare(tables: dict[str, list[dict[str, Any]]], top: int = 8) -> tuple[list[str], int]:
    """Lines that compare margin files (name -> rows) run by run, and the number of runs whose status differs."""
    names = list(tables)
    by_id = {name: {r["run_id"]: r for r in rows} for name, rows in tables.items()}
    ids = [r["run_id"] for r in tables[names[0]]]
    lines = [f"{len(ids)} runs in {', '.join(names)}"]
    flips, spread, worst = 0, 0.0, []
    for rid in ids:
        rows = [by_id[name].get(rid) for name in names]
        missing = [name for name, r in zip(names, rows, strict=True) if r is None]
        if missing:
            lines.append(f"  missing in {', '.join(missing)}: {rows[0]['label']}")
            continue
        statuses = [r["status"] for r in rows]
        if len(set(statuses)) > 1:
            flips += 1
            lines.append(f"  FLIP {rows[0]['label']}: " + ", ".join(f"{n} {s}" for n, s in zip(names, statuses, strict=True)))
        ises = [r["ise"] for r in rows]
        if all(isinstance(v, float) and math.isfinite(v) for v in ises) and ises[0]:
            spread = max(spread, (max(ises) - min(ises)) / abs(ises[0]))
        value, criterion = max(closest(r) for r in rows)
        worst.append((value, criterion, rows[0]["label"], "/".join(sorted(set(statuses)))))
    lines.append(f"status flips: {flips}; largest relative ISE spread: {spread:.2e}")
    lines.append(f"closest to a bound (metric / bound, the largest over the files), top {top}:")
    for value, criterion, label, status in sorted(worst, key=lambda w: -w[0])[:top]:
        lines.append(f"  {value:8.3f} {criterion:12s} {status:9s} {label}")
    return lines, flips


def _read(path: str) -> list[dict[str, Any]]:
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m bench.margins``."""
    p = argparse.ArgumentParser(prog="python -m bench.margins", description=__doc__.split("\n\n")[0])
    p.add_argument("grid", nargs="?", help="a TOML grid (or 'paper'): run it here, one run after another")
    p.add_argument("--only", default=None, help="comma-separated words; keep runs whose label has them all")
    p.add_argument("--out", default=None, help="write one JSON row per run to this file")
    p.add_argument("--compare", nargs="+", metavar="FILE", help="compare margin files of the same grid")
    a = p.parse_args(argv)
    from models.errors import ConfigError

    if a.compare:
        try:
            tables = {path: _read(path) for path in a.compare}
        except (OSError, ValueError) as exc:
            sys.stderr.write(f"error: compare: {exc}\n")
            return 2
        lines, flips = compare(tables)
        print("\n".join(lines))
        return 3 if flips else 0
    if not a.grid:
        p.error("give a grid, or --compare FILE...")
    from bench.grid import resolve_grid

    try:
        _, specs = resolve_grid(a.grid)
    except ConfigError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    words = [w for w in (a.only or "").split(",") if w]
    specs = [s for s in specs if all(w in s.label() for w in words)]
    out = open(a.out, "w") if a.out else None  # noqa: SIM115 - closed below
    try:
        for spec in specs:
            row = margin_row(runner.run(spec))
            value, criterion = closest(row)
            print(f"{row['status']:9s} {value:8.3f} {criterion:12s} {row['label']}", flush=True)
            if out:
                out.write(json.dumps(row) + "\n")
                out.flush()
    finally:
        if out:
            out.close()
    return 0


if __name__ == "__main__":
    import signal

    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `... | head` ends the listing quietly
    sys.exit(main())
