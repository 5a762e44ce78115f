"""The lock that gives an output folder to one sweep or study at a time (``flock`` on a file in it)."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no folder lock
    fcntl = None  # type: ignore[assignment]

from bench.workers import PARENT_ONLY_FDS
from models.errors import ConfigError


def unwritable(out: Path, exc: OSError) -> ConfigError:
    """The one-line error for an output folder that cannot be written."""
    what = exc.strerror or type(exc).__name__
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out) else ""
    return ConfigError(f"out: cannot write to {out}{where}: {what}; choose another --out")


@contextlib.contextmanager
def hold(out: Path, lock_file: str, holder: str) -> Iterator[None]:
    """Hold an exclusive lock on ``out / lock_file`` (a second holder gets a ConfigError at once).

    The file holds this process's pid, named in the error; it is removed on release, while still
    locked, and an opener that locked a removed file tries again. On a file system without locks
    (some NFS mounts) a warning is printed and the folder is used unlocked. The descriptor is in
    :data:`bench.workers.PARENT_ONLY_FDS`: a forked worker does not keep the lock.
    """
    out = Path(out)
    path = out / lock_file
    if fcntl is None:
        yield
        return
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise unwritable(out, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            except OSError:
                pid = "unknown"
            os.close(fd)
            raise ConfigError(f"out: {out} is in use by another {holder} (pid {pid})") from None
        except OSError as exc:  # a file system without locks: go on, unlocked
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(path)
            sys.stderr.write(
                f"warning: cannot lock {path} ({exc.strerror}); "
                f"make sure no other {holder} writes into {out}\n"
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
        raise unwritable(out, exc) from None
    PARENT_ONLY_FDS.add(fd)
    try:
        yield
    finally:
        PARENT_ONLY_FDS.discard(fd)
        with contextlib.suppress(OSError):
            os.unlink(path)  # while still holding the lock; a waiting opener re-checks the inode
        os.close(fd)
