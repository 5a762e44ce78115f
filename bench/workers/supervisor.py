"""The supervisor in the parent: jobs handed to worker processes, their time limits, liveness, deaths."""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import numbers
import os
import pickle
import signal
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from bench.workers.process import PARENT_ONLY_FDS, environment, sigint_blocked, start_method, worker_main
from models.errors import ConfigError

LIVENESS_TIMEOUT = 10.0  # [s]
"""A busy worker whose heartbeat and CPU time both stand still this long is killed ("timed out")."""
POLL_PERIOD = 0.25  # [s] how often the supervisor looks at its busy workers' clocks
MAX_CLOCK_STEP = 1.0  # [s] the most one look adds to a clock (the parent itself was suspended or busy)
WORKER_START_TIMEOUT = 300.0  # [s] from starting a worker to its first message (a spawned one imports)
RUN_TIMEOUT_FLOOR = 300.0  # [s]
RUN_TIMEOUT_PER_UNIT = 2e-3  # [s] per unit of expected_cost
""":func:`default_timeout` = RUN_TIMEOUT_FLOOR + RUN_TIMEOUT_PER_UNIT * expected_cost. The paper grid's
runs took 2e-6 to 5e-5 s per unit on a loaded 2-core machine (2026-12), the uncompiled kernels about
10x that: the limit is 40x the slowest, and never under 5 minutes."""


# -- a run's cost and time limit ------------------------------------------------------------------


def expected_cost(spec: Any) -> float:
    """A rough relative run time of a :class:`bench.runner.RunSpec`, for scheduling and time limits.

    Plant substeps (``t_end / Tp``) plus, per control sample, one unit and ``N * Nu`` more for a
    predictive controller (its prediction and optimisation grow with both horizons). The sweep
    hands the longest runs out first (the order never changes a row; it only balances the
    workers). A spec that cannot be resolved counts 0 (it fails fast).
    """
    try:
        sc = spec.scenario
        options = spec.controller_options()
        horizons = int(options.get("N") or 0) * int(options.get("Nu") or 0)
        return sc.t_end / sc.Tp + sc.n_samples * (1 + horizons)
    except Exception:  # a broken spec: its failed row is recorded by the worker
        return 0.0


def default_timeout(spec: Any) -> float:
    """A run's time limit [s] without ``--run-timeout``: RUN_TIMEOUT_FLOOR + RUN_TIMEOUT_PER_UNIT * cost."""
    return RUN_TIMEOUT_FLOOR + RUN_TIMEOUT_PER_UNIT * expected_cost(spec)


def check_run_timeout(value: Any) -> float | None:
    """``run_timeout`` / ``--run-timeout``: None (the default per run) or a finite number of seconds > 0."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (0 < float(value) < math.inf):
        raise ConfigError(f"run-timeout: must be a number of seconds > 0 (finite), got {value!r}")
    return float(value)


def _cpu_time(pid: int) -> int | None:
    """User + system time of a process [clock ticks] from /proc, or None where there is no /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (OSError, IndexError, ValueError):
        return None


# -- the supervisor -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """Work for one worker: ``fn(payload)`` yields one output per entry of ``limits``."""

    key: Any
    """The caller's name for the job (given back in its events)."""
    payload: Any
    """What the worker function receives (pickled for a spawned worker)."""
    limits: tuple[float | None, ...]
    """Time allowed for each successive output [s] (None: no limit)."""


@dataclass(frozen=True)
class Event:
    """Something that happened to a job: an output, or why an output will not come.

    ``kind``: 'output' (``value``: the output), 'timeout' (the worker was killed: over the time
    limit or no sign of life), 'died' (the worker process died), 'raised' (the worker function
    raised: ``reason`` is the message or traceback; the rest of the job is abandoned) or
    'unreadable' (the output could not be sent or read; the job goes on). ``part``: the index of
    the output concerned.
    """

    kind: str
    job: Job
    part: int
    value: Any = None
    reason: str = ""


Handler = Callable[[Event], Iterable[Job] | None]
"""Receives each event; returns the jobs to run next (a retry), before any other."""


