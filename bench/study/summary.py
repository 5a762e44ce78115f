"""The summary of a study's rows: per controller and perturbation class, and the overall ranking.

Computed from the rows alone (a pyarrow Table read back from Parquet), with the study's criteria:

- **ISE ratio**: a run's ISE over the ISE of the same controller's nominal run (same robot and
  scenario, class ``nominal``); p50, p90 and p99 over the runs where both are finite;
- **max |e| after settling**: ``max_abs_error_settled`` [rad], p50 and p90;
- **saturation**: the mean fraction of samples with a saturated torque;
- **success**: status ok or degraded, and max |e| after settling below ``criteria.max_error``;
- **worst sample**: the one that failed worst (not a success first, then by status from
  failed to ok, then by ISE ratio), with its run id, class, index and seed to replay it;
- **failures by status**: runs per status class of :data:`bench.runner.STATUSES`.

The ranking orders the controllers by their mean success rate over the classes (each class
weighs the same), then by the geometric mean of their median ISE ratios.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.runner import STATUSES as RUN_STATUSES
from bench.study.perturbations import NOMINAL_CLASS

STATUSES = tuple(s for s in RUN_STATUSES if s != "unchecked")
"""The statuses a study's rows can have: every run status but 'unchecked' (a study refuses a scenario
whose runs would not be checked, :func:`bench.study.spec.parse_study`)."""

SUMMARY_FILE = "summary.json"
SUCCESS_STATUSES = ("ok", "degraded")
NEEDED = (
    "run_id",
    "algo",
    "robot",
    "perturbation",
    "sample",
    "seed",
    "base_run_id",
    "status",
    "reason",
    "ise",
    "max_abs_error_settled",
    "saturation_fraction",
    "magnitude",
)
_BADNESS = {s: i for i, s in enumerate(STATUSES)}


def _percentile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def _mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else math.nan


def row_arrays(table, criteria, max_sample: int | None = None) -> dict[str, np.ndarray]:  # noqa: ANN001
    """The columns the summary needs as arrays, plus ``ise_ratio`` and ``success`` (nominal rows kept)."""
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in NEEDED}
    if max_sample is not None:
        keep = (cols["perturbation"] == NOMINAL_CLASS) | (cols["sample"] < max_sample)
        cols = {k: v[keep] for k, v in cols.items()}
    nominal = cols["perturbation"] == NOMINAL_CLASS
    ref = dict(zip(cols["base_run_id"][nominal], cols["ise"][nominal], strict=True))
    den = np.array([ref.get(b, math.nan) for b in cols["base_run_id"]], dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(den > 0, cols["ise"] / den, math.nan)
    settled = cols["max_abs_error_settled"]
    ok_status = np.isin(cols["status"], SUCCESS_STATUSES)
    cols["ise_ratio"] = ratio
    cols["success"] = ok_status & np.isfinite(settled) & (settled < criteria.max_error)
    return cols


def summarize(
    table,  # noqa: ANN001 - a pyarrow Table
    criteria,  # noqa: ANN001 - a bench.study.spec.Criteria
    max_sample: int | None = None,
    order: tuple[tuple[str, ...], tuple[str, ...]] | None = None,
) -> list[dict[str, Any]]:
    """One dict per (controller, class) (see the module docstring).

    ``max_sample`` keeps samples below it only (a cut of a larger study); ``order`` is
    (classes, controllers) as in the study; groups come class by class in that order (others
    after it, by first appearance in the rows).
    """
    cols = row_arrays(table, criteria, max_sample)
    groups: dict[tuple[str, str], list[int]] = {}
    for i, (algo, cls) in enumerate(zip(cols["algo"], cols["perturbation"], strict=True)):
        if cls != NOMINAL_CLASS:
            groups.setdefault((str(cls), str(algo)), []).append(i)
    classes, algos = order or ((), ())
    first = {key: n for n, key in enumerate(groups)}

    def rank(key: tuple[str, str]) -> tuple[int, int, int]:
        c = classes.index(key[0]) if key[0] in classes else len(classes)
        a = algos.index(key[1]) if key[1] in algos else len(algos)
        return (c, a, first[key]) if c < len(classes) else (c, first[key], a)

    out = []
    for cls, algo in sorted(groups, key=rank):
        idx = groups[(cls, algo)]
        idx = np.asarray(idx)
        ratio = cols["ise_ratio"][idx]
        finite = ratio[np.isfinite(ratio)]
        settled = cols["max_abs_error_settled"][idx]
        settled = settled[np.isfinite(settled)]
        status = cols["status"][idx]
        success = cols["success"][idx]
        badness = [
            (
                not success[k],
                _BADNESS.get(str(status[k]), len(_BADNESS)),
                ratio[k] if np.isfinite(ratio[k]) else math.inf,
            )
            for k in range(len(idx))
        ]
        w = idx[max(range(len(idx)), key=lambda k: badness[k])]
        out.append(
            {
                "algo": algo,
                "perturbation": cls,
                "runs": len(idx),
                "success_rate": float(success.mean()),
                "ise_ratio_p50": _percentile(finite, 50),
                "ise_ratio_p90": _percentile(finite, 90),
                "ise_ratio_p99": _percentile(finite, 99),
                "max_abs_error_settled_p50": _percentile(settled, 50),
                "max_abs_error_settled_p90": _percentile(settled, 90),
                "saturation_mean": _mean(cols["saturation_fraction"][idx]),
                "statuses": {s: int((status == s).sum()) for s in STATUSES},
                "worst": {
                    "run_id": str(cols["run_id"][w]),
                    "robot": str(cols["robot"][w]),
                    "sample": int(cols["sample"][w]),
                    "seed": int(cols["seed"][w]),
                    "status": str(cols["status"][w]),
                    "ise_ratio": float(cols["ise_ratio"][w]),
                    "max_abs_error_settled": float(cols["max_abs_error_settled"][w]),
                    "magnitude": float(cols["magnitude"][w]),
                    "reason": str(cols["reason"][w]),
                },
            }
        )
    return out


def ranking(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Controllers by mean success rate over the classes, then by the geometric mean of median ISE ratios."""
    by_algo: dict[str, list[dict[str, Any]]] = {}
    for g in summary:
        by_algo.setdefault(g["algo"], []).append(g)
    rows = []
    for algo, groups in by_algo.items():
        p50 = [
            g["ise_ratio_p50"] for g in groups if math.isfinite(g["ise_ratio_p50"]) and g["ise_ratio_p50"] > 0
        ]
        worst_class = min(groups, key=lambda g: g["success_rate"])
        rows.append(
            {
                "algo": algo,
                "success_mean": float(np.mean([g["success_rate"] for g in groups])),
                "success_min": worst_class["success_rate"],
                "weakest_class": worst_class["perturbation"],
                "ise_ratio_p50_geomean": float(np.exp(np.mean(np.log(p50)))) if p50 else math.nan,
                "runs": sum(g["runs"] for g in groups),
                "unstable": sum(g["statuses"]["unstable"] for g in groups),
                "failed": sum(g["statuses"]["failed"] for g in groups),
            }
        )
    rows.sort(
        key=lambda r: (
            -r["success_mean"],
            r["ise_ratio_p50_geomean"] if math.isfinite(r["ise_ratio_p50_geomean"]) else math.inf,
        )
    )
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return rows


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def write_summary(out: Path, summary: list[dict[str, Any]]) -> Path:
    """Write summary.json (NaN as null) into a study folder."""
    path = Path(out) / SUMMARY_FILE
    path.write_text(json.dumps(_jsonable({"groups": summary, "ranking": ranking(summary)}), indent=1) + "\n")
    return path


