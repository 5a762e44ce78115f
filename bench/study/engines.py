"""Where a study's runs execute: batches of runs as tasks, on a local process pool or on Dask.

A :class:`bench.study.tasks.Task` is a batch of study items (about ``task_seconds`` of work, sized
from the measured time per run of each controller). An engine pulls tasks lazily from an iterator and
keeps a bounded number in flight, so a study of 10^6 runs never holds them in memory.

- :class:`PoolEngine` (``--engine pool``, the default): ``jobs`` spawned worker processes, one
  task each at a time, BLAS/OpenMP threads pinned to 1, ``MUJOCO_GL=disable``.
- :class:`bench.study.dask_engine.DaskEngine` (``--engine dask``): an existing scheduler
  (``--address``), a LocalCluster (``--local N``) or SLURM through dask-jobqueue
  (``--slurm-jobs N``); imported only when used (``pip install -e ".[cluster]"``).

Both follow the same rules. A worker that dies while running a task has the task retried (by
a new process here, by Dask's scheduler there), and after ``MAX_RETRIES`` retries its runs are
recorded as failed rows with the reason. Workers start with
:func:`bench.study.tasks.setup_worker` (``--import`` modules) and every worker's versions are
checked (:class:`bench.study.tasks.VersionMismatch`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

from bench.study.tasks import (
    MAX_RETRIES,
    PINNED_THREADS,
    WORKER_START_TIMEOUT,
    Task,
    VersionMismatch,
    check_imports,
    check_versions,
    expected_versions,
    local_versions,
    run_batch,
    setup_worker,
)
from models.errors import ConfigError

__all__ = [
    "MAX_RETRIES",
    "PoolEngine",
    "Task",
    "VersionMismatch",
    "check_imports",
    "check_versions",
    "expected_versions",
    "make_engine",
]

WATCHDOG_PERIOD = 0.5  # [s]

OnRows = Callable[[Task, list[dict[str, Any]]], None]
OnLost = Callable[[Task, str], None]


# -- the local pool -------------------------------------------------------------------------------


def _die_with_parent(parent_pid: int) -> None:
    """Exit when the driver dies, however it dies (PR_SET_PDEATHSIG on Linux, and a watchdog)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(WATCHDOG_PERIOD)
        os._exit(70)

    threading.Thread(target=watch, name="driver-watchdog", daemon=True).start()


