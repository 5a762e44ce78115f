"""The CI regression of the ISE tables: our own ISE for every paper cell, kept in a golden file."""

from __future__ import annotations

import json
import math
import tempfile
from collections import Counter
from pathlib import Path

from bench.paper.claims import check_claims
from bench.paper import paper_grid
from bench.results import ResultsFile, deterministic_rows
from bench.runner import RunSpec
from bench.sweep import RUNS_FILE, sweep
from models.errors import EddmError

GOLDEN_PATH = Path(__file__).resolve().parents[2] / "tests" / "golden" / "paper_ise.json"
"""The golden file (in the source tree; regenerate with `python -m bench golden --update`)."""
RTOL = 1e-9
"""Relative tolerance on every ISE: the project's reproducibility contract (the runs are deterministic;
this only absorbs libm differences between machines)."""
PLANTS = ("mujoco", "euler")


def from_rows(rows: list[dict]) -> dict[str, dict]:
    """Golden entries {label: {run_id, ise, overshoot_pct, status}} from result rows."""
    keys = ("run_id", "ise", "overshoot_pct", "status")
    return {r["label"]: {k: r[k] for k in keys} for r in rows}


def from_results(results: Path | list[Path]) -> tuple[dict[str, dict], list[str]]:
    """Golden entries of one or more results folders, and one line per problem row (unparsable or
    duplicated, also across folders: e.g. ``results/paper`` and ``results/paper-euler`` together).

    Rows that are not deterministic (``--delay measured``) are left out. Of a label given by several
    rows, the first is taken (and reported). Raises EddmError, one line,
    when there is nothing to read: no such folder, not a folder, no runs.csv, or a runs.csv that is
    not a results file at all (not UTF-8, empty, a cut header; see ResultsFile.scan).
    """
    folders = [Path(results)] if isinstance(results, (str, Path)) else [Path(r) for r in results]
    rows: list[dict] = []
    problems: list[str] = []
    for folder in folders:
        if not folder.exists():
            raise EddmError(f"results: {folder} does not exist; pass the --out folder of a sweep")
        if not folder.is_dir():
            raise EddmError(
                f"results: {folder} is not a folder; pass the --out folder of a sweep (it holds runs.csv)"
            )
        path = folder / RUNS_FILE
        if not path.exists():
            raise EddmError(
                f"results: no {RUNS_FILE} in {folder}; run `python -m bench sweep --out {folder}` first"
            )
        found, bad = ResultsFile(path).scan()
        rows += deterministic_rows(found)  # a measured-delay run is timed on this machine: never golden
        problems += [f"! unparsable row in {path}: {b}" for b in bad]
    counts = Counter(r["label"] for r in rows)
    where = " and ".join(str(f / RUNS_FILE) for f in folders)
    problems += [f"! duplicate: {label}: {n} rows in {where}" for label, n in sorted(counts.items()) if n > 1]
    first: list[dict] = []
    seen: set[str] = set()
    for r in rows:
        if r["label"] not in seen:
            seen.add(r["label"])
            first.append(r)
    return from_rows(first), problems


def check(
    ours: dict[str, dict],
    problems: tuple[str, ...] | list[str] = (),
    path: Path = GOLDEN_PATH,
    rtol: float = RTOL,
) -> list[str]:
    """Every problem, one line each: the given ones (unparsable, duplicated rows), each golden run
    missing, moved by more than rtol or of another status, each run not in the golden file, and,
    when every golden run is there once and readable, each claim whose verdict changed. An empty
    list means our results equal the golden file."""
    golden = read(path)
    lines = list(problems) + diff(ours, golden, rtol)
    if not problems and set(ours) == set(golden):
        lines += diff_claims(ours, read_claims(path))
    return lines


def compute(specs: list[RunSpec], jobs: int = 1, progress: bool = False) -> dict[str, dict]:
    """Run the specs (in a temporary folder) and return their golden entries."""
    with tempfile.TemporaryDirectory() as tmp:
        rows = sweep(specs, Path(tmp), grid="golden", jobs=jobs, progress=progress)
    return from_rows(rows)


def claim_verdicts(entries: dict[str, dict]) -> dict[str, bool | None]:
    """The paper's claims evaluated on golden entries, per plant: {'plant:claim': reproduced?}."""
    out = {}
    for plant in PLANTS:
        # Entries are keyed by the label of the first spec of each distinct run (run ids change with
        # the config schema, labels do not); cells reach them through today's run ids.
        by_id = {spec.run_id(): entries.get(spec.label()) for spec in paper_grid(plant)}
        for c in check_claims(lambda cell, by_id=by_id: by_id.get(cell.spec.run_id()), plant):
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
    """Readable lines for every run whose ISE moved by more than rtol, appeared (+) or is missing (-)."""
    lines = []
    for label in sorted(set(ours) | set(golden)):
        if label not in golden:
            lines.append(f"+ {label}: ISE {ours[label]['ise']:.10g} (not in the golden file)")
            continue
        if label not in ours:
            lines.append(f"- {label}: missing (in the golden file, not in the results)")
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