def read_summary(out: Path) -> dict[str, Any]:
    """summary.json of a study folder (null read back as NaN)."""
    doc = json.loads((Path(out) / SUMMARY_FILE).read_text())

    def back(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {k: back(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [back(v) for v in obj]
        return math.nan if obj is None else obj

    return back(doc)


def _fmt(v: float, spec: str = ".3g") -> str:
    return "–" if not math.isfinite(v) else format(v, spec)


def format_summary(summary: list[dict[str, Any]], criteria) -> str:  # noqa: ANN001
    """The summary as a plain-text table (printed at the end of a study)."""
    head = (
        f"{'controller':<14} {'class':<13} {'runs':>6} {'success':>8} {'ISE ratio p50':>13} {'p90':>8} "
        f"{'p99':>8} {'ok/deg/unst/fail':>17}  worst sample (replay with --replay RUN_ID)"
    )
    rule = (
        f"success: status ok or degraded and max |e| over the last {criteria.settle_window:g} s "
        f"< {criteria.max_error:g} rad"
    )
    lines = [rule, head]
    for g in summary:
        counts = "/".join(str(g["statuses"][s]) for s in STATUSES)
        w = g["worst"]
        ratios = " ".join(
            f"{_fmt(g[k]):>{width}}"
            for k, width in (("ise_ratio_p50", 13), ("ise_ratio_p90", 8), ("ise_ratio_p99", 8))
        )
        lines.append(
            f"{g['algo']:<14} {g['perturbation']:<13} {g['runs']:>6} {g['success_rate'] * 100:>7.1f}% "
            f"{ratios} "
            f"{counts:>17}  {w['run_id']} (seed {w['seed']}, {w['status']}, ratio {_fmt(w['ise_ratio'])})"
        )
    return "\n".join(lines)
