"""The CI regression of the ISE tables: our own ISE for every paper cell, kept in a golden file."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

from bench.paper import paper_grid
from bench.paper.claims import check_claims
from bench.results import ResultsFile, deterministic_rows
from bench.runner import RunSpec
from bench.sweep import RUNS_FILE, sweep
from models.errors import EddmError

SOURCE_ROOT = Path(__file__).resolve().parents[2]
"""The folder holding this copy of the packages models, controllers and bench."""
GOLDEN_PATH = SOURCE_ROOT / "tests" / "golden" / "paper_ise.json"
"""The golden file (in the source tree; regenerate with `python -m bench golden --update`)."""
RTOL = 1e-9
"""The smallest relative tolerance of a golden ISE. Every run is bit-for-bit repeatable on one machine;
across machines each run keeps the tolerance stored with it (``rtol``), measured by ``--update``."""
SPREAD_FACTOR = 10.0
"""A run's stored tolerance is ``max(RTOL, SPREAD_FACTOR x the largest relative spread)`` of its ISE
over the numeric environments of :data:`ENVIRONMENTS`."""
ENVIRONMENTS: tuple[tuple[str, dict[str, str]], ...] = (
    ("openblas-haswell", {"OPENBLAS_CORETYPE": "Haswell"}),
    ("openblas-prescott", {"OPENBLAS_CORETYPE": "Prescott"}),
    ("numba-generic", {"NUMBA_CPU_NAME": "generic"}),
    ("libm-without-fma", {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"}),
    (
        "all-of-these",
        {
            "OPENBLAS_CORETYPE": "Haswell",
            "NUMBA_CPU_NAME": "generic",
            "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA",
        },
    ),
)
"""Numeric environments that change the last bits here as another CPU would: OpenBLAS's kernels of
other cores, numba's generic x86-64 target, and glibc's libm without its FMA variants (a CPU without
FMA). ``golden --update`` reruns the grid under each; ``.ci/run`` checks under the last one too."""
PLANTS = ("mujoco", "euler")


def tolerance(entry: dict) -> float:
    """The relative tolerance of one golden entry (RTOL for entries written before tolerances were stored)."""
    return float(entry.get("rtol", RTOL))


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
) -> list[str]:
    """Every problem, one line each: the given ones (unparsable, duplicated rows), each golden run
    missing, moved by more than its stored tolerance or of another status, each run not in the golden
    file, and, when every golden run is there once and readable, each claim whose verdict changed. An
    empty list means our results equal the golden file."""
    golden = read(path)
    lines = list(problems) + diff(ours, golden)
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


def write(entries: dict[str, dict], path: Path = GOLDEN_PATH, environments: tuple[str, ...] = ()) -> None:
    """Write the golden file (sorted, one entry per line block, readable in a diff); ``environments``
    names the numeric environments the entries' tolerances were measured in."""
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "about": "Our own ISE (37) for every distinct run behind the paper's Tables 1-5, on the MuJoCo "
        "plant and on the paper's Euler plant, with the paper's claims evaluated on them. Regenerate with "
        "`python -m bench golden --update` and review the diff. Each run is checked to its own relative "
        f"tolerance rtol = max({RTOL:g}, {SPREAD_FACTOR:g} x the spread of its ISE over the numeric "
        "environments listed here) by tests/test_golden.py and `python -m bench golden`.",
        "environments": list(environments),
        "claims": claim_verdicts(entries),
        "runs": {k: entries[k] for k in sorted(entries)},
    }
    path.write_text(json.dumps(doc, indent=1, sort_keys=False) + "\n")


def rerun_in(env: dict[str, str], jobs: int = 2) -> dict[str, dict]:
    """The golden entries of the paper grid on both plants, computed in a fresh interpreter with the
    variables ``env`` added to this process's environment (``python -m bench sweep`` twice)."""
    from bench.paper import PAPER_PLANTS

    grid_of = {plant: name for name, plant in PAPER_PLANTS.items()}
    with tempfile.TemporaryDirectory() as tmp:
        folders = []
        for plant in PLANTS:
            out = Path(tmp) / plant
            cmd = [sys.executable, "-m", "bench", "sweep", "--grid", grid_of[plant], "--out", str(out),
                   "--jobs", str(jobs), "--quiet", "--allow-failures"]  # fmt: skip
            # The same source as this process's (a checkout's, not another installed copy).
            path = os.pathsep.join(p for p in (str(SOURCE_ROOT), os.environ.get("PYTHONPATH", "")) if p)
            done = subprocess.run(cmd, env={**os.environ, **env, "PYTHONPATH": path}, capture_output=True, text=True)
            if done.returncode != 0:
                tail = " ".join((done.stderr or done.stdout).split()[-40:])
                raise EddmError(f"golden: the sweep under {env} exited {done.returncode}: {tail}")
            folders.append(out)
        entries, problems = from_results(folders)
    if problems:
        raise EddmError(f"golden: the sweep under {env} gave unreadable rows: {problems[0]}")
    return entries


def with_tolerances(
    entries: dict[str, dict], others: dict[str, dict[str, dict]]
) -> tuple[dict[str, dict], list[str]]:
    """``entries`` with each run's ``rtol`` measured from its ISE in the other environments ``others``
    ({name: entries}), and one line per problem: a run missing or of another status there, or a claim
    whose verdict differs (a verdict must not depend on the machine)."""
    problems: list[str] = []
    out = {}
    verdicts = claim_verdicts(entries)
    for name, theirs in others.items():
        problems += [f"! {name}: claim {k} is {v} there, {verdicts[k]} here"
                     for k, v in claim_verdicts(theirs).items() if v != verdicts.get(k)]  # fmt: skip
    for label, entry in entries.items():
        base = float(entry["ise"])
        spread = 0.0
        for name, theirs in others.items():
            other = theirs.get(label)
            if other is None:
                problems.append(f"! {name}: {label} is missing")
                continue
            if other["status"] != entry["status"]:
                problems.append(f"! {name}: {label} is {other['status']} there, {entry['status']} here")
            a = float(other["ise"])
            if math.isfinite(a) and math.isfinite(base) and base != 0.0:
                spread = max(spread, abs(a - base) / abs(base))
            elif not (a == base or (math.isnan(a) and math.isnan(base))):
                spread = math.inf
        out[label] = {**entry, "rtol": float(f"{max(RTOL, SPREAD_FACTOR * spread):.3g}")}
    return out, problems


def diff(ours: dict[str, dict], golden: dict[str, dict], rtol: float | None = None) -> list[str]:
    """Readable lines for every run whose ISE moved by more than its tolerance (``rtol``, else the one
    stored with it), appeared (+) or is missing (-)."""
    lines = []
    for label in sorted(set(ours) | set(golden)):
        if label not in golden:
            lines.append(f"+ {label}: ISE {ours[label]['ise']:.10g} (not in the golden file)")
            continue
        if label not in ours:
            lines.append(f"- {label}: missing (in the golden file, not in the results)")
            continue
        a, b = float(ours[label]["ise"]), float(golden[label]["ise"])
        tol = tolerance(golden[label]) if rtol is None else rtol
        same = (math.isnan(a) and math.isnan(b)) or (abs(a - b) <= tol * max(abs(b), 1e-300))
        if not same or ours[label]["status"] != golden[label]["status"]:
            rel = (a - b) / b if b else math.inf
            lines.append(
                f"~ {label}: ISE {a:.10g} vs golden {b:.10g} ({rel:+.3e} relative, tolerance {tol:.3g}); "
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
