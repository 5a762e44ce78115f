"""The CI regression of the ISE tables: our own ISE for every paper cell, kept in a golden file."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

from bench.claims import check_claims
from bench.paper import paper_grid
from bench.runner import RunSpec
from bench.sweep import sweep

GOLDEN_PATH = Path(__file__).resolve().parents[1] / "tests" / "golden" / "paper_ise.json"
"""The golden file (in the source tree; regenerate with `python -m bench golden --update`)."""
RTOL = 1e-6
PLANTS = ("mujoco", "euler")


def from_rows(rows: list[dict]) -> dict[str, dict]:
    """Golden entries {label: {run_id, ise, overshoot_pct, status}} from result rows."""
    keys = ("run_id", "ise", "overshoot_pct", "status")
    return {r["label"]: {k: r[k] for k in keys} for r in rows}


def compute(specs: list[RunSpec], jobs: int = 1, progress: bool = False) -> dict[str, dict]:
    """Run the specs (in a temporary folder) and return their golden entries."""
    with tempfile.TemporaryDirectory() as tmp:
        rows = sweep(specs, Path(tmp), grid="golden", jobs=jobs, progress=progress)
    return from_rows(rows)


def claim_verdicts(entries: dict[str, dict]) -> dict[str, bool | None]:
    """The paper's claims evaluated on golden entries, per plant: {'plant:claim': reproduced?}."""
    by_id = {e["run_id"]: e for e in entries.values()}
    out = {}
    for plant in PLANTS:
        for c in check_claims(lambda cell: by_id.get(cell.spec.run_id()), plant):
            out[f"{plant}:{c.key}"] = c.holds
    return out


def read(path: Path = GOLDEN_PATH) -> dict[str, dict]:
    """The golden entries."""
    return json.loads(Path(path).read_text())["runs"]


def read_claims(path: Path = GOLDEN_PATH) -> dict[str, bool | None]:
    """The claim verdicts recorded with the golden entries."""
    return json.loads(Path(path).read_text())["claims"]


def write(entries: dict[str, dict], path: Path = GOLDEN_PATH) -> None:
    """Write the golden file (sorted, one entry per line block, readable in a diff)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "about": "Our own ISE (37) for every distinct run behind the paper's Tables 1-5, on the MuJoCo "
        "plant and on the paper's Euler plant, with the paper's claims evaluated on them. Regenerate with "
        "`python -m bench golden --update` and review the diff. Checked to "
        f"{RTOL:g} relative by tests/test_golden.py and `python -m bench golden`.",
        "claims": claim_verdicts(entries),
        "runs": {k: entries[k] for k in sorted(entries)},
    }
    path.write_text(json.dumps(doc, indent=1, sort_keys=False) + "\n")


def diff(ours: dict[str, dict], golden: dict[str, dict], rtol: float = RTOL) -> list[str]:
    """Readable lines for every run whose ISE moved by more than rtol (or appeared/vanished)."""
    lines = []
    for label in sorted(set(ours) | set(golden)):
        if label not in golden:
            lines.append(f"+ {label}: ISE {ours[label]['ise']:.10g} (not in the golden file)")
            continue
        if label not in ours:
            continue
        a, b = float(ours[label]["ise"]), float(golden[label]["ise"])
        same = (math.isnan(a) and math.isnan(b)) or (abs(a - b) <= rtol * max(abs(b), 1e-300))
        if not same or ours[label]["status"] != golden[label]["status"]:
            rel = (a - b) / b if b else math.inf
            lines.append(
                f"~ {label}: ISE {a:.10g} vs golden {b:.10g} ({rel:+.3e} relative); "
                f"status {ours[label]['status']} vs {golden[label]['status']}"
            )
    return lines


def diff_claims(ours: dict[str, dict], recorded: dict[str, bool | None]) -> list[str]:
    """Lines for every claim whose verdict differs from the recorded one."""
    now = claim_verdicts(ours)
    return [f"! claim {k}: now {now.get(k)}, recorded {v}" for k, v in recorded.items() if now.get(k) != v]


def paper_specs() -> list[RunSpec]:
    """The runs the golden file covers: the paper grid on both plants."""
    return [spec for plant in PLANTS for spec in paper_grid(plant)]
