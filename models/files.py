"""Users' input files (grids, studies, delay traces, MJCF arms): regular files only, capped, one-line errors.

A FIFO, a device such as ``/dev/zero`` or a folder given where a file is read would block or
never end; each is refused with a :class:`models.errors.ConfigError` naming the field, before
anything is read. The file is opened without blocking and checked on the open descriptor, so a
path swapped after the check cannot slip through.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from models.errors import ConfigError

MAX_TEXT_BYTES = 16 * 2**20
"""Largest grid or study file read [bytes] (16 MiB; the 20 000-run grid limit needs far less)."""
MAX_TRACE_BYTES = 256 * 2**20
"""Largest delay trace read [bytes] (256 MiB: a 600 s run at Tc = 1e-4 s has 6e6 lines)."""

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _os_error(field: str, path: str, exc: OSError) -> ConfigError:
    if isinstance(exc, FileNotFoundError):
        return ConfigError(f"{field}: cannot read {path}: no such file")
    return ConfigError(f"{field}: cannot read {path}: {exc.strerror or exc}")


def check_regular_file(path: str | os.PathLike[str], field: str) -> Path:
    """``path`` if it names a regular file (symlinks followed), else a ConfigError naming ``field``.

    For files read by another library (MuJoCo's MJCF parser); :func:`read_text` checks and reads.
    """
    p = str(path)
    try:
        st = os.stat(p)
    except OSError as exc:  # missing, a symlink loop (ELOOP), a name too long, no permission
        raise _os_error(field, p, exc) from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{field}: {p} is {_kind(st.st_mode)}, not a regular file; give a file")
    return Path(p)


def read_bytes(path: str | os.PathLike[str], field: str, max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes``; else a ConfigError naming ``field``."""
    p = str(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)  # O_NONBLOCK: opening a FIFO returns at once instead of waiting for a writer
    except OSError as exc:
        raise _os_error(field, p, exc) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{field}: {p} is {_kind(st.st_mode)}, not a regular file; give a file")
        if st.st_size > max_bytes:
            raise ConfigError(f"{field}: {p} is {st.st_size:,} bytes, more than the limit of {max_bytes:,}")
        chunks: list[bytes] = []
        size = 0
        while size <= max_bytes:  # a file that grows while read is still cut at the limit
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > max_bytes:
            raise ConfigError(f"{field}: {p} is more than the limit of {max_bytes:,} bytes")
        return b"".join(chunks)
    except OSError as exc:
        raise _os_error(field, p, exc) from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike[str], field: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of the regular file ``path`` (see :func:`read_bytes`)."""
    data = read_bytes(path, field, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{field}: {path} is not UTF-8 text (byte {exc.start})") from None
