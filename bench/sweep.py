"""Sweeps: many runs in worker processes, each row written as it finishes, resumable."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from bench.results import Provenance, ResultsFile, failed_row, grid_hash, row_from_result
from bench.runner import RunResult, RunSpec, run, validate
from models.errors import ConfigError

RUNS_FILE = "runs.csv"
PROVENANCE_FILE = "provenance.json"


def _work(spec: RunSpec, keep_result: bool) -> tuple[dict[str, Any], RunResult | None]:
    try:
        result = run(spec)
    except Exception as exc:  # recorded with its reason; the sweep goes on
        return failed_row(spec, f"{type(exc).__name__}: {exc}"), None
    return row_from_result(result), (result if keep_result else None)


def prepare_output(
    out: Path, grid: str, specs: list[RunSpec], resume: bool
) -> tuple[ResultsFile, list[dict]]:
    """Check the output folder and return the results file and the rows to keep.

    A folder holding results of a different grid is refused (ConfigError) before anything is
    written. With ``resume`` the finished rows of this grid are kept (failed ones are re-run).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a folder; choose another --out")
    prov = Provenance.read(out / PROVENANCE_FILE)
    results = ResultsFile(out / RUNS_FILE)
    wanted = grid_hash(specs)
    if prov is not None and prov.grid_hash != wanted:
        raise ConfigError(
            f"out: {out} holds results of a different grid ({prov.grid!r}, {prov.n_runs} runs); "
            "choose another --out or remove that folder"
        )
    if prov is None and results.path.exists() and results.read():
        raise ConfigError(f"out: {out} holds results without provenance; choose another --out")
    ids = {s.run_id() for s in specs}
    keep = [r for r in results.read() if r["run_id"] in ids and r["status"] == "ok"] if resume else []
    return results, keep


def sweep(
    specs: list[RunSpec],
    out: Path,
    grid: str = "custom",
    jobs: int = 1,
    resume: bool = False,
    progress: bool = True,
    on_result: Callable[[RunResult], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every spec (deduplicated), streaming rows to ``out/runs.csv``; returns all rows.

    Every spec is validated before the output folder is touched. ``jobs`` worker processes run
    in parallel; rows do not depend on ``jobs``. ``on_result`` receives each finished run's
    full result in this process (e.g. for Rerun logging).
    """
    if jobs < 1:
        raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
    unique: dict[str, RunSpec] = {}
    for spec in specs:
        validate(spec)
        unique.setdefault(spec.run_id(), spec)
    specs = list(unique.values())
    results, keep = prepare_output(Path(out), grid, specs, resume)
    Path(out).mkdir(parents=True, exist_ok=True)
    Provenance.collect(grid, specs).write(Path(out) / PROVENANCE_FILE)
    results.start(keep)
    done = {r["run_id"] for r in keep}
    todo = [s for s in specs if s.run_id() not in done]
    rows = list(keep)
    bar = _Progress(len(specs), len(keep), enabled=progress)
    keep_result = on_result is not None

    def finish(row: dict[str, Any], result: RunResult | None) -> None:
        results.append(row)
        rows.append(row)
        if result is not None and on_result is not None:
            on_result(result)
        bar.update(row)

    if jobs == 1 or len(todo) <= 1:
        for spec in todo:
            finish(*_work(spec, keep_result))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_work, s, keep_result): s for s in todo}
            try:
                for fut in as_completed(futures):
                    try:
                        row, result = fut.result()
                    except Exception as exc:  # a worker that died
                        row, result = failed_row(futures[fut], f"worker failed: {exc}"), None
                    finish(row, result)
            except KeyboardInterrupt:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    bar.close()
    order = {s.run_id(): i for i, s in enumerate(specs)}
    rows.sort(key=lambda r: order.get(r["run_id"], len(order)))
    return rows


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, done, enabled and total > 0
        self.t0 = time.perf_counter()
        self.failed = 0
        self.tty = sys.stderr.isatty()
        self.next_line = 0.1

    def update(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.failed += row["status"] != "ok"
        if not self.enabled:
            return
        width = 24
        filled = int(width * self.done / self.total)
        elapsed = time.perf_counter() - self.t0
        fail = f" {self.failed} failed" if self.failed else ""
        if not self.tty:  # a log file: one line per tenth of the sweep
            if self.done / self.total >= self.next_line - 1e-12 or self.done == self.total:
                sys.stderr.write(f"{self.done}/{self.total} runs, {elapsed:.0f} s{fail}\n")
                self.next_line = (int(self.done / self.total * 10) + 1) / 10
            return
        label = row["label"][:60]
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
            f"{elapsed:5.0f}s{fail}  {label:<60}"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()
