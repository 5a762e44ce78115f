"""The driver of a study: lazy batches, an engine, rows streamed to Parquet, progress and the summary.

:func:`run_study` never holds the study's runs in memory: items come from
:meth:`bench.study.spec.Study.items` one at a time and are grouped by :class:`Batcher` into
tasks of about ``task_seconds`` of work (per controller, from the measured time of its runs),
which the engine pulls only as it has room. A 10^5-run study starts its first run as soon as
the engine's workers are up.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from bench.study.loop import failed_item_row
from bench.study.perturbations import NOMINAL_CLASS
from bench.study.spec import Item, Study
from bench.study.store import StudyStore, locked, read_provenance, read_table, write_provenance
from bench.study.tasks import Task, expected_versions
from models.errors import ConfigError

TASK_SECONDS = 5.0  # [s]
"""Work per task aimed at (the issue's 5-10 s: long enough to hide the engine's per-task cost)."""
FIRST_GUESS = 0.5  # [s]
"""Time per run assumed for a controller until one of its runs has finished."""
MAX_TASK_RUNS = 1000
"""Most runs in one task."""


class Batcher:
    """Groups a study's items into tasks of about ``task_seconds``, one (spec, class) per task."""

    def __init__(
        self,
        study: Study,
        done: set[str],
        task_seconds: float = TASK_SECONDS,
        expected: tuple[tuple[str, str], ...] | None = None,
    ) -> None:
        self.study = study
        self.done = done
        self.task_seconds = task_seconds
        self.seconds: dict[int, float] = {}
        """Measured wall time per run of each base spec [s] (moving average)."""
        self._base_of = {rid: i for i, rid in enumerate(study.base_ids)}
        self.expected = expected_versions() if expected is None else expected
        """The versions every task checks on its worker (the engine's)."""
        self.generated = 0
        """Items handed out so far."""
        self.exhausted = False

    def size(self, base: int) -> int:
        """Runs per task for this base spec now."""
        per_run = self.seconds.get(base, FIRST_GUESS)
        return max(1, min(MAX_TASK_RUNS, int(self.task_seconds / max(per_run, 1e-6))))

    def learn(self, rows: list[dict[str, Any]]) -> None:
        """Update the time per run from finished rows."""
        for row in rows:
            b = self._base_of.get(row.get("base_run_id", ""))
            wall = row.get("wall_s", math.nan)
            if b is None or not (isinstance(wall, float) and math.isfinite(wall) and wall > 0):
                continue
            old = self.seconds.get(b)
            self.seconds[b] = wall if old is None else 0.8 * old + 0.2 * wall

    def __iter__(self) -> Iterator[Task]:
        number = 0
        pending: dict[tuple[int, str], list[Item]] = {}
        for item in self.study.items(self.done):
            self.generated += 1
            key = (item.base, item.cls)
            group = pending.setdefault(key, [])
            group.append(item)
            if item.cls == NOMINAL_CLASS or len(group) >= self.size(item.base):
                del pending[key]
                yield Task(self.study, tuple(group), self.expected, number)
                number += 1
        for group in pending.values():
            yield Task(self.study, tuple(group), self.expected, number)
            number += 1
        self.exhausted = True


