"""Study results in Parquet: the runs.csv schema plus the sampled values, streamed, resumable, compacted.

Layout of an output folder::

    OUT/provenance.json      study identity, versions, engine and workers, wall time
    OUT/study.toml           the study file as run
    OUT/parts/part-NNNNNN.jsonl     the journal of the part being filled: one JSON row per line
    OUT/parts/part-NNNNNN.parquet   rows as they finish, one file per flush (written atomically)
    OUT/runs.parquet         all rows, one per run, in study order (when the study is complete)

Each row is appended to the journal as it reaches the driver (one ``write``: a SIGKILL of the
driver loses none of them; fsync'd at least every ``JOURNAL_SYNC_SECONDS`` while rows come, for
a power cut), and buffered for the part file: a flush every ``ROWS_PER_PART`` rows or
``FLUSH_SECONDS`` writes the part to a temporary name, fsync's and renames it, then removes its
journal, so a part file is never torn. A journal left by a killed driver is turned into its part
file by ``--resume`` (a torn last line is dropped: that run is run again), and
:func:`read_table` reads it meanwhile. When every run has a row the parts
are compacted into ``runs.parquet`` (row groups of ``ROW_GROUP`` rows, in study order: the file
does not depend on the number of workers, except for the timing columns). Where a run has
several rows (a failed run re-run by ``--resume``), the last finished one is kept. The study's
TOML text, identity and criteria are in the Parquet schema metadata, so a results file alone is
enough to rebuild the summary and the leaderboard, and to replay any sample.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from bench.folder_lock import hold
from bench.results import COLUMNS, NONDETERMINISTIC
from bench.study.perturbations import NOMINAL_CLASS
from bench.study.spec import Study, parse_study
from models.errors import ConfigError

RUNS_FILE = "runs.parquet"
PARTS_DIR = "parts"
PROVENANCE_FILE = "provenance.json"
STUDY_FILE = "study.toml"
LOCK_FILE = ".study.lock"
ROWS_PER_PART = 2000
"""Rows per part file (at most)."""
FLUSH_SECONDS = 30.0  # [s]
"""Buffered rows are written as a part file at least this often (the journal holds them meanwhile)."""
JOURNAL_SYNC_SECONDS = 1.0  # [s]
"""The journal is fsync'd at least this often while rows come."""
ROW_GROUP = 10_000
"""Rows per row group of runs.parquet."""
RERUN_STATUSES = ("failed",)
"""Statuses that --resume runs again."""

STUDY_COLUMNS: tuple[tuple[str, type], ...] = (
    ("study", str),
    ("base_run_id", str),
    ("perturbation", str),
    ("sample", int),
    ("seed", int),
    ("magnitude", float),
    ("max_abs_error_settled", float),
)
"""Columns added to runs.csv's: the study, the unperturbed run's id (the nominal row of the same
controller has ``perturbation = 'nominal'``), the class, the sample index, the study seed, the
sample's magnitude in [0, 1] (:class:`bench.study.perturbations.Sample`) and the largest |e| over
the joints in the last ``criteria.settle_window`` [rad]. Then one float column per sampled value
(``kind.param`` or ``kind.param.K``), NaN where a row does not draw it."""
NONDETERMINISTIC_COLUMNS = NONDETERMINISTIC
"""Columns that measure this machine's speed; every other column is reproducible bit for bit."""


def _pa():  # noqa: ANN202 - the pyarrow module
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise ConfigError(
            'robust: studies write Parquet and need pyarrow; pip install -e ".[robust]"'
        ) from None
    return pyarrow


def columns(study: Study) -> tuple[tuple[str, type], ...]:
    """Every column of a study's rows with its Python type."""
    return COLUMNS + STUDY_COLUMNS + tuple((c, float) for c in study.sample_columns())


