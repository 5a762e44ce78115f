"""Where a study's runs execute: batches of runs as tasks, on a local process pool or on Dask.

An engine pulls :class:`bench.study.tasks.Task` s lazily from an iterator and keeps a bounded
number in flight, so a study of 10^6 runs never holds them in memory.

- :class:`PoolEngine` (``--engine pool``, the default): ``jobs`` spawned worker processes run by
  the supervisor the sweep uses too (:class:`bench.workers.Supervisor`), one task each at a time,
  BLAS/OpenMP threads pinned to 1, ``MUJOCO_GL=disable``. Rows come back one per run as it
  finishes. Each run has a time limit (``--run-timeout S``, default
  :func:`bench.workers.default_timeout` of its base spec) and its worker a liveness check: a run
  over it, or whose worker is stopped, is a failed row ("timed out ...") and the worker is
  replaced. A worker that dies has its run retried by a new one, and after ``max_retries``
  retries that run is a failed row ("worker lost: ..."); the task's other runs go on.
- :class:`bench.study.dask_engine.DaskEngine` (``--engine dask``): an existing scheduler
  (``--address``), a LocalCluster (``--local N``) or SLURM through dask-jobqueue
  (``--slurm-jobs N``); imported only when used (``pip install -e ".[cluster]"``). Dask retries
  a task whose worker died; no time limit applies there.

Both start their workers with :func:`bench.study.tasks.setup_worker` (``--import`` modules) and
check every worker's versions (:class:`bench.study.tasks.VersionMismatch`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator
from typing import Any

from bench.study.tasks import (
    MAX_RETRIES,
    PINNED_THREADS,
    Task,
    VersionMismatch,
    check_imports,
    check_versions,
    expected_versions,
    iter_batch,
    worker_hello,
)
from bench.workers import Event, Job, Supervisor, check_run_timeout, default_timeout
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

OnRows = Callable[[Task, list[dict[str, Any]]], None]
OnLost = Callable[[Task, str], None]
"""``on_lost(task, reason)``: every item of ``task`` is a failed row with ``reason``."""


class PoolEngine:
    """``jobs`` local worker processes (spawned: fresh interpreters), one task each at a time."""

    name = "pool"

    def __init__(
        self,
        jobs: int = 2,
        imports: tuple[str, ...] = (),
        max_retries: int = MAX_RETRIES,
        check_source: bool = True,
        run_timeout: float | None = None,
    ) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
        self.jobs = jobs
        self.imports = tuple(imports)
        self.max_retries = max_retries
        self.run_timeout = check_run_timeout(run_timeout)
        self.worker_versions: dict[str, dict[str, str]] = {}
        self.expected = expected_versions(check_source)
        self._supervisor: Supervisor | None = None

    def start(self) -> dict[str, Any]:
        """Start the workers, wait for each one's versions and check them; provenance of the engine."""
        self._supervisor = Supervisor(
            iter_batch,
            self.jobs,
            init=functools.partial(worker_hello, self.imports),
            on_ready=self._ready,
            method="spawn",
            env=PINNED_THREADS,
            name="study-worker",
            what="engine",
        )
        self._supervisor.start()
        return {
            "engine": "pool",
            "address": "local",
            "jobs": self.jobs,
            "workers": dict(self.worker_versions),
        }

    def _ready(self, name: str, versions: dict[str, str]) -> None:
        """Every worker, also a replacement, says its versions first: they must be the driver's."""
        self.worker_versions[name] = versions
        check_versions({name: versions}, self.expected)

    def _job(self, task: Task) -> Job:
        limits = tuple(
            self.run_timeout or default_timeout(task.study.bases[item.base]) for item in task.items
        )
        return Job(task, task, limits)

    def run(
        self, tasks: Iterator[Task], on_rows: OnRows, on_lost: OnLost, note: Callable[[str], None]
    ) -> None:
        """Run every task, calling ``on_rows`` as each run finishes (``on_lost`` for a run that cannot)."""
        if self._supervisor is None:
            raise ConfigError("engine: start() the pool engine before run()")
        deaths: dict[str, int] = {}

        def handle(event: Event) -> list[Job]:
            task: Task = event.job.key
            if event.kind == "output":
                on_rows(task, [event.value])
                return []
            if event.kind == "raised":
                raise ConfigError(f"engine: a worker stopped the study: {event.reason}")
            item, rest = task.items[event.part], task.items[event.part + 1 :]
            if event.kind == "died":
                run_id = task.study.run_id(item)
                deaths[run_id] = deaths.get(run_id, 0) + 1
                reason = f"worker process died ({event.reason})"
                if deaths[run_id] <= self.max_retries:
                    left = len(task.items) - event.part
                    note(f"{reason} running task {task.number} ({left} runs left); retrying them")
                    return [self._job(dataclasses.replace(task, items=task.items[event.part :]))]
                reason = f"worker lost: {reason} on each of {deaths[run_id]} attempts of its run"
            else:  # timeout, unreadable
                reason = event.reason
            on_lost(dataclasses.replace(task, items=(item,)), reason)
            return [self._job(dataclasses.replace(task, items=rest))] if rest else []

        self._supervisor.run(map(self._job, tasks), handle)

    def close(self) -> None:
        """Stop every worker (at once: they hold nothing that is not already sent)."""
        if self._supervisor is not None:
            self._supervisor.close()
            self._supervisor = None


def make_engine(
    engine: str,
    jobs: int = 2,
    address: str | None = None,
    local: int | None = None,
    slurm_jobs: int | None = None,
    cluster: dict[str, Any] | None = None,
    imports: tuple[str, ...] = (),
    check_source: bool = True,
    run_timeout: float | None = None,
):  # noqa: ANN201 - an engine
    """The engine named by the CLI options (a ConfigError for a bad combination)."""
    if engine == "pool":
        if address or local or slurm_jobs:
            raise ConfigError("engine: --address, --local and --slurm-jobs need --engine dask")
        return PoolEngine(jobs, imports, check_source=check_source, run_timeout=run_timeout)
    if engine == "dask":
        chosen = [
            o for o, v in (("--address", address), ("--local", local), ("--slurm-jobs", slurm_jobs)) if v
        ]
        if len(chosen) != 1:
            raise ConfigError(
                "engine: --engine dask needs exactly one of --address tcp://HOST:8786, --local N, "
                "--slurm-jobs N" + (f" (got {', '.join(chosen)})" if chosen else "")
            )
        if run_timeout is not None:
            raise ConfigError("run-timeout: applies to --engine pool, not to --engine dask")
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
