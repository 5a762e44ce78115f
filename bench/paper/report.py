"""The paper's Tables 1-5 with our numbers beside the published ones, claims and deviations (the report)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from bench.paper import PAPER_PLANTS, Cell, paper_cells
from bench.paper.claims import check_claims
from bench.results import Provenance, ResultsFile
from bench.sweep import PROVENANCE_FILE, RUNS_FILE

TABLE_TITLES = {
    1: "Table 1. ISE of the MPC algorithms, cubic references, Tc = 0.005 s, N = 18",
    2: "Table 2. ISE of the MPC algorithms with internal reference T_ref = 0.95, step references",
    3: "Table 3. CTC-PID (alpha = 18, 20) vs MPC-NPLn (N = 18, Nu = 2), cubic references",
    4: "Table 4. CTC-PID2dof (alpha = 16, 16, T_F = 0.15 s) vs MPC-NPLn (T_ref = 0.95), step references",
    5: "Table 5. MPC-NPLn (Nu = 2) and CTC-PID vs sampling period and delay tau_u = Tc, cubic references",
}
SCALE = {1: 1e-3, 2: 1.0, 3: 1e-3, 4: 1.0, 5: 1e-3}
"""Unit of each table's ISE columns, as in the paper (1e-3 = values shown x 10^-3)."""

KNOWN_DEVIATIONS = (
    "Reference levels are not given by the paper; we use (0, 0) -> (1.13, 1.10) at 0.15 s -> (1.05, 2.86) "
    "at 1.5 s rad, inferred by least squares on 11 published cells (ASSUMPTIONS.md §1).",
    "Cubic moves last 0.5 s with velocity and acceleration known to the controllers over the horizon; steps "
    "jump at the change time (ASSUMPTIONS.md §2).",
    "Zu = +4 N m on joint 2's torque from 1.25 s to the end, added after the actuator limits; P1 changes the "
    "plant only (ASSUMPTIONS.md §3).",
    "Zero-order hold at t = k Tc; with tau_u = Tc the torque computed from x(k) acts over [(k+1) Tc, "
    "(k+2) Tc); ISE sums samples k = 1..Nsym (ASSUMPTIONS.md §4).",
    "Eq. (34) is used with C21 = +p3 sin(q2) qd1, the physically consistent sign; the printed sign is "
    "negative (ASSUMPTIONS.md §5). Eq. (20)'s printed upper block [0 I] is used as the exact Jacobian "
    "[I, Tc I] of the Euler model (3).",
    "No rate or output constraints (the paper gives none) (ASSUMPTIONS.md §6).",
    "CTC-PID: derivative on the measured velocity, rectangle-rule integral, Coulomb compensation with "
    "sgn(measured velocity), no anti-windup; CTC-PID2dof: exact first-order prefilter (ASSUMPTIONS.md §7).",
    "Table 3's CTC-PID 'none' cell (0.0015e-3) is far below what a zero-order-hold CTC-PID at Tc = 5 ms "
    "gives on this plant; it is reported, not tuned to (ASSUMPTIONS.md §8).",
    "The plant is MuJoCo (the paper simulated the explicit Euler model (3) at Tp = 1e-4 s); the Euler plant "
    "is available with --plant euler and the two agree to about 1e-3 rad.",
    "Jacobians are analytic (the paper used finite differences); MPC-NO is our SQP (the paper used "
    "fmincon) and MPC-NPLn's QP is proxsuite (the paper used quadprog).",
    "CTC-PID2dof takes the feed-forward velocity and acceleration from the prefilter state (ASSUMPTIONS.md "
    "§7); the paper does not say. Without them (feedforward = false) its ISE is 0.717 / 0.709 / 0.848 "
    "(none / Zu / P1) against the paper's 0.7221 / 0.6953 / 0.7731; see grids/ctc2dof_variants.toml.",
    "CTC-PID's ISE depends on the friction model of the plant far more than MPC's: its Coulomb "
    "compensation sgn(measured velocity) fights MuJoCo's stiction near rest, while the paper's Euler plant "
    "uses sgn() as well. `--grid paper-euler` runs every cell on the paper's Euler plant; "
    "`coulomb_deadband` (off by default, not in the paper) and grids/ctc_friction.toml show the effect.",
    "Overshoot kappa is the largest excursion beyond the new level, in the direction of the move, as a "
    "percentage of the move, over every reference change and joint whose move is at least 0.2 rad (joint "
    "1's second move, 0.08 rad, is excluded: its excursion is the coupling from joint 2's 1.76 rad swing, "
    "0.07-0.14 rad for MPC, not an overshoot; `bench run --json` lists kappa for every change and joint).",
)


def load(results_dir: str | Path) -> tuple[dict[str, dict[str, Any]], Provenance | None]:
    """Rows of a results folder keyed by run_id, and its provenance."""
    results_dir = Path(results_dir)
    rows = ResultsFile(results_dir / RUNS_FILE).read()
    return {r["run_id"]: r for r in rows}, Provenance.read(results_dir / PROVENANCE_FILE)


def _lookup(rows: dict[str, dict[str, Any]]):
    ids = {}

    def lookup(cell: Cell) -> dict[str, Any] | None:
        key = id(cell.spec)
        if key not in ids:
            ids[key] = cell.spec.run_id()
        return rows.get(ids[key])

    return lookup