def schema(study: Study):  # noqa: ANN201 - a pyarrow.Schema
    """The Parquet schema of a study's rows, with the study in its metadata."""
    pa = _pa()
    types = {str: pa.string(), int: pa.int64(), float: pa.float64(), bool: pa.bool_()}
    meta = {
        "study_toml": study.text,
        "study_identity": study.identity(),
        "study_name": study.name,
        "criteria": json.dumps(
            {"settle_window": study.criteria.settle_window, "max_error": study.criteria.max_error}
        ),
    }
    return pa.schema([(name, types[typ]) for name, typ in columns(study)], metadata=meta)


def to_table(rows: list[dict[str, Any]], sch):  # noqa: ANN001, ANN201
    """Rows (dicts) as a pyarrow Table of ``sch``; a missing sampled value is NaN."""
    pa = _pa()
    arrays = []
    for f in sch:
        if pa.types.is_floating(f.type):
            arrays.append(pa.array([float(r.get(f.name, math.nan)) for r in rows], f.type))
        elif pa.types.is_integer(f.type):
            arrays.append(pa.array([int(r.get(f.name, 0)) for r in rows], f.type))
        elif pa.types.is_boolean(f.type):
            arrays.append(pa.array([bool(r.get(f.name, True)) for r in rows], f.type))
        else:
            arrays.append(pa.array([str(r.get(f.name, "")) for r in rows], f.type))
    return pa.Table.from_arrays(arrays, schema=sch)


def _write_atomic(table, path: Path, row_group: int = ROW_GROUP) -> None:  # noqa: ANN001
    import pyarrow.parquet as pq

    tmp = path.with_name(path.name + ".tmp")
    try:
        pq.write_table(table, tmp, row_group_size=row_group, compression="zstd")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk: no half-written part is left beside the good ones
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _part_files(out: Path) -> list[Path]:
    d = out / PARTS_DIR
    return sorted(d.glob("part-*.parquet")) if d.is_dir() else []


def _journal_files(out: Path) -> list[Path]:
    """Journals whose part file was not written (a journal beside its part file is left over)."""
    d = out / PARTS_DIR
    found = sorted(d.glob("part-*.jsonl")) if d.is_dir() else []
    return [j for j in found if not j.with_suffix(".parquet").exists()]


def _read_journal(path: Path) -> list[dict[str, Any]]:
    """The rows of a journal; a line that does not parse (torn by a kill) is dropped."""
    rows = []
    try:
        text = path.read_bytes().decode(errors="replace")
    except OSError as exc:
        raise ConfigError(f"results: cannot read {path}: {exc.strerror}") from None
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict) and "run_id" in row:
            rows.append(row)
    return rows


def _journal_schema(out: Path, files: list[Path]):  # noqa: ANN202 - a pyarrow.Schema
    """The schema of a folder's rows: its Parquet files', else built from its study.toml."""
    import pyarrow.parquet as pq

    if files:
        return pq.read_schema(files[0])
    try:
        return schema(parse_study((out / STUDY_FILE).read_text(), str(out / STUDY_FILE)))
    except OSError as exc:
        raise ConfigError(f"results: a journal in {out} without {STUDY_FILE}: {exc.strerror}") from None