class _Worker:
    """One worker process, the parent's end of its pipe, its heartbeat and the clocks of its job."""

    def __init__(self, sup: Supervisor, others: Sequence[_Worker]) -> None:
        ctx = multiprocessing.get_context(sup.method)
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        self.heartbeat = ctx.RawArray("q", 2)  # [ticks, numba compilations in progress]
        inherited: tuple[int, ...] = ()
        if sup.method == "fork":  # every one open here now, so none is the child's own end
            inherited = (parent_conn.fileno(), *sorted(PARENT_ONLY_FDS)) + tuple(
                fd for w in others if not w.conn.closed for fd in (w.conn.fileno(), w.process.sentinel)
            )
        self.process = ctx.Process(
            target=worker_main,
            args=(child_conn, sup.fn, sup.init, sup.shrink, self.heartbeat, os.getpid(), inherited),
            daemon=True,
            name=sup.name,
        )
        try:
            with sigint_blocked(), environment(sup.env):
                self.process.start()
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            parent_conn.close()
            raise ConfigError(
                f"{sup.what}: cannot be sent to a spawned worker process ({exc}); "
                "give a module-level function"
            ) from None
        finally:
            child_conn.close()
        self.conn = parent_conn
        self.born = time.monotonic()
        self.ready = False
        self.job: Job | None = None
        self.part = 0
        """Outputs of the job received so far."""
        self.clock = 0.0
        """Time spent on the current output [s] (as watched; not while compiling)."""
        self.quiet = 0.0
        """Time without a sign of life [s]."""
        self._ticks = -1
        self._cpu: int | None = None

    @property
    def name(self) -> str:
        return f"pool-{self.process.pid}"

    def give(self, job: Job) -> bool:
        """Send a job; False if the worker is gone (the job was not started)."""
        if not self.process.is_alive():
            return False
        try:
            self.conn.send(job.payload)
        except (EOFError, OSError):
            return False
        self.job, self.part, self.clock, self.quiet = job, 0, 0.0, 0.0
        return True

    def receive(self) -> tuple | None:
        """The next message, ('dead', exit description), or None while nothing is waiting."""
        try:
            if not self.conn.poll():
                return None if self.process.is_alive() else ("dead", self.exit_description())
            data = self.conn.recv_bytes()
        except (EOFError, OSError):
            return "dead", self.exit_description()
        try:
            return pickle.loads(data)
        except Exception as exc:
            return "unreadable", f"the worker's output could not be read: {type(exc).__name__}: {exc}"

    def watch(self, dt: float) -> None:
        """Advance the clocks by ``dt`` [s] of watching: the output's clock, and the quiet time."""
        ticks = self.heartbeat[0]
        alive = ticks != self._ticks
        self._ticks = ticks
        if not alive:
            cpu = _cpu_time(self.process.pid)
            alive = cpu is not None and cpu != self._cpu
            self._cpu = cpu
        self.quiet = 0.0 if alive else self.quiet + dt
        if self.heartbeat[1] <= 0:
            self.clock += dt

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

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=2.0)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


