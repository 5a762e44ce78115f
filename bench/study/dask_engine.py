"""The Dask engine of a study: an existing scheduler, a LocalCluster, or SLURM through dask-jobqueue.

Imported only for ``--engine dask`` (the optional extra ``cluster``). Tasks are submitted with
``pure=False`` and a bounded number in flight (twice the workers' threads, at least 4). A worker
that dies is Dask's business: the scheduler gives its tasks to other workers, and after
``distributed.scheduler.allowed-failures`` deaths (set to :data:`bench.study.tasks.MAX_RETRIES`
for the clusters this engine starts; an existing scheduler keeps its own setting) the task
fails with ``KilledWorker`` and its runs become failed rows. A :class:`StudyWorkerSetup`
plugin runs :func:`bench.study.tasks.setup_worker` on every worker, also on those that join
later; LocalCluster and SLURM workers get the pinned thread counts in their environment before
they start. :meth:`DaskEngine.map_unordered` is the submission loop of both the study and
``sweep --engine dask``. A run has no time limit here (the pool's supervisor does not reach a
cluster), and its row reaches the driver when its whole task has finished.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from bench.study.tasks import (
    MAX_RETRIES,
    PINNED_THREADS,
    Task,
    check_versions,
    expected_versions,
    local_versions,
    run_batch,
    setup_worker,
)
from bench.workers import WORKER_START_TIMEOUT
from models.errors import ConfigError

try:
    import dask
    import distributed
    from distributed import WorkerPlugin
except ImportError as exc:  # the one import point of the optional dependency
    raise ConfigError(
        f"engine: --engine dask needs dask and distributed ({exc.name} is missing); "
        'pip install -e ".[cluster]"'
    ) from None

MIN_IN_FLIGHT = 4
"""Tasks in flight at least (twice the workers' threads otherwise)."""


class StudyWorkerSetup(WorkerPlugin):
    """Pins BLAS/OpenMP threads to 1 and imports the ``--import`` modules on every worker."""

    name = "eddm-bench-study-setup"

    def __init__(self, imports: tuple[str, ...] = ()) -> None:
        self.imports = tuple(imports)

    def setup(self, worker: Any) -> None:
        setup_worker(self.imports)


def _config() -> dict[str, Any]:
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    environ.update(PINNED_THREADS)
    environ.setdefault("MUJOCO_GL", "disable")
    return {
        "distributed.scheduler.allowed-failures": MAX_RETRIES,
        "distributed.nanny.pre-spawn-environ": environ,
    }


def slurm_cluster(options: dict[str, Any]):  # noqa: ANN201 - a dask_jobqueue.SLURMCluster
    """A SLURMCluster from the study's [cluster] table (defaults: 1 core, 1 process, 2 GB; threads pinned)."""
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        raise ConfigError('engine: --slurm-jobs needs dask-jobqueue; pip install -e ".[cluster]"') from None
    opts = {"cores": 1, "processes": 1, "memory": "2GB", **options}
    prologue = [f"export {k}={v}" for k, v in PINNED_THREADS.items()] + ["export MUJOCO_GL=disable"]
    opts["job_script_prologue"] = [*prologue, *opts.get("job_script_prologue", [])]
    try:
        return SLURMCluster(**opts)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"cluster: {exc} (the [cluster] table holds dask_jobqueue.SLURMCluster options)"
        ) from None


OnRows = Callable[[Task, list[dict[str, Any]]], None]
OnLost = Callable[[Task, str], None]


