"""Sweeps: many runs in worker processes, each row written as it finishes, resumable.

Robustness contract (tests/test_sweep_hardening.py):

- Rows are written (and fsync'd) by this process only, one as each run finishes; a sweep stopped
  in any way resumes (``resume=True``) to exactly the rows of an uninterrupted one.
- SIGINT (Ctrl-C) and SIGTERM stop the workers at once (they are killed: they hold no state that
  is not already in runs.csv), keep every row a worker had finished and raise
  :class:`SweepInterrupted`. Workers ignore SIGINT themselves, so a Ctrl-C sent to the whole
  process group does not tear a run mid-way in a worker.
- Workers exit when this process dies, even by SIGKILL: PR_SET_PDEATHSIG on Linux and, everywhere,
  a watchdog thread that polls ``os.getppid()``.
- A worker that dies (OOM kill, segfault) is replaced and its run given to a new worker; a run
  that kills its worker twice is recorded as failed ("worker crashed twice: ...").
- One sweep at a time per output folder: an exclusive ``flock`` on ``out/.sweep.lock``.

Workers are forked from this process where that is safe (Linux, and no other thread runs here):
they start in milliseconds with everything already imported (MuJoCo, numba, the controllers;
a spawned worker spends about a second importing them, most of a short sweep's wall time), and
they see every controller registered here. Elsewhere they are spawned, fresh interpreters that
know the controllers of the ``eddm_bench.controllers`` entry-point group only. Rows are the same
either way (:func:`start_method`).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import multiprocessing
import numbers
import os
import pickle
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # not POSIX: no folder lock
    fcntl = None  # type: ignore[assignment]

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
WATCHDOG_PERIOD = 0.2  # [s] how often a worker checks that its parent is alive
START_METHOD: str | None = None
"""How worker processes start: None (default) as :func:`start_method` decides, or 'fork' or
'spawn' to force one (tests)."""
_PARENT_ONLY_FDS: set[int] = set()
"""File descriptors this process holds that a forked worker must not keep (the folder lock)."""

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
                f"entry-point group (controllers registered in the driver script are not seen by worker "
                f"processes; or sweep with jobs=1); {type(exc).__name__}: {exc}"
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


def _dask_work(spec: RunSpec, ident: tuple[str, str]) -> dict[str, Any]:
    """One run on a Dask worker: its row (a failure is a failed row, never an exception)."""
    kind, payload, _ = _attempt(spec, False, None, ident)
    return payload if kind == "row" else _failed_row(spec, payload, ident)


def _run_dask(
    tasks: list[tuple[RunSpec, tuple[str, str]]],
    engine: Any,
    record: Callable[[dict[str, Any], RunResult | None], None],
    stop: Any,
) -> None:
    """Run every task on a started :class:`bench.study.dask_engine.DaskEngine`, a bounded number in flight.

    A task whose worker died through the cluster's retries (KilledWorker) is a failed row with the
    reason; rows are recorded in this process as they finish.
    """
    import distributed

    client = engine.client
    it = iter(tasks)
    pending: dict[str, tuple[RunSpec, tuple[str, str]]] = {}
    queue = distributed.as_completed()
    limit = max(4, 4 * sum(client.nthreads().values()))

    def submit() -> bool:
        task = next(it, None)
        if task is None:
            return False
        fut = client.submit(_dask_work, task[0], task[1], key=f"sweep-{task[1][0]}-{time.time_ns():x}", pure=False)
        pending[fut.key] = task
        queue.add(fut)
        return True

    while len(pending) < limit and submit():
        pass
    for fut in queue:
        spec, ident = pending.pop(fut.key)
        if fut.status == "finished":
            row = fut.result()
        else:
            exc = fut.exception() if fut.status == "error" else "cancelled"
            row = _failed_row(spec, f"its Dask task failed: {type(exc).__name__}: {exc}", ident)
        fut.release()
        record(row, None)
        stop.check()
        while len(pending) < limit and submit():
            pass


def _work(
    spec: RunSpec, keep_result: bool, run_fn: RunFn | None = None
) -> tuple[dict[str, Any], RunResult | None]:
    """One run in this process: (row, result or None); a failure is a failed row, never an exception."""
    kind, payload, result = _attempt(spec, keep_result, run_fn, None)
    if kind == "row":
        return payload, result
    return _failed_row(spec, payload), None


# -- worker processes ----------------------------------------------------------------------------


def _die_with_parent(parent_pid: int, use_pdeathsig: bool = True) -> None:
    """Make this worker exit when its parent dies, however it dies.

    On Linux the kernel sends SIGKILL at the parent's death (PR_SET_PDEATHSIG); everywhere, a
    daemon thread polls ``os.getppid()`` every WATCHDOG_PERIOD and exits once it changes.
    """
    if use_pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:  # reparented: the parent is gone
                os._exit(70)
            time.sleep(WATCHDOG_PERIOD)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def start_method() -> str:
    """'fork' on Linux when this process runs a single thread, else 'spawn' (or :data:`START_METHOD`).

    Forking a process in which another thread runs can copy a lock that thread holds, and
    deadlock the child; a spawned worker (a fresh interpreter) has no such risk but spends about
    a second importing what a forked one inherits.
    """
    if START_METHOD is not None:
        return START_METHOD
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _worker_main(
    conn: Any, run_fn: RunFn | None, parent_pid: int, inherited_fds: tuple[int, ...] = ()
) -> None:
    """A worker: receive (index, spec, keep_result, ident), send (index, kind, payload, result).

    ``inherited_fds``: a forked worker's copies of the parent's other descriptors (the folder
    lock, the pipes of the other workers), closed first. A forked worker also inherits the
    parent's SIGTERM handler, reset here to the default (SIGTERM ends a worker at once).
    """
    for fd in inherited_fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _die_with_parent(parent_pid)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        index, spec, keep_result, ident = task
        kind, payload, result = _attempt(spec, keep_result, run_fn, ident)
        try:
            conn.send((index, kind, payload, result))
        except (EOFError, OSError):
            return
        except Exception as exc:  # the result does not pickle: the row alone still tells the story
            reason = f"the result could not be sent to the parent: {type(exc).__name__}: {exc}"
            try:
                conn.send((index, "row", payload, None) if kind == "row" else (index, "failed", reason, None))
            except (EOFError, OSError):
                return


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT while a worker is started, so the child starts with it blocked (and ignores it)."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """The environment a worker starts with: MUJOCO_GL=disable unless the user set MUJOCO_GL.

    Workers never render, and without it MuJoCo's import runs GLFW's version probe, a
    subprocess that prints a traceback on the sweep's stderr when its worker is killed mid-import.
    """
    if "MUJOCO_GL" in os.environ:
        yield
        return
    os.environ["MUJOCO_GL"] = "disable"
    try:
        yield
    finally:
        os.environ.pop("MUJOCO_GL", None)


class _Worker:
    """One worker process and the parent's end of its pipe; runs one task at a time.

    ``others``: the workers already running, whose pipe ends a forked worker closes.
    """

    def __init__(self, run_fn: RunFn | None, others: Sequence[_Worker] = ()) -> None:
        method = start_method()
        ctx = multiprocessing.get_context(method)
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        inherited: tuple[int, ...] = ()
        if method == "fork":  # every one open here now, so none is the child's own end
            inherited = (parent_conn.fileno(), *sorted(_PARENT_ONLY_FDS)) + tuple(
                fd for w in others if not w.conn.closed for fd in (w.conn.fileno(), w.process.sentinel)
            )
        self.process = ctx.Process(
            target=_worker_main,
            args=(child_conn, run_fn, os.getpid(), inherited),
            daemon=True,
            name="sweep-worker",
        )
        try:
            with _sigint_blocked(), _worker_environment():
                self.process.start()
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            parent_conn.close()
            raise ConfigError(
                f"run_fn: must be a module-level function to be sent to worker processes ({exc}); "
                "or sweep with jobs=1"
            ) from None
        finally:
            child_conn.close()
        self.conn = parent_conn
        self.task: int | None = None

    def give(self, index: int, message: tuple) -> bool:
        """Send a task; False if the worker is gone (the task is not counted as started)."""
        try:
            self.conn.send(message)
        except (EOFError, OSError):
            return False
        self.task = index
        return True

    def receive(self) -> tuple[str, Any] | None:
        """('message', msg), ('unreadable', reason), ('dead', exit description) or None (nothing yet)."""
        try:
            if not self.conn.poll():
                return None if self.process.is_alive() else ("dead", self.exit_description())
            data = self.conn.recv_bytes()
        except (EOFError, OSError):
            return "dead", self.exit_description()
        try:
            return "message", pickle.loads(data)
        except Exception as exc:
            return "unreadable", f"the worker's result could not be read: {type(exc).__name__}: {exc}"

    def exit_description(self) -> str:
        self.process.join(timeout=2.0)
        if self.process.is_alive():  # closed its pipe yet alive: make it dead
            self.process.kill()
            self.process.join(timeout=2.0)
        code = self.process.exitcode
        if code is not None and code < 0:
            with contextlib.suppress(ValueError):
                return f"killed by {signal.Signals(-code).name}"
        return f"exit code {code}"

    def stop(self, now: bool) -> None:
        """Stop the worker: at once (kill) or by asking it to finish."""
        if not now and self.process.is_alive():
            with contextlib.suppress(OSError, EOFError):
                self.conn.send(None)
            self.process.join(timeout=2.0)
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=2.0)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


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


def expected_cost(spec: RunSpec) -> float:
    """A rough relative run time of ``spec``, used only to hand the longest runs out first.

    Plant substeps (``t_end / Tp``) plus, per control sample, one unit and ``N * Nu`` more for a
    predictive controller (its prediction and optimisation grow with both horizons). The order
    of the runs never changes a row; it only balances the workers, whose last runs are then the
    short ones. A spec that cannot be resolved counts 0 (it fails fast).
    """
    try:
        sc = spec.scenario
        options = spec.controller_options()
        horizons = int(options.get("N") or 0) * int(options.get("Nu") or 0)
        return sc.t_end / sc.Tp + sc.n_samples * (1 + horizons)
    except Exception:  # a broken spec: its failed row is recorded by the worker
        return 0.0


def _run_pool(
    tasks: list[tuple[RunSpec, tuple[str, str]]],
    jobs: int,
    run_fn: RunFn | None,
    keep_result: bool,
    record: Callable[[dict[str, Any], RunResult | None], None],
    stop: _StopSignals,
    note: Callable[[str], None],
) -> None:
    """Run tasks in ``jobs`` worker processes, calling ``record(row, result)`` as each finishes.

    The longest tasks (:func:`expected_cost`) are handed out first, so that the workers finish
    together instead of one waiting on a long last run.
    """
    costs = [expected_cost(spec) for spec, _ in tasks]
    pending = deque(sorted(range(len(tasks)), key=lambda i: -costs[i]))  # stable: ties keep grid order
    crashes = [0] * len(tasks)
    workers: list[_Worker] = []

    def accept(worker: _Worker, message: tuple) -> None:
        index, kind, payload, result = message
        worker.task = None
        spec, ident = tasks[index]
        if kind == "row":
            record(payload, result)
        else:
            record(_failed_row(spec, payload, ident), None)

    def drain() -> None:
        """Record every result already sent (never waits)."""
        for w in workers:
            while w.task is not None:
                got = w.receive()
                if got is None or got[0] == "dead":
                    break
                if got[0] == "message":
                    accept(w, got[1])
                else:
                    index, w.task = w.task, None
                    record(_failed_row(tasks[index][0], got[1], tasks[index][1]), None)

    clean = False
    try:
        for _ in range(min(jobs, len(tasks))):
            workers.append(_Worker(run_fn, workers))
        while True:
            for i, w in enumerate(workers):
                while w.task is None and pending:
                    index = pending[0]
                    spec, ident = tasks[index]
                    if w.process.is_alive() and w.give(index, (index, spec, keep_result, ident)):
                        pending.popleft()
                        break
                    w.stop(now=True)  # died while idle: replace it, the task was never started
                    w.close()
                    w = workers[i] = _Worker(run_fn, [o for o in workers if o is not w])
            busy = [w for w in workers if w.task is not None]
            if not busy:
                break
            with stop.armed():
                wait([w.conn for w in busy] + [w.process.sentinel for w in busy])
            for i, w in enumerate(workers):
                if w.task is None:
                    continue
                got = w.receive()
                if got is None:
                    continue
                if got[0] == "message":
                    accept(w, got[1])
                    continue
                index, w.task = w.task, None
                spec, ident = tasks[index]
                if got[0] == "unreadable":
                    record(_failed_row(spec, got[1], ident), None)
                    continue
                crashes[index] += 1
                w.close()
                if crashes[index] >= MAX_CRASHES:
                    reason = (
                        f"worker crashed twice: the worker process running this run died ({got[1]}) "
                        f"on each of {MAX_CRASHES} attempts (out of memory? a segfault in native code?)"
                    )
                    record(_failed_row(spec, reason, ident), None)
                else:
                    note(f"worker process died ({got[1]}) running {ident[1]}; retrying it in a new worker")
                    pending.appendleft(index)
                if pending:
                    workers[i] = _Worker(run_fn, [o for o in workers if o is not w])
        clean = True
    finally:
        if not clean:
            stop.mute()
            with contextlib.suppress(Exception):
                drain()  # results sent before the stop are finished runs: keep them
        for w in workers:
            w.stop(now=not clean)
        if not clean:
            with contextlib.suppress(Exception):
                drain()  # and any sent while the workers were being killed
        for w in workers:
            w.close()


# -- the output folder ---------------------------------------------------------------------------


def _unwritable(out: Path, exc: OSError) -> ConfigError:
    what = exc.strerror or type(exc).__name__
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out) else ""
    return ConfigError(f"out: cannot write to {out}{where}: {what}; choose another --out")


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on the output folder (a second sweep gets a ConfigError at once)."""
    path = out / LOCK_FILE
    if fcntl is None:
        yield
        return
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise _unwritable(out, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            except OSError:
                pid = "unknown"
            os.close(fd)
            raise ConfigError(f"out: {out} is in use by another sweep (pid {pid})") from None
        except OSError as exc:  # a file system without locks (some NFS mounts): go on, unlocked
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(path)
            sys.stderr.write(
                f"warning: cannot lock {path} ({exc.strerror}); make sure no other sweep writes into {out}\n"
            )
            yield
            return
        try:  # the previous holder may have removed the file between our open and flock
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError as exc:
        os.close(fd)
        raise _unwritable(out, exc) from None
    _PARENT_ONLY_FDS.add(fd)
    try:
        yield
    finally:
        _PARENT_ONLY_FDS.discard(fd)
        with contextlib.suppress(OSError):
            os.unlink(path)  # while still holding the lock; a waiting opener re-checks the inode
        os.close(fd)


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
) -> list[dict[str, Any]]:
    """Run every spec (deduplicated), streaming rows to ``out/runs.csv``; returns all rows.

    ``engine``: None (this process and the local pool of ``jobs`` workers) or a started
    :class:`bench.study.dask_engine.DaskEngine` (``sweep --engine dask``), which runs the specs on
    its cluster; the rows are the same.

    Every spec is validated before the output folder is touched. ``jobs`` worker processes run
    in parallel (with ``jobs == 1`` or a single run to do, runs are done in this process); rows
    do not depend on ``jobs``. ``on_result`` receives each finished run's full result in this
    process (e.g. for Rerun logging). ``run_fn`` replaces :func:`bench.runner.run` (tests); with
    ``jobs > 1`` it must be a module-level function (spawned workers receive it pickled).

    Raises ConfigError for a bad folder (another grid's, in use by another sweep, unwritable, an
    unreadable runs.csv with ``resume``) and :class:`SweepInterrupted` on SIGINT/SIGTERM, after
    keeping every finished row.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
        raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
    jobs = int(jobs)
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
                elif jobs == 1 or len(todo) <= 1:
                    for _, spec in todo:
                        with stop.armed():
                            if run_fn is None:
                                row, result = _work(spec, keep_result)
                            else:
                                row, result = _work(spec, keep_result, run_fn)
                        record(row, result)
                else:
                    tasks = [(s, (run_id, s.label())) for run_id, s in todo]
                    _run_pool(tasks, jobs, run_fn, keep_result, record, stop, bar.note)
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