class Supervisor:
    """Up to ``jobs`` worker processes running :class:`Job` s (see the module docstring).

    Parameters
    ----------
    fn : the worker function, ``fn(payload) -> iterable of outputs`` (module-level, for spawn).
    jobs : the number of worker processes.
    init : run once in each worker before its first job; its value is the worker's hello.
    on_ready : ``on_ready(name, hello)``, in this process, as each worker (also a replacement)
        is ready; it may raise (a version check), which stops :meth:`run`.
    shrink : ``shrink(output, exc)``, in the worker, for an output that does not pickle.
    method : 'fork' or 'spawn' (default :func:`start_method`).
    env : environment variables every worker starts with.
    what : the field named by a ConfigError about the workers ('engine', 'run_fn').
    liveness : :data:`LIVENESS_TIMEOUT` unless given [s].
    """

    def __init__(
        self,
        fn: Callable[[Any], Iterable[Any]],
        jobs: int,
        *,
        init: Callable[[], Any] | None = None,
        on_ready: Callable[[str, Any], None] | None = None,
        shrink: Callable[[Any, Exception], Any] | None = None,
        method: str | None = None,
        env: dict[str, str] | None = None,
        name: str = "worker",
        what: str = "engine",
        liveness: float | None = None,
    ) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
            raise ConfigError(f"jobs: must be a whole number >= 1, got {jobs!r}")
        self.fn, self.jobs, self.init, self.on_ready, self.shrink = fn, int(jobs), init, on_ready, shrink
        self.method = method or start_method()
        self.env = dict(env or {})
        self.name, self.what = name, what
        self.liveness = LIVENESS_TIMEOUT if liveness is None else liveness
        self.workers: list[_Worker] = []
        self._last = time.monotonic()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- starting workers

    def _start_one(self) -> _Worker:
        w = _Worker(self, self.workers)
        self.workers.append(w)
        return w

    def start(self) -> dict[str, Any]:
        """Start every worker, wait until each is ready; their hellos by name (ConfigError if one fails)."""
        while len(self.workers) < self.jobs:
            self._start_one()
        hellos: dict[str, Any] = {}
        for w in self.workers:
            if not w.conn.poll(WORKER_START_TIMEOUT):
                raise ConfigError(
                    f"{self.what}: a pool worker did not start within {WORKER_START_TIMEOUT:g} s"
                )
            got = w.receive()
            self._ready(w, got)
            hellos[w.name] = got[1]
        return hellos

    def _ready(self, w: _Worker, got: tuple | None) -> None:
        """Handle a worker's first message: ready, or why it could not start (a ConfigError)."""
        kind = got[0] if got else "dead"
        if kind == "failed":
            raise ConfigError(f"{self.what}: a pool worker failed to start: {got[1]}")
        if kind != "ready":
            detail = got[1] if got and kind == "dead" else f"unexpected message {kind!r}"
            raise ConfigError(f"{self.what}: a pool worker died while starting ({detail})")
        w.ready = True
        if self.on_ready is not None:
            self.on_ready(w.name, got[1])

    def _drop(self, w: _Worker) -> None:
        w.kill()
        w.close()
        self.workers.remove(w)

    # -- running jobs

    def run(
        self,
        work: Iterable[Job],
        handle: Handler,
        armed: Callable[[], contextlib.AbstractContextManager] | None = None,
    ) -> None:
        """Run every job of ``work`` (pulled lazily, as workers are free), calling ``handle`` per event.

        ``armed()``: the context in which the supervisor waits for its workers, where the caller's
        signal handlers may raise (every other moment only notes a signal: see bench.sweep).
        """
        armed = armed or contextlib.nullcontext
        source = iter(work)
        front: deque[Job] = deque()
        exhausted = False

        def take() -> Job | None:
            nonlocal exhausted
            if front:
                return front.popleft()
            if exhausted:
                return None
            job = next(source, None)
            exhausted = job is None
            return job

        def dispatch(event: Event) -> None:
            again = handle(event)
            if again:
                front.extendleft(reversed(list(again)))

        try:
            while True:
                while True:  # hand out jobs: to idle workers, then to new ones up to `jobs`
                    idle = next((w for w in self.workers if w.job is None), None)
                    if idle is None and len(self.workers) >= self.jobs:
                        break
                    job = take()
                    if job is None:
                        break
                    w = idle or self._start_one()
                    if not w.give(job):  # died while idle: the job never started
                        front.appendleft(job)
                        self._drop(w)
                busy = [w for w in self.workers if w.job is not None]
                if not busy:
                    if front or not exhausted:
                        continue
                    return
                with armed():
                    wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=POLL_PERIOD)
                now = time.monotonic()
                dt = min(now - self._last, MAX_CLOCK_STEP)
                self._last = now
                for w in busy:
                    self._service(w, dt, dispatch)
        except BaseException:
            self._abort(handle)
            raise

    def _service(self, w: _Worker, dt: float, dispatch: Callable[[Event], None]) -> None:
        """Read every message of a busy worker, then check its clocks."""
        while w.job is not None:
            got = w.receive()
            if got is None:
                break
            kind, job = got[0], w.job
            if not w.ready and kind in ("ready", "failed"):
                self._ready(w, got)
            elif kind == "out":
                w.part, w.clock = w.part + 1, 0.0
                dispatch(Event("output", job, w.part - 1, got[1]))
            elif kind == "unreadable":
                w.part, w.clock = w.part + 1, 0.0
                dispatch(Event("unreadable", job, w.part - 1, reason=got[1]))
            elif kind in ("end", "raised"):
                w.job = None
                if kind == "raised":
                    dispatch(Event("raised", job, w.part, reason=got[1]))
            elif kind == "dead":
                self._drop(w)
                w.job = None
                dispatch(Event("died", job, w.part, reason=got[1]))
                return
        if w.job is None:
            return
        job = w.job
        if not w.ready:
            if time.monotonic() - w.born > WORKER_START_TIMEOUT:
                self._drop(w)
                w.job = None
                dispatch(
                    Event("died", job, w.part, reason=f"did not start within {WORKER_START_TIMEOUT:g} s")
                )
            return
        w.watch(dt)
        limit = job.limits[min(w.part, len(job.limits) - 1)] if job.limits else None
        if w.quiet > self.liveness:
            reason = (
                f"timed out: the worker process gave no sign of life for {self.liveness:g} s "
                "(stopped, e.g. by SIGSTOP, or frozen); it was killed and replaced"
            )
        elif limit is not None and w.clock > limit:
            reason = (
                f"timed out after {limit:g} s (the run's time limit; --run-timeout S changes it); "
                "its worker process was killed and replaced"
            )
        else:
            return
        self._drop(w)
        w.job = None
        dispatch(Event("timeout", job, w.part, reason=reason))

    def _abort(self, handle: Handler) -> None:
        """After an exception: hand over the outputs already sent, kill every worker, hand over the rest."""

        def drain() -> None:
            for w in list(self.workers):
                while w.job is not None:
                    got = w.receive()
                    if got is None or got[0] == "dead":
                        break
                    if got[0] == "out":
                        w.part += 1
                        with contextlib.suppress(BaseException):
                            handle(Event("output", w.job, w.part - 1, got[1]))
                    elif got[0] in ("end", "raised"):
                        w.job = None

        try:
            drain()  # outputs sent before the stop are finished runs: keep them
        finally:
            try:
                for w in self.workers:
                    w.kill()
            finally:
                with contextlib.suppress(BaseException):
                    drain()  # and any sent while the workers were being killed
                self.close()

    def close(self) -> None:
        """Stop every worker (asked first, killed after 2 s)."""
        workers, self.workers = self.workers, []
        for w in workers:
            with contextlib.suppress(OSError, EOFError):
                if w.process.is_alive():
                    w.conn.send(None)
        deadline = time.monotonic() + 2.0
        for w in workers:
            w.process.join(timeout=max(0.0, deadline - time.monotonic()))
            w.kill()
            w.close()