class DaskEngine:
    """Runs a study's tasks on a Dask cluster (see the module docstring)."""

    name = "dask"

    def __init__(
        self,
        address: str | None = None,
        local: int | None = None,
        slurm_jobs: int | None = None,
        cluster: dict[str, Any] | None = None,
        imports: tuple[str, ...] = (),
        check_source: bool = True,
    ) -> None:
        for flag, value in (("--local", local), ("--slurm-jobs", slurm_jobs)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ConfigError(f"engine: {flag} must be a whole number >= 1, got {value!r}")
        if address is not None and not (isinstance(address, str) and "://" in address):
            raise ConfigError(
                f"engine: --address must be a scheduler address like tcp://HOST:8786, got {address!r}"
            )
        self.address, self.local, self.slurm_jobs = address, local, slurm_jobs
        self.cluster_options = dict(cluster or {})
        self.imports = tuple(imports)
        self.cluster = None
        self.client = None
        self.expected = expected_versions(check_source)
        self.worker_versions: dict[str, dict[str, str]] = {}

    def start(self) -> dict[str, Any]:
        """Connect (or start the cluster), install the setup plugin, check every worker's versions."""
        with dask.config.set(_config()):
            if self.local:
                self.cluster = distributed.LocalCluster(
                    n_workers=self.local, threads_per_worker=1, processes=True, dashboard_address=None
                )
                n_wait = self.local
            elif self.slurm_jobs:
                self.cluster = slurm_cluster(self.cluster_options)
                self.cluster.scale(jobs=self.slurm_jobs)
                n_wait = 1
            else:
                n_wait = 1
            try:
                self.client = distributed.Client(self.cluster or self.address, timeout="30s")
            except OSError as exc:
                raise ConfigError(
                    f"engine: cannot reach the Dask scheduler at {self.address}: {exc}"
                ) from None
            self.client.register_plugin(StudyWorkerSetup(self.imports))
            try:
                self.client.wait_for_workers(n_wait, timeout=WORKER_START_TIMEOUT)
            except TimeoutError:
                raise ConfigError(
                    f"engine: no Dask worker joined within {WORKER_START_TIMEOUT:g} s"
                ) from None
        self.worker_versions = self.client.run(local_versions)
        check_versions(self.worker_versions, self.expected)
        address = self.client.scheduler.address
        kind = "local" if self.local else "slurm" if self.slurm_jobs else "scheduler"
        return {
            "engine": f"dask ({kind})",
            "address": address,
            "dask": dask.__version__,
            "distributed": distributed.__version__,
            "workers": dict(self.worker_versions),
        }

    def map_unordered(
        self,
        fn: Callable[..., Any],
        args: Iterable[tuple],
        key: Callable[[tuple], str],
        done: Callable[[tuple, str, Any], None],
        per_thread: int = 2,
    ) -> None:
        """Run ``fn(*a)`` for every ``a`` of ``args`` (pulled lazily), calling ``done(a, status, value)`` as
        each finishes: status 'finished' (value: the result), 'error' (the exception) or 'cancelled'.

        ``per_thread`` tasks per worker thread are in flight (at least MIN_IN_FLIGHT); ``key(a)``
        names a task (a unique suffix is added: ``pure=False`` runs it again on every call).
        """
        client = self.client
        source = iter(args)
        queue = distributed.as_completed()
        pending: dict[str, tuple] = {}
        token = f"{time.time_ns():x}"

        def in_flight() -> int:
            return max(MIN_IN_FLIGHT, per_thread * sum(client.nthreads().values()))

        def submit() -> bool:
            a = next(source, None)
            if a is None:
                return False
            fut = client.submit(fn, *a, key=f"{key(a)}-{token}", pure=False)
            pending[fut.key] = a
            queue.add(fut)
            return True

        while len(pending) < in_flight() and submit():
            pass
        for fut in queue:
            a = pending.pop(fut.key)
            status = fut.status
            value = fut.result() if status == "finished" else fut.exception() if status == "error" else None
            fut.release()
            done(a, status if status in ("finished", "error") else "cancelled", value)
            while len(pending) < in_flight() and submit():
                pass

    def run(
        self, tasks: Iterator[Task], on_rows: OnRows, on_lost: OnLost, note: Callable[[str], None]
    ) -> None:
        """Run every task, calling ``on_rows`` as each finishes (``on_lost`` for a KilledWorker)."""

        def done(a: tuple[Task], status: str, value: Any) -> None:
            task = a[0]
            if status == "finished":
                on_rows(task, value)
            elif status == "cancelled":
                on_lost(task, "worker lost: its Dask task was cancelled")
            elif isinstance(value, distributed.KilledWorker):
                on_lost(task, f"worker lost: its task killed {MAX_RETRIES + 1} Dask workers ({value})")
            else:
                raise ConfigError(f"engine: a Dask worker stopped the study: {type(value).__name__}: {value}")

        self.map_unordered(run_batch, ((t,) for t in tasks), lambda a: f"study-task-{a[0].number}", done)

    def close(self) -> None:
        """Close the client and any cluster this engine started."""
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None
