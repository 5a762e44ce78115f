"""Sweeps: many runs in worker processes, each row written as it finishes, resumable.

Robustness contract (tests/test_sweep_hardening.py, tests/test_workers.py):

- Every run executes in a worker process (:class:`bench.workers.Supervisor`), also with
  ``jobs=1`` and for a single run: a controller that crashes, hangs or is stopped costs its own
  run only.
- Rows are written (and fsync'd) by this process only, one as each run finishes; a sweep stopped
  in any way resumes (``resume=True``) to exactly the rows of an uninterrupted one.
- SIGINT (Ctrl-C) and SIGTERM stop the workers at once (they are killed: they hold no state that
  is not already in runs.csv), keep every row a worker had finished and raise
  :class:`SweepInterrupted`. Workers ignore SIGINT themselves, so a Ctrl-C sent to the whole
  process group does not tear a run mid-way in a worker.
- Workers exit when this process dies, even by SIGKILL (:func:`bench.workers.die_with_parent`).
- A worker that dies (OOM kill, segfault, abort) is replaced and its run given to a new worker; a
  run that kills its worker twice is recorded as failed ("worker crashed twice: ...").
- A run over its time limit (``run_timeout``; default :func:`bench.workers.default_timeout`) or
  whose worker shows no sign of life (stopped) is recorded as failed ("timed out ..."), its
  worker killed and replaced; the sweep goes on.
- One sweep at a time per output folder: an exclusive ``flock`` on ``out/.sweep.lock``.

Workers are forked from this process where that is safe (Linux, and no other thread runs here):
they start in milliseconds with everything already imported (MuJoCo, numba, the controllers;
a spawned worker spends about a second importing them, most of a short sweep's wall time), and
they see every controller registered here. Elsewhere they are spawned, fresh interpreters that
know the controllers of the ``eddm_bench.controllers`` entry-point group only. Rows are the same
either way (:func:`bench.workers.start_method`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import numbers
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from bench.folder_lock import hold, unwritable
from bench.results import (
    Provenance,
    ResultsError,
    ResultsFile,
    empty_row,
    failed_row,
    grid_hash,
    is_finished,
    row_from_result,
)
from bench.runner import RunResult, RunSpec, run, validate
from bench.workers import Event, Job, Supervisor, check_run_timeout, default_timeout
from bench.workers import expected_cost as expected_cost
from models.errors import ConfigError

RUNS_FILE = "runs.csv"
PROVENANCE_FILE = "provenance.json"
LOCK_FILE = ".sweep.lock"
"""Held (flock) by the sweep writing into a folder; holds that sweep's pid."""
BAD_STATUSES = ("failed", "unstable", "unchecked")
"""Row statuses that count as bad: `python -m bench sweep` exits with code 3 if any row has one
(an unchecked run is not known to track: it ends too soon after its last move to be checked)."""
RERUN_STATUSES = ("failed",)
"""Row statuses that ``resume`` runs again, as are rows of an unknown status or with non-finite
metrics (:func:`bench.results.is_finished`); every other row is a finished simulation and kept."""
MAX_CRASHES = 2
"""A run whose worker process dies this many times is recorded as failed."""
ENTRY_POINT_GROUP = "eddm_bench.controllers"
"""Where worker processes find controllers that are not the paper's (see controllers.registry)."""