def read_table(out: Path, columns_: list[str] | None = None):  # noqa: ANN201 - a pyarrow.Table
    """Every row of a study folder (runs.parquet, parts, journals), one per run (see the module docstring)."""
    pa = _pa()
    import pyarrow.parquet as pq

    out = Path(out)
    files = ([out / RUNS_FILE] if (out / RUNS_FILE).is_file() else []) + _part_files(out)
    journals = [(j, rows) for j in _journal_files(out) if (rows := _read_journal(j))]
    if not files and not journals:
        raise ConfigError(
            f"results: no {RUNS_FILE} or part files in {out}; run `python -m bench robust --study FILE` first"
        )
    tables = []
    for f in files:
        try:
            tables.append(pq.read_table(f, columns=columns_))
        except (OSError, pa.ArrowException) as exc:
            raise ConfigError(f"results: {f} cannot be read as Parquet: {exc}") from None
    if journals:
        sch = _journal_schema(out, files)
        for _, rows in journals:
            table = to_table(rows, sch)
            tables.append(table.select(columns_) if columns_ is not None else table)
    try:
        table = pa.concat_tables(tables, promote_options="default")
    except pa.ArrowException as exc:
        raise ConfigError(
            f"results: the files of {out} do not share one schema ({exc}); choose another --out"
        ) from None
    if not len(table) or "run_id" not in table.column_names:
        return table
    ids = table.column("run_id").to_pylist()
    statuses = table.column("status").to_pylist() if "status" in table.column_names else [""] * len(ids)
    chosen: dict[str, int] = {}
    for i, (rid, st) in enumerate(zip(ids, statuses, strict=True)):
        j = chosen.get(rid)
        if j is None or st not in RERUN_STATUSES or statuses[j] in RERUN_STATUSES:
            chosen[rid] = i
    if len(chosen) == len(ids):
        return table
    return table.take(sorted(chosen.values()))


def study_metadata(out: Path) -> dict[str, str]:
    """The schema metadata of a study folder's Parquet (study TOML text, identity, criteria)."""
    import pyarrow.parquet as pq

    out = Path(out)
    files = ([out / RUNS_FILE] if (out / RUNS_FILE).is_file() else []) + _part_files(out)
    for f in files:
        meta = pq.read_schema(f).metadata or {}
        if b"study_toml" in meta:
            return {k.decode(): v.decode() for k, v in meta.items()}
    raise ConfigError(f"results: no study metadata in the Parquet files of {out}")


def locked(out: Path) -> contextlib.AbstractContextManager[None]:
    """An exclusive lock on the folder: a second study into it gets a ConfigError at once."""
    return hold(out, LOCK_FILE, "study")