def _pool_worker(conn: Any, imports: tuple[str, ...], parent_pid: int) -> None:
    """A pool worker: say hello with its versions, then run tasks until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver decides when to stop
    _die_with_parent(parent_pid)
    try:
        setup_worker(imports)
        conn.send(("hello", local_versions()))
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        try:
            rows = run_batch(task)
        except VersionMismatch as exc:
            conn.send(("error", str(exc)))
            continue
        except Exception:  # a bug in the study code itself: the driver stops with it
            conn.send(("error", traceback.format_exc(limit=8)))
            continue
        conn.send(("rows", task.number, rows))


class _Worker:
    def __init__(self, ctx: Any, imports: tuple[str, ...]) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        saved = {k: os.environ.get(k) for k in (*PINNED_THREADS, "MUJOCO_GL")}
        os.environ.update(PINNED_THREADS)
        os.environ.setdefault("MUJOCO_GL", "disable")
        try:
            self.process = ctx.Process(
                target=_pool_worker, args=(child, imports, os.getpid()), daemon=True, name="study-worker"
            )
            self.process.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            child.close()
        self.task: Task | None = None
        self.versions: dict[str, str] | None = None

    @property
    def name(self) -> str:
        return f"pool-{self.process.pid}"

    def exit_description(self) -> str:
        self.process.join(timeout=2.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=2.0)
        code = self.process.exitcode
        if code is not None and code < 0:
            with contextlib.suppress(ValueError):
                return f"killed by {signal.Signals(-code).name}"
        return f"exit code {code}"

    def stop(self) -> None:
        if self.process.is_alive():
            with contextlib.suppress(OSError, EOFError, BrokenPipeError):
                self.conn.send(None)
            self.process.join(timeout=1.0)
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=2.0)
        with contextlib.suppress(OSError):
            self.conn.close()


class PoolEngine:
    """``jobs`` local worker processes (spawned: fresh interpreters), one task each at a time."""

    name = "pool"

    def __init__(
        self,
        jobs: int = 2,
        imports: tuple[str, ...] = (),
        max_retries: int = MAX_RETRIES,
        check_source: bool = True,
    ) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
        self.jobs = jobs
        self.imports = tuple(imports)
        self.max_retries = max_retries
        self._ctx = None
        self._workers: list[_Worker] = []
        self.worker_versions: dict[str, dict[str, str]] = {}
        self.expected = expected_versions(check_source)

    def start(self) -> dict[str, Any]:
        """Start the workers, wait for each one's versions and check them; provenance of the engine."""
        import multiprocessing

        self._ctx = multiprocessing.get_context("spawn")
        self._workers = [_Worker(self._ctx, self.imports) for _ in range(self.jobs)]
        for w in self._workers:
            self._hello(w)
        check_versions(self.worker_versions, self.expected)
        return {
            "engine": "pool",
            "address": "local",
            "jobs": self.jobs,
            "workers": dict(self.worker_versions),
        }

    def _hello(self, w: _Worker) -> None:
        if not w.conn.poll(WORKER_START_TIMEOUT):
            raise ConfigError(f"engine: a pool worker did not start within {WORKER_START_TIMEOUT:g} s")
        try:
            kind, payload = w.conn.recv()
        except (EOFError, OSError):
            raise ConfigError(f"engine: a pool worker died while starting ({w.exit_description()})") from None
        if kind != "hello":
            raise ConfigError(f"engine: a pool worker failed to start: {payload}")
        w.versions = payload
        self.worker_versions[w.name] = payload

    def run(
        self, tasks: Iterator[Task], on_rows: OnRows, on_lost: OnLost, note: Callable[[str], None]
    ) -> None:
        """Run every task, calling ``on_rows`` as each finishes (``on_lost`` after the retries)."""
        from multiprocessing.connection import wait

        retry: deque[Task] = deque()
        attempts: dict[int, int] = {}
        exhausted = False
        while True:
            for w in self._workers:
                if w.task is not None:
                    continue
                task = retry.popleft() if retry else None
                if task is None and not exhausted:
                    task = next(tasks, None)
                    exhausted = task is None
                if task is None:
                    break
                try:
                    w.conn.send(task)
                    w.task = task
                except (EOFError, OSError, BrokenPipeError):
                    retry.appendleft(task)  # died idle: replaced below, the task never started
                    w.task = None
                    self._replace(w, note, "")
            busy = [w for w in self._workers if w.task is not None]
            if not busy:
                if retry:
                    continue
                return
            wait([w.conn for w in busy] + [w.process.sentinel for w in busy])
            for w in busy:
                got = self._receive(w)
                if got is None:
                    continue
                task, w.task = w.task, None
                if got[0] == "rows":
                    on_rows(task, got[2])
                elif got[0] == "error":
                    raise ConfigError(f"engine: a worker stopped the study: {got[1]}")
                else:  # the worker died with the task
                    attempts[task.number] = attempts.get(task.number, 0) + 1
                    reason = f"worker process died ({got[1]})"
                    if attempts[task.number] > self.max_retries:
                        n = attempts[task.number]
                        on_lost(task, f"worker lost: {reason} on each of {n} attempts of its task")
                    else:
                        note(f"{reason} running task {task.number} ({len(task.items)} runs); retrying it")
                        retry.append(task)
                    self._replace(w, note, reason)

    def _receive(self, w: _Worker) -> tuple | None:
        try:
            if w.conn.poll():
                msg = w.conn.recv()
                return msg
        except (EOFError, OSError):
            return ("dead", w.exit_description())
        if not w.process.is_alive():
            return ("dead", w.exit_description())
        return None

    def _replace(self, w: _Worker, note: Callable[[str], None], reason: str) -> None:
        i = self._workers.index(w)
        w.stop()
        new = _Worker(self._ctx, self.imports)
        self._hello(new)
        check_versions({new.name: new.versions or {}}, self.expected)
        self._workers[i] = new

    def close(self) -> None:
        """Stop every worker (at once: they hold nothing that is not already sent)."""
        for w in self._workers:
            w.stop()
        self._workers = []


def make_engine(
    engine: str,
    jobs: int = 2,
    address: str | None = None,
    local: int | None = None,
    slurm_jobs: int | None = None,
    cluster: dict[str, Any] | None = None,
    imports: tuple[str, ...] = (),
    check_source: bool = True,
):  # noqa: ANN201 - an engine
    """The engine named by the CLI options (a ConfigError for a bad combination)."""
    if engine == "pool":
        if address or local or slurm_jobs:
            raise ConfigError("engine: --address, --local and --slurm-jobs need --engine dask")
        return PoolEngine(jobs, imports, check_source=check_source)
    if engine == "dask":
        chosen = [
            o for o, v in (("--address", address), ("--local", local), ("--slurm-jobs", slurm_jobs)) if v
        ]
        if len(chosen) != 1:
            raise ConfigError(
                "engine: --engine dask needs exactly one of --address tcp://HOST:8786, --local N, "
                "--slurm-jobs N" + (f" (got {', '.join(chosen)})" if chosen else "")
            )
        from bench.study.dask_engine import DaskEngine

        return DaskEngine(
            address=address,
            local=local,
            slurm_jobs=slurm_jobs,
            cluster=cluster or {},
            imports=imports,
            check_source=check_source,
        )
    raise ConfigError(f"engine: unknown engine {engine!r}; valid: pool, dask")