RunFn = Callable[[RunSpec], RunResult]


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by SIGINT or SIGTERM; every finished row is in runs.csv (resume it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        """The signal that stopped the sweep (exit with 128 + signum)."""


# -- one run, in whichever process ---------------------------------------------------------------


def _attempt(
    spec: RunSpec, keep_result: bool, run_fn: RunFn | None, ident: tuple[str, str] | None
) -> tuple[str, Any, RunResult | None]:
    """One run: ('row', row, result or None) or ('failed', reason, None). Never raises an Exception.

    ``ident`` (run id and label computed in the parent) is given in worker processes: a spec the
    worker cannot resolve as the parent did (a controller registered in the parent only) is
    a failed run with that reason, not an exception.
    """
    try:
        if ident is not None:
            problem = _identity_problem(spec, ident)
            if problem:
                return "failed", problem, None
        result = (run_fn or run)(spec)
        row = row_from_result(result)
    except Exception as exc:  # recorded with its reason; the sweep goes on
        return "failed", f"{type(exc).__name__}: {exc}", None
    return "row", row, (result if keep_result else None)


def _identity_problem(spec: RunSpec, ident: tuple[str, str]) -> str:
    """Why this process cannot run the spec the parent validated ('' if it can)."""
    try:
        here = spec.run_id()
    except Exception as exc:
        if not _known_algorithm(spec.algo, exc):
            return (
                f"unknown algorithm in the worker process: register it through the {ENTRY_POINT_GROUP} "
                f"entry-point group (controllers registered in the driver script are seen by forked worker "
                f"processes only, not by spawned ones); {type(exc).__name__}: {exc}"
            )
        return f"the worker process cannot resolve this run: {type(exc).__name__}: {exc}"
    if here != ident[0]:
        return (
            f"the worker process resolves this run to run id {here}, the parent to {ident[0]}: the "
            f"controller registered in the driver script differs from the one the {ENTRY_POINT_GROUP} "
            "entry-point group gives"
        )
    return ""


def _known_algorithm(algo: str, exc: Exception) -> bool:
    try:
        from controllers.registry import algorithms

        return algo in algorithms()
    except Exception:
        return "unknown algorithm" not in str(exc)


def _failed_row(spec: RunSpec, reason: str, ident: tuple[str, str] | None = None) -> dict[str, Any]:
    """failed_row, or a minimal failed row when even the spec cannot be resolved here."""
    try:
        return failed_row(spec, reason)
    except Exception as exc:
        row = empty_row()
        if ident is None:
            with contextlib.suppress(Exception):
                ident = (hashlib.sha256(repr(spec).encode()).hexdigest()[:12], spec.label())
        run_id, label = ident or ("unresolved", repr(spec))
        sc = getattr(spec, "scenario", None)
        for name in ("ref", "dist", "Tc", "delay", "plant", "deterministic"):
            if sc is not None and name in row and hasattr(sc, name):
                row[name] = getattr(sc, name)
        row.update(
            run_id=run_id,
            label=label,
            algo=str(getattr(spec, "algo", "")),
            status="failed",
            reason=reason,
            config=json.dumps({"algo": str(getattr(spec, "algo", "")), "unresolved": str(exc)}),
        )
        return row


def _work(
    spec: RunSpec, keep_result: bool, run_fn: RunFn | None = None, ident: tuple[str, str] | None = None
) -> tuple[dict[str, Any], RunResult | None]:
    """One run in this process: (row, result or None); a failure is a failed row, never an exception."""
    kind, payload, result = _attempt(spec, keep_result, run_fn, ident)
    if kind == "row":
        return payload, result
    return _failed_row(spec, payload, ident), None


def _dask_work(spec: RunSpec, ident: tuple[str, str]) -> dict[str, Any]:
    """One run on a Dask worker: its row (a failure is a failed row, never an exception)."""
    return _work(spec, False, None, ident)[0]


def _run_dask(
    tasks: list[tuple[RunSpec, tuple[str, str]]],
    engine: Any,
    record: Callable[[dict[str, Any], RunResult | None], None],
    stop: Any,
) -> None:
    """Run every task on a started :class:`bench.study.dask_engine.DaskEngine`; rows are recorded here.

    A task whose worker died through the cluster's retries (KilledWorker) is a failed row with the reason.
    """

    def done(task: tuple[RunSpec, tuple[str, str]], status: str, value: Any) -> None:
        spec, ident = task
        if status == "finished":
            record(value, None)
        else:
            record(_failed_row(spec, f"its Dask task failed: {type(value).__name__}: {value}", ident), None)
        stop.check()

    engine.map_unordered(_dask_work, tasks, lambda t: f"sweep-{t[1][0]}", done, per_thread=4)


# -- worker processes ------------------------------------------------------------------------------


def _in_worker(run_fn: RunFn | None, payload: tuple) -> tuple[tuple[str, Any, RunResult | None]]:
    """What a sweep worker does with a job: one run, as :func:`_attempt` gives it (its one output)."""
    spec, keep_result, ident = payload
    return (_attempt(spec, keep_result, run_fn, ident),)


def _without_result(output: tuple, exc: Exception) -> tuple:
    """A worker's output whose result does not pickle: the row alone still tells the story."""
    kind, payload, _ = output
    if kind == "row":
        return kind, payload, None
    return "failed", f"the result could not be sent to the parent: {type(exc).__name__}: {exc}", None


def _run_pool(
    tasks: list[tuple[RunSpec, tuple[str, str]]],
    jobs: int,
    run_fn: RunFn | None,
    keep_result: bool,
    record: Callable[[dict[str, Any], RunResult | None], None],
    stop: _StopSignals,
    note: Callable[[str], None],
    run_timeout: float | None = None,
) -> None:
    """Run tasks in ``jobs`` worker processes, calling ``record(row, result)`` as each finishes.

    The longest tasks (:func:`expected_cost`) are handed out first, so that the workers finish
    together instead of one waiting on a long last run. Each run has ``run_timeout`` seconds
    (default :func:`bench.workers.default_timeout` of its spec).
    """
    costs = [expected_cost(spec) for spec, _ in tasks]
    order = sorted(range(len(tasks)), key=lambda i: -costs[i])  # stable: ties keep grid order
    crashes = [0] * len(tasks)

    def handle(event: Event) -> list[Job]:
        index = event.job.key
        spec, ident = tasks[index]
        if event.kind == "output":
            kind, payload, result = event.value
            if kind == "row":
                record(payload, result)
            else:
                record(_failed_row(spec, payload, ident), None)
            return []
        if event.kind == "died":
            crashes[index] += 1
            if crashes[index] < MAX_CRASHES:
                note(f"worker process died ({event.reason}) running {ident[1]}; retrying it in a new worker")
                return [event.job]
            reason = (
                f"worker crashed twice: the worker process running this run died ({event.reason}) "
                f"on each of {MAX_CRASHES} attempts (out of memory? a segfault in native code?)"
            )
        elif event.kind == "timeout":
            note(f"{ident[1]}: {event.reason}")
            reason = event.reason
        else:  # raised, unreadable
            reason = event.reason.strip().splitlines()[-1] if event.reason.strip() else event.kind
        record(_failed_row(spec, reason, ident), None)
        return []

    work = (
        Job(i, (tasks[i][0], keep_result, tasks[i][1]), (run_timeout or default_timeout(tasks[i][0]),))
        for i in order
    )
    with Supervisor(
        functools.partial(_in_worker, run_fn),
        jobs,
        shrink=_without_result,
        name="sweep-worker",
        what="run_fn",
    ) as supervisor:
        supervisor.run(work, handle, armed=stop.armed)


# -- signals ---------------------------------------------------------------------------------------


class _StopSignals:
    """SIGINT and SIGTERM as :class:`SweepInterrupted`, raised only inside ``armed()`` blocks.

    Outside them (while a row is being recorded) a signal is only noted, and raised on entering
    the next armed block, so a row is never half recorded. Handlers are installed only in the
    main thread, also where SIGINT was ignored (a background job), and restored on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._armed = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()

    def _handle(self, signum: int, frame: object) -> None:
        if self.signum is None:
            self.signum = signum
        if self._armed:
            self._armed = False
            raise SweepInterrupted(signum)

    def check(self) -> None:
        """Raise SweepInterrupted if a signal has arrived."""
        if self.signum is not None:
            self._armed = False
            raise SweepInterrupted(self.signum)

    @contextlib.contextmanager
    def armed(self) -> Iterator[None]:
        self._armed = True
        try:
            self.check()
            yield
        finally:
            self._armed = False

    def mute(self) -> None:
        """From now on, note signals only (while cleaning up after a stop)."""
        self._armed = False


# -- the output folder ---------------------------------------------------------------------------


_unwritable = unwritable


def _locked(out: Path) -> contextlib.AbstractContextManager[None]:
    """Hold an exclusive lock on the output folder (a second sweep gets a ConfigError at once)."""
    return hold(out, LOCK_FILE, "sweep")


def prepare_output(
    out: Path, grid: str, specs: list[RunSpec], resume: bool
) -> tuple[ResultsFile, list[dict]]:
    """Check the output folder and return the results file and the rows to keep.

    A folder holding results of a different grid is refused (ConfigError) before anything is
    written. With ``resume`` the finished rows of this grid are kept: failed ones are re-run, and
    where runs.csv holds several rows of one run (two sweeps into one folder before the lock
    existed, a file concatenated by hand) only the first finished one is kept, and the file is
    rewritten with one row per run. A runs.csv that cannot be read is refused with a ConfigError.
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
    if prov is None and os.path.lexists(results.path):
        empty = results.path.is_file() and results.path.stat().st_size == 0
        try:
            found = [] if empty else results.read()
        except ResultsError as exc:
            raise ConfigError(
                f"out: {out} holds a runs.csv without provenance that cannot be read ({exc}); "
                "choose another --out"
            ) from None
        if found:
            raise ConfigError(f"out: {out} holds results without provenance; choose another --out")
    if not resume:
        return results, []
    try:
        found = results.read()
    except ResultsError as exc:
        raise ConfigError(f"out: cannot resume: {exc}") from None
    ids = {s.run_id() for s in specs}
    keep: list[dict] = []
    kept: set[str] = set()
    for r in found:
        if r["run_id"] in ids and r["run_id"] not in kept and is_finished(r):
            kept.add(r["run_id"])
            keep.append(r)
    return results, keep


def sweep(
    specs: list[RunSpec],
    out: Path,
    grid: str = "custom",
    jobs: int = 1,
    resume: bool = False,
    progress: bool = True,
    on_result: Callable[[RunResult], None] | None = None,
    run_fn: RunFn | None = None,
    engine: Any = None,
    run_timeout: float | None = None,
) -> list[dict[str, Any]]:
    """Run every spec (deduplicated), streaming rows to ``out/runs.csv``; returns all rows.

    ``engine``: None (this process and the local pool of ``jobs`` workers) or a started
    :class:`bench.study.dask_engine.DaskEngine` (``sweep --engine dask``), which runs the specs on
    its cluster; the rows are the same.

    Every spec is validated before the output folder is touched. ``jobs`` worker processes run
    in parallel (also with ``jobs == 1`` or a single run to do, runs are done in a worker); rows
    do not depend on ``jobs``. ``run_timeout``: the time limit of every run [s] (default: each
    run's :func:`bench.workers.default_timeout`); a run over it is a failed row ("timed out ...").
    ``on_result`` receives each finished run's full result in this process (e.g. for Rerun
    logging). ``run_fn`` replaces :func:`bench.runner.run` (tests); where workers are spawned it
    must be a module-level function (they receive it pickled).

    Raises ConfigError for a bad folder (another grid's, in use by another sweep, unwritable, an
    unreadable runs.csv with ``resume``) and :class:`SweepInterrupted` on SIGINT/SIGTERM, after
    keeping every finished row.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
        raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
    jobs = int(jobs)
    run_timeout = check_run_timeout(run_timeout)
    if engine is not None and run_timeout is not None:
        raise ConfigError("run-timeout: applies to the local pool of worker processes, not to --engine dask")
    unique: dict[str, RunSpec] = {}
    for spec in specs:
        validate(spec)
        unique.setdefault(spec.run_id(), spec)
    specs = list(unique.values())
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a folder; choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _unwritable(out, exc) from None
    with _locked(out):
        results, keep = prepare_output(out, grid, specs, resume)
        try:
            Provenance.collect(grid, specs).write(out / PROVENANCE_FILE)
            results.start(keep)
        except OSError as exc:
            raise _unwritable(out, exc) from None
        done = {r["run_id"] for r in keep}
        todo = [(run_id, s) for run_id, s in unique.items() if run_id not in done]
        rows = list(keep)
        bar = _Progress(len(specs), len(keep), enabled=progress)
        keep_result = on_result is not None

        def record(row: dict[str, Any], result: RunResult | None) -> None:
            try:
                results.append(row)
            except OSError as exc:
                raise _unwritable(out, exc) from None
            rows.append(row)
            if result is not None and on_result is not None:
                on_result(result)
            bar.update(row)

        with _StopSignals() as stop:
            try:
                if engine is not None:
                    if on_result is not None:
                        raise ConfigError("engine: Rerun recording (--rrd) needs the local pool, not Dask")
                    _run_dask([(s, (run_id, s.label())) for run_id, s in todo], engine, record, stop)
                elif todo:
                    tasks = [(s, (run_id, s.label())) for run_id, s in todo]
                    _run_pool(tasks, jobs, run_fn, keep_result, record, stop, bar.note, run_timeout)
                stop.check()  # a signal that came while the last row was recorded still stops
            finally:
                bar.close()
    order = {run_id: i for i, run_id in enumerate(unique)}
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

    def note(self, text: str) -> None:
        """A line of its own (a worker crash, a retry)."""
        if self.enabled:
            sys.stderr.write(("\n" if self.tty else "") + text + "\n")
            sys.stderr.flush()

    def update(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.failed += row["status"] in BAD_STATUSES
        if not self.enabled:
            return
        width = 24
        filled = int(width * self.done / self.total)
        elapsed = time.perf_counter() - self.t0
        fail = f" {self.failed} failed/unstable" if self.failed else ""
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