def _ours(row: dict[str, Any] | None) -> float:
    return math.nan if row is None or row["status"] != "ok" else float(row["ise"])


def plant_of(prov: Provenance | None) -> str:
    """The plant of a paper-grid results folder (from its grid name)."""
    return PAPER_PLANTS.get(prov.grid, "mujoco") if prov is not None else "mujoco"


def cell_records(rows: dict[str, dict[str, Any]], plant: str = "mujoco") -> list[dict[str, Any]]:
    """One record per paper cell: table, row, column, ours, paper, ratio, overshoot."""
    lookup = _lookup(rows)
    out = []
    for cell in paper_cells(plant):
        row = lookup(cell)
        ours = _ours(row)
        out.append(
            {
                "table": cell.table,
                "row": cell.row,
                "column": cell.column,
                "ours": ours,
                "paper": cell.paper_ise,
                "ratio": ours / cell.paper_ise if cell.paper_ise else math.nan,
                "ours_overshoot_pct": math.nan if row is None else float(row["overshoot_pct"]),
                "paper_overshoot_pct": cell.paper_overshoot_pct,
                "status": "missing" if row is None else row["status"],
                "reason": "" if row is None else row["reason"],
                "run_id": cell.spec.run_id(),
            }
        )
    return out


def _num(v: float, scale: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v / scale:.4f}"


def summary(records: list[dict[str, Any]]) -> str:
    """How many cells lie within +-10 %, +-25 %, +-50 % of the published values."""
    ratios = [r["ratio"] for r in records if not math.isnan(r["ratio"])]
    n = len(records)
    parts = [
        f"{sum(abs(x - 1) <= b for x in ratios)}/{n} within ±{int(b * 100)} %" for b in (0.10, 0.25, 0.50)
    ]
    missing = n - len(ratios)
    return ", ".join(parts) + (f"; {missing} cells missing or failed" if missing else "")


def format_markdown(rows: dict[str, dict[str, Any]], prov: Provenance | None) -> str:
    """The whole report in Markdown."""
    plant = plant_of(prov)
    records = cell_records(rows, plant)
    lines = [
        f"# EDDM benchmark: the paper's Tables 1-5, ours ({plant} plant) beside the published values",
        "",
    ]
    if prov is not None:
        v = ", ".join(f"{k} {val}" for k, val in prov.versions.items())
        lines += [
            f"Grid `{prov.grid}` ({prov.n_runs} runs, hash {prov.grid_hash}); commit {prov.commit}; {v}; "
            f"CPU {prov.cpu} ({prov.cores} cores); Python {prov.python}.",
            "",
        ]
    lines += [f"**Agreement:** {summary(records)}. Ratio = ours / paper.", ""]
    for table in range(1, 6):
        recs = [r for r in records if r["table"] == table]
        scale = SCALE[table]
        unit = " (ISE x 10^-3)" if scale == 1e-3 else ""
        lines += [f"## {TABLE_TITLES[table]}{unit}", ""]
        cols = list(dict.fromkeys(r["column"] for r in recs))
        has_kappa = any(r["paper_overshoot_pct"] is not None for r in recs)
        header = ["row"]
        for c in cols:
            header += [f"{c} ours", f"{c} paper", f"{c} ratio"]
            if has_kappa:
                header += [f"{c} κ ours [%]", f"{c} κ paper [%]"]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for row_label in dict.fromkeys(r["row"] for r in recs):
            cells = ["**" + row_label + "**"]
            for c in cols:
                match = [r for r in recs if r["row"] == row_label and r["column"] == c]
                if not match:
                    cells += ["", "", ""] + (["", ""] if has_kappa else [])
                    continue
                r = match[0]
                ratio = "-" if math.isnan(r["ratio"]) else f"{r['ratio']:.2f}"
                if r["status"] == "failed":
                    ratio = "failed"
                cells += [_num(r["ours"], scale), _num(r["paper"], scale), ratio]
                if has_kappa:
                    ko = r["ours_overshoot_pct"]
                    kp = r["paper_overshoot_pct"]
                    cells += ["-" if math.isnan(ko) else f"{ko:.1f}", "-" if kp is None else f"{kp:g}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    failed = [r for r in records if r["status"] == "failed"]
    if failed:
        lines += ["## Failed runs", ""]
        lines += [f"- Table {r['table']} {r['row']} {r['column']}: {r['reason']}" for r in failed]
        lines.append("")
    lines += ["## The paper's claims, checked on these results", ""]
    for claim in check_claims(_lookup(rows), plant):
        verdict = {True: "reproduced", False: "NOT reproduced", None: "not evaluated (results missing)"}[
            claim.holds
        ]
        lines.append(f"- **{claim.statement}**: {verdict}. {claim.evidence}.")
        if claim.holds is False and claim.explanation:
            lines.append(f"  *Why:* {claim.explanation}")
    lines += ["", "## Known deviations from the paper", ""]
    lines += [f"- {d}" for d in KNOWN_DEVIATIONS]
    return "\n".join(lines) + "\n"


def format_csv(rows: dict[str, dict[str, Any]], prov: Provenance | None = None) -> str:
    """One CSV line per paper cell."""
    records = cell_records(rows, plant_of(prov))
    buf = io.StringIO()
    fields = list(records[0])
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in records:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()
