"""A study's unit of work and what every worker does with it: tasks, version checks, worker setup.

A :class:`Task` is a batch of study items (about ``task_seconds`` of work, sized by
:class:`bench.study.driver.Batcher`). Each engine's workers first run :func:`setup_worker`
(pinned BLAS/OpenMP threads, the ``--import`` modules, the controllers), then run tasks with
:func:`iter_batch` (the pool: one row per run as it finishes) or :func:`run_batch` (Dask: the
task's rows at once). Every worker reports its package versions and the hash of the project's
source; a worker whose mujoco, numpy, project version or source differs from the driver's is an
error (:class:`VersionMismatch`), because bit-identical rows depend on them. Each task carries the
driver's versions and checks them again, which also catches a worker that joins late.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import platform
import socket
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

from bench.study.spec import Item, Study
from models.errors import ConfigError

MAX_RETRIES = 2
"""A run whose worker dies is retried this many times; then it is a failed row."""
CHECKED_VERSIONS = ("eddm-bench", "mujoco", "numpy", "eddm-bench source")
"""Versions equal on the driver and every worker (the source hash only with ``check_source``)."""
PINNED_THREADS = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}
"""Every worker's environment: one BLAS/OpenMP thread (a run is single-threaded; workers run in parallel)."""


class VersionMismatch(ConfigError):  # noqa: N818 - a ConfigError, as the project's others
    """A worker runs other versions of mujoco, numpy or this project than the driver."""


@dataclass(frozen=True)
class Task:
    """A batch of items of one study, run one after the other by one worker."""

    study: Study
    items: tuple[Item, ...]
    expected: tuple[tuple[str, str], ...]
    """The driver's versions (CHECKED_VERSIONS) that the worker must match."""
    number: int
    """Sequence number of the task in this study run."""


# -- versions -------------------------------------------------------------------------------------


@cache
def source_hash() -> str:
    """A hash of the project's code and models (``models``, ``controllers``, ``bench``: .py and .xml)."""
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pkg in ("models", "controllers", "bench"):
        for path in sorted((root / pkg).rglob("*")):
            if path.suffix in (".py", ".xml") and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


def local_versions() -> dict[str, str]:
    """This process's versions (CHECKED_VERSIONS first), host and pid."""
    import mujoco
    import numpy

    try:
        project = metadata.version("eddm-bench")
    except metadata.PackageNotFoundError:
        project = "not installed"
    return {
        "eddm-bench": project,
        "eddm-bench source": source_hash(),
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
        "host": socket.gethostname(),
        "pid": str(os.getpid()),
    }


def expected_versions(check_source: bool = True) -> tuple[tuple[str, str], ...]:
    """The driver's CHECKED_VERSIONS, carried by every task (the source hash only if ``check_source``)."""
    v = local_versions()
    return tuple((k, v[k]) for k in CHECKED_VERSIONS if check_source or k != "eddm-bench source")


def check_versions(workers: dict[str, dict[str, str]], expected: tuple[tuple[str, str], ...]) -> None:
    """VersionMismatch naming the first worker and package that differ from ``expected``."""
    for name, versions in workers.items():
        for key, want in expected:
            got = versions.get(key, "unknown")
            if got != want:
                raise VersionMismatch(
                    f"engine: worker {name} has {key} {got}, the driver {want}; install the same versions "
                    "everywhere (bit-identical rows depend on them)"
                )


# -- in a worker ----------------------------------------------------------------------------------


def iter_batch(task: Task) -> Iterator[dict[str, Any]]:
    """The row of every item of a task, each as soon as it is run (in this process)."""
    from bench.study.loop import run_item

    check_versions({f"{socket.gethostname()}:{os.getpid()}": local_versions()}, task.expected)
    for item in task.items:
        yield run_item(task.study, item)


def run_batch(task: Task) -> list[dict[str, Any]]:
    """Every row of a task at once (the function a Dask worker calls)."""
    return list(iter_batch(task))


def setup_worker(imports: tuple[str, ...]) -> None:
    """What every worker does first: pin threads, import users' modules, load the controllers."""
    os.environ.update(PINNED_THREADS)
    os.environ.setdefault("MUJOCO_GL", "disable")
    # A diverging run's NumPy warnings would flood the driver's terminal; its row records why it failed.
    warnings.simplefilter("ignore", RuntimeWarning)
    with contextlib.suppress(ImportError):
        import threadpoolctl

        threadpoolctl.threadpool_limits(1)
    for name in imports:
        try:
            importlib.import_module(name)
        except Exception as exc:
            raise ConfigError(
                f"import: module {name!r} failed to import in a worker: {type(exc).__name__}: {exc}"
            ) from None
    from controllers.registry import algorithms

    algorithms()


def worker_hello(imports: tuple[str, ...]) -> dict[str, str]:
    """A pool worker's start: :func:`setup_worker`, then its versions (checked by the driver)."""
    setup_worker(imports)
    return local_versions()


def check_imports(imports: tuple[str, ...]) -> None:
    """Import the ``--import`` modules in the driver too (their controllers are named in the study)."""
    for name in imports:
        try:
            importlib.import_module(name)
        except Exception as exc:
            raise ConfigError(
                f"import: module {name!r} failed to import: {type(exc).__name__}: {exc}"
            ) from None
