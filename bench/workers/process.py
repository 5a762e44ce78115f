"""Inside a worker process: how it starts, its signals and environment, its heartbeat, its message loop."""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from models.errors import ConfigError

WATCHDOG_PERIOD = 0.2  # [s] how often a worker checks that its parent is alive, and ticks its heartbeat
START_METHOD: str | None = None
"""How worker processes start: None (default) as :func:`start_method` decides, or 'fork' or
'spawn' to force one (tests)."""
PARENT_ONLY_FDS: set[int] = set()
"""File descriptors this process holds that a forked worker must not keep (the folder locks)."""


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


def die_with_parent(parent_pid: int, use_pdeathsig: bool = True, heartbeat: Any = None) -> None:
    """Make this process exit when its parent dies, however it dies; tick ``heartbeat[0]`` meanwhile.

    On Linux the kernel sends SIGKILL at the parent's death (PR_SET_PDEATHSIG); everywhere, a
    daemon thread polls ``os.getppid()`` every WATCHDOG_PERIOD and exits once it changes. The same
    thread increments ``heartbeat[0]`` (a shared array) each time: the supervisor's liveness check.
    """
    if use_pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:  # reparented: the parent is gone
                os._exit(70)
            if heartbeat is not None:
                heartbeat[0] += 1
            time.sleep(WATCHDOG_PERIOD)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _watch_compilation(heartbeat: Any) -> None:
    """Keep ``heartbeat[1]`` > 0 while numba compiles or loads a kernel here (the run clock stops)."""
    try:
        from numba.core import event
    except ImportError:  # no numba: nothing is compiled
        return

    class Compiling(event.Listener):
        def on_start(self, ev: Any) -> None:
            heartbeat[1] += 1

        def on_end(self, ev: Any) -> None:
            heartbeat[1] -= 1

    event.register("numba:compiler_lock", Compiling())


def _send(conn: Any, message: tuple) -> bool:
    try:
        conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
    except (EOFError, OSError):
        return False
    return True


def _send_output(conn: Any, value: Any, shrink: Callable[[Any, Exception], Any] | None) -> bool:
    """Send one output; one that does not pickle is sent as ``shrink(value, exc)``, else as the reason."""
    try:
        data = pickle.dumps(("out", value), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:
        reason = f"the output could not be sent to the parent: {type(exc).__name__}: {exc}"
        try:
            data = pickle.dumps(("out", shrink(value, exc)) if shrink else ("unreadable", reason))
        except Exception:
            data = pickle.dumps(("unreadable", reason))
    try:
        conn.send_bytes(data)
    except (EOFError, OSError):
        return False
    return True


def worker_main(
    conn: Any,
    fn: Callable[[Any], Iterable[Any]],
    init: Callable[[], Any] | None,
    shrink: Callable[[Any, Exception], Any] | None,
    heartbeat: Any,
    parent_pid: int,
    inherited_fds: tuple[int, ...] = (),
) -> None:
    """A worker: ``init()`` once (its value is the 'ready' message), then for each job every output of
    ``fn(payload)`` as an 'out' message and an 'end'; an exception of ``fn`` is a 'raised' message.

    ``inherited_fds``: a forked worker's copies of the parent's other descriptors, closed first. A
    forked worker also inherits the parent's SIGTERM handler, reset here to the default.
    """
    for fd in inherited_fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    die_with_parent(parent_pid, heartbeat=heartbeat)
    _watch_compilation(heartbeat)
    try:
        hello = init() if init is not None else None
    except Exception as exc:
        _send(conn, ("failed", f"{type(exc).__name__}: {exc}"))
        return
    if not _send(conn, ("ready", hello)):
        return
    while True:
        try:
            payload = conn.recv()
        except (EOFError, OSError):
            return
        if payload is None:
            return
        try:
            for value in fn(payload):
                if not _send_output(conn, value, shrink):
                    return
        except Exception as exc:
            text = str(exc) if isinstance(exc, ConfigError) else traceback.format_exc(limit=8)
            if not _send(conn, ("raised", text)):
                return
            continue
        if not _send(conn, ("end", None)):
            return


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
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
def environment(forced: dict[str, str]) -> Iterator[None]:
    """The environment a worker starts with: ``forced``, and MUJOCO_GL=disable unless the user set it."""
    changes = {**({} if "MUJOCO_GL" in os.environ else {"MUJOCO_GL": "disable"}), **forced}
    saved = {k: os.environ.get(k) for k in changes}
    os.environ.update(changes)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