class Progress:
    """Progress on stderr: a bar redrawn in place on a terminal, else a line every few seconds."""

    def __init__(
        self, total: int, done: int, enabled: bool = True, interval: float = 5.0, stream: TextIO | None = None
    ) -> None:
        self.total, self.done = total, done
        self.enabled = enabled
        self.interval = interval
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.start_done = done
        self.counts: Counter[str] = Counter()
        self._last = 0.0

    def note(self, text: str) -> None:
        """A line of its own (a worker died, a retry)."""
        if self.enabled:
            self.stream.write(("\n" if self.tty else "") + text + "\n")
            self.stream.flush()

    def update(self, rows: list[dict[str, Any]]) -> None:
        """Count finished rows; redraw when due."""
        self.done += len(rows)
        self.counts.update(r["status"] for r in rows)
        now = time.monotonic()
        if self.enabled and (
            now - self._last >= (0.2 if self.tty else self.interval) or self.done >= self.total
        ):
            self._last = now
            self._draw()

    def line(self) -> str:
        """The progress text: runs done, rate, ETA and failures by status."""
        elapsed = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 else 0.0
        left = max(0, self.total - self.done)
        eta = _duration(left / rate) if rate > 0 else "?"
        bad = ", ".join(f"{self.counts[s]} {s}" for s in ("unstable", "failed") if self.counts[s])
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"{self.done}/{self.total} runs ({pct:.1f} %), {rate:.1f} runs/s, elapsed {_duration(elapsed)}, "
            f"ETA {eta}{', ' + bad if bad else ''}"
        )

    def _draw(self) -> None:
        if self.tty:
            width = 20
            filled = int(width * self.done / self.total) if self.total else width
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.line()}\033[K")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line on a terminal."""
        if self.enabled and self.tty:
            self._draw()
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


@dataclass
class Outcome:
    """What a study run did."""

    out: Path
    complete: bool
    runs_this_session: int
    wall_s: float
    counts: dict[str, int] = field(default_factory=dict)
    summary: list[dict[str, Any]] = field(default_factory=list)

    @property
    def rate(self) -> float:
        """Rows per second in this session."""
        return self.runs_this_session / self.wall_s if self.wall_s > 0 else 0.0


def run_study(
    study: Study,
    out: Path,
    engine,  # noqa: ANN001 - a PoolEngine or DaskEngine
    resume: bool = False,
    progress: bool = True,
    task_seconds: float = TASK_SECONDS,
    stream: TextIO | None = None,
    rows_per_part: int | None = None,
) -> Outcome:
    """Run a study into ``out`` with ``engine`` (started and closed here) and return its outcome.

    Rows stream to Parquet as tasks finish; on SIGINT/SIGTERM (KeyboardInterrupt) every finished
    row is flushed before the exception propagates, and ``resume=True`` continues from there.
    When the study is complete the parts are compacted into ``runs.parquet`` and the summary
    is written to ``summary.json``.
    """
    from bench.results import Provenance
    from bench.study.summary import summarize, write_summary

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a folder; choose another --out")
    t0 = time.monotonic()
    session: dict[str, Any] = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    try:  # the engine first: a cluster that cannot be reached leaves no folder behind
        session.update(engine.start())
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        engine.close()
        raise ConfigError(f"out: cannot create {out}: {exc.strerror}; choose another --out") from None
    except BaseException:
        engine.close()
        raise
    with contextlib.closing(engine), locked(out):  # the engine also closes if the folder is refused
        store = StudyStore(out, study) if rows_per_part is None else StudyStore(out, study, rows_per_part)
        done = store.prepare(resume)
        batcher = Batcher(study, done, task_seconds, getattr(engine, "expected", None))
        in_study = study.n_runs - sum(1 for _ in study.items(done)) if done else 0
        bar = Progress(study.n_runs, in_study, enabled=progress, stream=stream)
        counts: Counter[str] = Counter()
        base = Provenance.collect(study.name, list(study.bases)).__dict__
        previous = read_provenance(out) or {}
        prov: dict[str, Any] = {
            **base,
            "study": study.name,
            "source": study.source,
            "identity": study.identity(),
            "samples": study.samples,
            "seed": study.seed,
            "classes": list(study.classes),
            "n_runs": study.n_runs,
            "sessions": previous.get("sessions", []),
        }
        prov.pop("grid", None)
        prov.pop("grid_hash", None)
        complete = False
        try:
            prov["sessions"] = [*prov["sessions"], session]
            write_provenance(out, prov)

            def record(rows: list[dict[str, Any]]) -> None:
                store.add(rows)
                batcher.learn(rows)
                counts.update(r["status"] for r in rows)
                bar.update(rows)

            def on_rows(task: Task, rows: list[dict[str, Any]]) -> None:
                record(rows)

            def on_lost(task: Task, reason: str) -> None:
                bar.note(f"{len(task.items)} runs recorded as failed: {reason}")
                record([failed_item_row(study, item, reason) for item in task.items])

            engine.run(iter(batcher), on_rows, on_lost, bar.note)
            complete = batcher.exhausted
        finally:
            store.flush()
            bar.close()
            engine.close()
            wall = time.monotonic() - t0
            new = sum(counts.values())
            session.update(
                wall_s=round(wall, 3),
                runs=new,
                rows_per_s=round(new / wall, 3) if wall > 0 else None,
                complete=complete,
            )
            if "engine" in session:
                write_provenance(out, prov)
        if complete:
            store.compact()
    order = (study.classes, tuple(dict.fromkeys(s.algo for s in study.bases)))
    summary = summarize(read_table(out), study.criteria, study.samples, order) if complete else []
    if complete:
        write_summary(out, summary)
    return Outcome(out, complete, sum(counts.values()), time.monotonic() - t0, dict(counts), summary)
