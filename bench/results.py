"""Tidy results: one typed row per run, the CSV file they stream into, and provenance."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import platform
import subprocess
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from bench.runner import RunResult, RunSpec

COLUMNS: tuple[tuple[str, type], ...] = (
    ("run_id", str),
    ("label", str),
    ("algo", str),
    ("ref", str),
    ("dist", str),
    ("Tc", float),
    ("delay", int),
    ("plant", str),
    ("N", int),
    ("Nu", int),
    ("t_ref", str),
    ("status", str),
    ("reason", str),
    ("ise", float),
    ("ise_q1", float),
    ("ise_q2", float),
    ("overshoot_pct", float),
    ("max_abs_error_q1", float),
    ("max_abs_error_q2", float),
    ("saturation_fraction", float),
    ("control_tv_u1", float),
    ("control_tv_u2", float),
    ("fallbacks", int),
    ("iterations_mean", float),
    ("compute_us_median", float),
    ("compute_us_p99", float),
    ("compute_us_max", float),
    ("rt_margin", float),
    ("wall_s", float),
    ("config", str),
)
"""Column names and types of runs.csv."""
NONDETERMINISTIC = ("compute_us_median", "compute_us_p99", "compute_us_max", "rt_margin", "wall_s")
"""Columns that measure this machine's speed; every other column is bit-for-bit reproducible."""


def row_from_result(result: RunResult) -> dict[str, Any]:
    """The tidy row of one run."""
    spec = result.spec
    m = result.metrics
    resolved = spec.resolved()
    ctl = resolved["controller"]
    sc = spec.scenario
    return {
        "run_id": spec.run_id(),
        "label": spec.label(),
        "algo": spec.algo,
        "ref": sc.ref,
        "dist": sc.dist,
        "Tc": sc.Tc,
        "delay": sc.delay,
        "plant": sc.plant,
        "N": ctl.get("N", 0),
        "Nu": ctl.get("Nu", 0),
        "t_ref": "" if ctl.get("t_ref") is None else str(ctl.get("t_ref")),
        "status": result.status,
        "reason": result.reason,
        "ise": m["ise"],
        "ise_q1": m["ise_per_joint"][0],
        "ise_q2": m["ise_per_joint"][1],
        "overshoot_pct": m["overshoot_pct"],
        "max_abs_error_q1": m["max_abs_error"][0],
        "max_abs_error_q2": m["max_abs_error"][1],
        "saturation_fraction": m["saturation_fraction"],
        "control_tv_u1": m["control_tv"][0],
        "control_tv_u2": m["control_tv"][1],
        "fallbacks": m["fallbacks"],
        "iterations_mean": m["iterations_mean"],
        "compute_us_median": m["compute_us"]["median"],
        "compute_us_p99": m["compute_us"]["p99"],
        "compute_us_max": m["compute_us"]["max"],
        "rt_margin": m["compute_us"]["rt_margin"],
        "wall_s": result.wall_s,
        "config": json.dumps(resolved, sort_keys=True),
    }


def failed_row(spec: RunSpec, reason: str) -> dict[str, Any]:
    """The row of a run that could not even be simulated (its reason recorded)."""
    row: dict[str, Any] = {
        name: (math.nan if typ is float else 0 if typ is int else "") for name, typ in COLUMNS
    }
    sc = spec.scenario
    row.update(
        run_id=spec.run_id(),
        label=spec.label(),
        algo=spec.algo,
        ref=sc.ref,
        dist=sc.dist,
        Tc=sc.Tc,
        delay=sc.delay,
        plant=sc.plant,
        status="failed",
        reason=reason,
        config=json.dumps(spec.resolved(), sort_keys=True),
    )
    return row


def _encode(value: Any, typ: type) -> str:
    if typ is float:
        return repr(float(value))  # repr round-trips exactly
    return str(value)


def _decode(text: str, typ: type) -> Any:
    if typ is float:
        return float(text) if text != "" else math.nan
    if typ is int:
        return int(text) if text != "" else 0
    return text


class ResultsFile:
    """runs.csv in an output folder, appended one row at a time (flushed, so nothing is lost)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def read(self) -> list[dict[str, Any]]:
        """All complete rows (a torn last line from an interrupted write is ignored)."""
        if not self.path.exists():
            return []
        rows = []
        with self.path.open(newline="") as fh:
            for raw in csv.DictReader(fh):
                if None in raw.values() or set(raw) != {c for c, _ in COLUMNS}:
                    continue
                try:
                    rows.append({name: _decode(raw[name], typ) for name, typ in COLUMNS})
                except ValueError:
                    continue
        return rows

    def start(self, keep: list[dict[str, Any]]) -> None:
        """Rewrite the file with the header and the rows to keep."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([c for c, _ in COLUMNS])
            for row in keep:
                w.writerow([_encode(row[c], t) for c, t in COLUMNS])
        os.replace(tmp, self.path)

    def append(self, row: dict[str, Any]) -> None:
        """Append one row and flush it to disk."""
        with self.path.open("a", newline="") as fh:
            csv.writer(fh).writerow([_encode(row[c], t) for c, t in COLUMNS])
            fh.flush()
            os.fsync(fh.fileno())


def grid_hash(specs: list[RunSpec]) -> str:
    """A hash of the set of runs of a grid (order-independent)."""
    ids = sorted(s.run_id() for s in specs)
    return hashlib.sha256("\n".join(ids).encode()).hexdigest()[:16]


def _git_commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if out.returncode != 0:
            return "unknown"
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@dataclass(frozen=True)
class Provenance:
    """Where a set of results came from."""

    grid: str
    grid_hash: str
    n_runs: int
    commit: str
    versions: dict
    cpu: str
    cores: int
    python: str
    platform: str

    @staticmethod
    def collect(grid: str, specs: list[RunSpec]) -> Provenance:
        """Provenance of a sweep on this machine now."""
        versions = {}
        for pkg in ("eddm-bench", "mujoco", "numpy", "qpsolvers", "proxsuite", "rerun-sdk"):
            try:
                versions[pkg] = metadata.version(pkg)
            except metadata.PackageNotFoundError:
                versions[pkg] = "not installed"
        return Provenance(
            grid=grid,
            grid_hash=grid_hash(specs),
            n_runs=len(specs),
            commit=_git_commit(),
            versions=versions,
            cpu=_cpu(),
            cores=os.cpu_count() or 1,
            python=platform.python_version(),
            platform=platform.platform(),
        )

    def write(self, path: Path) -> None:
        """Write as JSON."""
        path.write_text(json.dumps(self.__dict__, indent=2, sort_keys=True) + "\n")

    @staticmethod
    def read(path: Path) -> Provenance | None:
        """Read from JSON, or None if absent or unreadable."""
        try:
            return Provenance(**json.loads(Path(path).read_text()))
        except (OSError, ValueError, TypeError):
            return None
