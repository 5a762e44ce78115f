"""Tidy results: one typed row per run, the CSV file they stream into, and provenance."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import platform
import stat
import subprocess
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from bench.runner import RunResult, RunSpec
from models.errors import EddmError

COLUMNS: tuple[tuple[str, type], ...] = (
    ("run_id", str),
    ("label", str),
    ("algo", str),
    ("robot", str),
    ("n_joints", int),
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
    ("ise_joints", str),
    ("overshoot_pct", float),
    ("max_abs_error", float),
    ("max_abs_error_joints", str),
    ("saturation_fraction", float),
    ("control_tv_joints", str),
    ("fallbacks", int),
    ("iterations_mean", float),
    ("compute_us_median", float),
    ("compute_us_p99", float),
    ("compute_us_max", float),
    ("rt_margin", float),
    ("wall_s", float),
    ("deterministic", bool),
    ("config", str),
)
"""Column names and types of runs.csv: one row per run. Per-joint values are in the ``*_joints``
columns as ';'-separated numbers in joint order (repr, exact), so one schema holds arms of any
number of joints; ``max_abs_error`` is the largest over the joints [rad]. ``deterministic`` is
False for a run whose torques depend on this machine's timing (``--delay measured``, scenario
``delay_source = "measured"``): its results cannot be reproduced, and golden comparisons leave it
out (:func:`deterministic_rows`). Booleans are written ``True`` / ``False``."""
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
        "robot": sc.robot,
        "n_joints": sc.n_joints,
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
        "ise_joints": join_floats(m["ise_per_joint"]),
        "overshoot_pct": m["overshoot_pct"],
        "max_abs_error": max(m["max_abs_error"], default=math.nan),
        "max_abs_error_joints": join_floats(m["max_abs_error"]),
        "saturation_fraction": m["saturation_fraction"],
        "control_tv_joints": join_floats(m["control_tv"]),
        "fallbacks": m["fallbacks"],
        "iterations_mean": m["iterations_mean"],
        "compute_us_median": m["compute_us"]["median"],
        "compute_us_p99": m["compute_us"]["p99"],
        "compute_us_max": m["compute_us"]["max"],
        "rt_margin": m["compute_us"]["rt_margin"],
        "wall_s": result.wall_s,
        "deterministic": bool(sc.deterministic),
        "config": json.dumps(resolved, sort_keys=True),
    }


KEPT_METRICS = ("ise", "overshoot_pct", "max_abs_error", "saturation_fraction")
"""Columns a finished (not failed) run always has as finite numbers."""


def is_finished(row: dict[str, Any]) -> bool:
    """Whether a row read back records a finished simulation that ``--resume`` may keep.

    Its status must be one of :data:`bench.runner.STATUSES` other than ``failed`` (a row with an
    unknown status such as ``great`` was not written by this version's runner) and its metrics
    (:data:`KEPT_METRICS`) finite: a row that says ok with ISE NaN is not trusted, and runs again.
    """
    from bench.runner import STATUSES

    if row.get("status") not in STATUSES or row["status"] == "failed":
        return False
    values = [row.get(k) for k in KEPT_METRICS]
    return all(isinstance(v, float) and math.isfinite(v) for v in values)


def deterministic_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows whose results are reproducible bit for bit (``deterministic``): what a golden
    comparison may hold against recorded values. A run timed on this machine (``--delay
    measured``) is left out: another run of it gives other numbers, rightly."""
    return [r for r in rows if r["deterministic"]]


def join_floats(values) -> str:  # noqa: ANN001 - a sequence of numbers
    """Per-joint numbers as one field: 'a;b;...' with exact reprs."""
    return ";".join(repr(float(v)) for v in values)


def split_floats(text: str) -> list[float]:
    """The inverse of :func:`join_floats` ('' gives [])."""
    return [float(v) for v in text.split(";")] if text else []


def empty_row() -> dict[str, Any]:
    """A row of every column with its empty value: NaN, 0, True (deterministic) or ''."""
    return {name: _EMPTY[typ] for name, typ in COLUMNS}


_EMPTY: dict[type, Any] = {float: math.nan, int: 0, bool: True, str: ""}


def failed_row(spec: RunSpec, reason: str) -> dict[str, Any]:
    """The row of a run that could not even be simulated (its reason recorded)."""
    row = empty_row()
    sc = spec.scenario
    row.update(
        run_id=spec.run_id(),
        label=spec.label(),
        algo=spec.algo,
        robot=sc.robot,
        ref=sc.ref,
        dist=sc.dist,
        Tc=sc.Tc,
        delay=sc.delay,
        plant=sc.plant,
        status="failed",
        reason=reason,
        deterministic=bool(sc.deterministic),
        config=json.dumps(spec.resolved(), sort_keys=True),
    )
    return row


def _encode(value: Any, typ: type) -> str:
    if typ is float:
        return repr(float(value))  # repr round-trips exactly
    if typ is bool:
        if isinstance(value, str):  # as read back, or '' (the column's empty value, True)
            if value not in ("", "True", "False"):
                raise ValueError(f"not a boolean: {value!r}")
            return "False" if value == "False" else "True"
        return "True" if value else "False"
    return str(value)


def _decode(text: str, typ: type) -> Any:
    if typ is float:
        return float(text) if text != "" else math.nan
    if typ is int:
        return int(text) if text != "" else 0
    if typ is bool:
        if text not in ("True", "False"):
            raise ValueError(f"not True or False: {text!r}")
        return text == "True"
    return text


def _decodes(text: str, typ: type) -> bool:
    try:
        _decode(text, typ)
    except ValueError:
        return False
    return True


def _is_json(text: str) -> bool:
    try:
        json.loads(text)
    except ValueError:
        return False
    return True


class ResultsError(EddmError):
    """A runs.csv that cannot be read as results (not a file, not UTF-8 text, no header...)."""


MAX_RESULTS_BYTES = 1 << 30
"""A runs.csv larger than this is refused (the paper grid's is about 100 kB)."""


class ResultsFile:
    """runs.csv in an output folder, appended one row at a time (flushed, so nothing is lost)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def read(self) -> list[dict[str, Any]]:
        """All complete rows; rows that do not decode (a torn last line from an interrupted write,
        NUL bytes, a bad number) are left out. No file: no rows. A file that is not a runs.csv at
        all raises ResultsError (see :meth:`scan`)."""
        if not os.path.lexists(self.path):
            return []
        return self.scan()[0]

    def scan(self) -> tuple[list[dict[str, Any]], list[str]]:
        """The rows that decode, and one line per row that does not (``'line N: why'``).

        Raises ResultsError, with one line that names the file and the problem, when the file
        as a whole is unreadable: missing, not a regular file, not UTF-8 text, empty, a header
        without exactly the columns of this version (cut, corrupted or older), or a field over
        the csv module's limit (131072 characters).
        """
        path = self.path
        where = f"results: {path}"
        fix = "remove or repair it, or re-run the sweep into a new --out"
        try:
            st = path.stat()
        except FileNotFoundError:
            raise ResultsError(f"{where} does not exist") from None
        except OSError as exc:
            raise ResultsError(f"{where} cannot be read: {exc.strerror}") from None
        if stat.S_ISDIR(st.st_mode):
            raise ResultsError(f"{where} is a folder, not a file; {fix}")
        if not stat.S_ISREG(st.st_mode):
            raise ResultsError(f"{where} is not a regular file; {fix}")
        if st.st_size > MAX_RESULTS_BYTES:
            raise ResultsError(f"{where} is {st.st_size} bytes, too large for a runs.csv; {fix}")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ResultsError(f"{where} cannot be read: {exc.strerror}") from None
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise ResultsError(
                f"{where} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}): not a "
                f"runs.csv written by a sweep; {fix}"
            ) from None
        if not text.strip("\x00 \t\r\n"):
            raise ResultsError(f"{where} is empty (no header); {fix}")
        names = [c for c, _ in COLUMNS]
        types = dict(COLUMNS)
        reader = csv.reader(io.StringIO(text, newline=""))
        rows: list[dict[str, Any]] = []
        problems: list[str] = []
        try:
            header = next(reader)
            if "\x00" in "".join(header) or len(set(header)) != len(header) or set(header) != set(names):
                missing = [c for c in names if c not in header]
                extra = [c for c in header if c not in types]
                details = []
                if "\x00" in "".join(header):
                    details.append("NUL bytes")
                if missing:
                    details.append(f"missing {', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''}")
                if extra:
                    details.append(f"unexpected {', '.join(repr(c[:30]) for c in extra[:3])}")
                if len(set(header)) != len(header):
                    details.append("a column twice")
                raise ResultsError(
                    f"{where}: its header is not the {len(names)} columns of runs.csv "
                    f"({'; '.join(details)}): the file is cut, corrupted or from another version; {fix}"
                )
            records = []
            for fields in reader:
                if fields:  # blank lines carry nothing
                    records.append((reader.line_num, fields))
        except csv.Error as exc:
            raise ResultsError(
                f"{where} line {reader.line_num}: {exc}: the file is corrupted; {fix}"
            ) from None
        torn_last = not text.endswith("\n")
        for i, (line, fields) in enumerate(records):
            problem = ""
            if torn_last and i == len(records) - 1:
                problem = "torn: the file ends inside this row"
            elif any("\x00" in f for f in fields):
                problem = "NUL bytes (a torn or corrupted write)"
            elif len(fields) != len(header):
                problem = f"{len(fields)} fields, expected {len(header)} (a torn or corrupted row)"
            else:
                raw = dict(zip(header, fields, strict=True))
                try:
                    row = {name: _decode(raw[name], types[name]) for name in names}
                except ValueError:
                    bad = next(n for n in names if not _decodes(raw[n], types[n]))
                    kind = {int: "an int", bool: "True or False"}.get(types[bad], "a float")
                    problem = f"{bad}: {raw[bad][:40]!r} is not {kind}"
                else:
                    if not row["run_id"]:
                        problem = "no run_id"
                    elif not _is_json(row["config"]):
                        problem = "config is not valid JSON (a torn or corrupted row)"
                    else:
                        rows.append(row)
            if problem:
                problems.append(f"line {line}: {problem}")
        return rows, problems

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