class StudyStore:
    """The rows of one study run into an output folder (buffered, flushed to part files)."""

    def __init__(
        self,
        out: Path,
        study: Study,
        rows_per_part: int = ROWS_PER_PART,
        flush_seconds: float = FLUSH_SECONDS,
    ):
        self.out = Path(out)
        self.study = study
        self.schema = schema(study)
        self.rows_per_part = rows_per_part
        self.flush_seconds = flush_seconds
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self._next_part = 0
        self._journal: int | None = None
        """The open journal of the part being filled (a file descriptor)."""
        self._last_sync = time.monotonic()

    def prepare(self, resume: bool) -> set[str]:
        """Check the folder and return the run ids already done (kept on resume; failed ones re-run).

        A folder of another study (another identity) is refused; so is one with results when
        ``resume`` is not given.
        """
        out = self.out
        prov = _read_json(out / PROVENANCE_FILE)
        has_rows = (out / RUNS_FILE).is_file() or bool(_part_files(out)) or bool(_journal_files(out))
        if prov is not None and prov.get("identity") != self.study.identity():
            raise ConfigError(
                f"out: {out} holds results of another study ({prov.get('study')!r}, "
                f"identity {prov.get('identity')}); "
                "choose another --out"
            )
        if has_rows and prov is None:
            raise ConfigError(f"out: {out} holds Parquet results without provenance; choose another --out")
        if has_rows and not resume:
            raise ConfigError(
                f"out: {out} already holds results of this study; add --resume or choose another --out"
            )
        done: set[str] = set()
        if has_rows:
            self._recover()
            table = read_table(out, ["run_id", "status"])
            for rid, st in zip(
                table.column("run_id").to_pylist(), table.column("status").to_pylist(), strict=True
            ):
                if st not in RERUN_STATUSES:
                    done.add(rid)
        parts = _part_files(out)
        self._next_part = int(parts[-1].stem.split("-")[1]) + 1 if parts else 0
        for tmp in (out / PARTS_DIR).glob("*.tmp") if (out / PARTS_DIR).is_dir() else ():
            tmp.unlink()
        (out / PARTS_DIR).mkdir(parents=True, exist_ok=True)
        (out / STUDY_FILE).write_text(self.study.text)
        return done

    def _recover(self) -> None:
        """Turn the journals a killed driver left into part files (and drop those already written)."""
        parts = self.out / PARTS_DIR
        for j in sorted(parts.glob("part-*.jsonl")):
            if not j.with_suffix(".parquet").exists() and (rows := _read_journal(j)):
                _write_atomic(to_table(rows, self.schema), j.with_suffix(".parquet"))
            j.unlink()

    def _journal_path(self) -> Path:
        return self.out / PARTS_DIR / f"part-{self._next_part:06d}.jsonl"

    def _log(self, rows: list[dict[str, Any]]) -> None:
        """Append rows to the journal, one JSON line each, in one write (fsync'd once a second)."""
        if not rows:
            return
        if self._journal is None:
            self._journal = os.open(self._journal_path(), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        lines = (json.dumps(r, allow_nan=True, separators=(",", ":"), default=_plain) for r in rows)
        data = "".join(line + "\n" for line in lines).encode()
        view = memoryview(data)
        while view:
            view = view[os.write(self._journal, view) :]
        if time.monotonic() - self._last_sync >= JOURNAL_SYNC_SECONDS:
            os.fsync(self._journal)
            self._last_sync = time.monotonic()

    def _close_journal(self, remove: bool) -> None:
        if self._journal is not None:
            os.close(self._journal)
            self._journal = None
        if remove:
            with contextlib.suppress(FileNotFoundError):
                self._journal_path().unlink()

    def add(self, rows: Iterable[dict[str, Any]]) -> None:
        """Journal and buffer finished rows; write a part file when the buffer is full or old."""
        rows = list(rows)
        self._buffer.extend(rows)
        self._log(rows)
        if (
            len(self._buffer) >= self.rows_per_part
            or time.monotonic() - self._last_flush >= self.flush_seconds
        ):
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one part file, then remove their journal."""
        self._last_flush = time.monotonic()
        if not self._buffer:
            self._close_journal(remove=True)
            return
        path = self.out / PARTS_DIR / f"part-{self._next_part:06d}.parquet"
        _write_atomic(to_table(self._buffer, self.schema), path)
        self._close_journal(remove=True)
        self._next_part += 1
        self._buffer = []

    def compact(self) -> Path:
        """Merge runs.parquet and every part into runs.parquet, one row per run, in study order."""
        pa = _pa()
        table = read_table(self.out)
        table = table.select([f.name for f in self.schema]).cast(self.schema)
        order = {rid: i for i, rid in enumerate(self.study.base_ids)}
        classes = {c: i for i, c in enumerate((NOMINAL_CLASS, *self.study.classes))}
        samples = table.column("sample").to_pylist()
        cls = table.column("perturbation").to_pylist()
        base = table.column("base_run_id").to_pylist()

        def rank(i: int) -> tuple[bool, int, int, int]:  # nominal rows first, then as Study.items
            c = classes.get(cls[i], len(classes))
            return (c > 0, samples[i], c, order.get(base[i], len(order)))

        ranked = sorted(range(len(table)), key=rank)
        table = table.take(pa.array(ranked, pa.int64()))
        _write_atomic(table, self.out / RUNS_FILE)
        for f in [*_part_files(self.out), *(self.out / PARTS_DIR).glob("part-*.jsonl")]:
            f.unlink()
        return self.out / RUNS_FILE


def _plain(value: Any) -> Any:
    """A NumPy scalar in a row as the Python value JSON can hold (floats round-trip exactly)."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"a row value of type {type(value).__name__} cannot be journalled")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def read_provenance(out: Path) -> dict[str, Any] | None:
    """provenance.json of a study folder, or None."""
    return _read_json(Path(out) / PROVENANCE_FILE)


def write_provenance(out: Path, doc: dict[str, Any]) -> None:
    """Write provenance.json atomically."""
    path = Path(out) / PROVENANCE_FILE
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
