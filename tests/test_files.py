"""Input files: only regular files are read, at once and capped; a FIFO, device, folder or loop: one line."""

from __future__ import annotations

import os
import threading
import time

import pytest

from models.errors import ConfigError
from models.files import check_regular_file, read_bytes, read_text


def test_a_regular_file_is_read_whole(tmp_path):
    """The text of a regular file comes back unchanged, through a symlink too."""
    path = tmp_path / "g.toml"
    path.write_text("name = 'x'\n# é\n")
    (tmp_path / "link").symlink_to(path)
    assert read_text(path, "grid") == read_text(tmp_path / "link", "grid") == "name = 'x'\n# é\n"
    assert check_regular_file(tmp_path / "link", "robot") == tmp_path / "link"


def test_a_fifo_is_refused_at_once_without_a_writer(tmp_path):
    """Reading a FIFO nobody writes to would block for ever: it is refused within a second instead."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    done: list[str] = []

    def attempt() -> None:
        try:
            read_text(fifo, "delay_trace")
        except ConfigError as exc:
            done.append(str(exc))

    worker = threading.Thread(target=attempt, daemon=True)
    t0 = time.perf_counter()
    worker.start()
    worker.join(5.0)
    assert done and time.perf_counter() - t0 < 1.0
    assert done[0] == f"delay_trace: {fifo} is a FIFO (named pipe), not a regular file; give a file"
    with pytest.raises(ConfigError, match="FIFO"):
        check_regular_file(fifo, "robot")


@pytest.mark.parametrize(
    "name,kind", [("/dev/zero", "a character device"), ("/dev/null", "a character device"), (".", "a folder")]
)
def test_devices_and_folders_are_refused(tmp_path, name, kind):
    """/dev/zero (endless) and folders are named for what they are."""
    path = tmp_path if name == "." else name
    with pytest.raises(ConfigError, match=f"^grid: {path} is {kind}, not a regular file"):
        read_text(path, "grid")
    with pytest.raises(ConfigError, match=kind):
        check_regular_file(path, "robot")


def test_missing_looping_and_oversized_files_are_one_line(tmp_path):
    """A missing file, a symlink loop, a file over the cap and bytes that are not UTF-8 each give one line."""
    with pytest.raises(ConfigError, match="^study: cannot read .*nowhere: no such file$"):
        read_text(tmp_path / "nowhere", "study")
    (tmp_path / "a").symlink_to("b")
    (tmp_path / "b").symlink_to("a")
    with pytest.raises(ConfigError, match="^grid: cannot read .*a: Too many levels of symbolic links$"):
        read_text(tmp_path / "a", "grid")
    with pytest.raises(ConfigError, match="^robot: cannot read .*a: Too many levels"):
        check_regular_file(tmp_path / "a", "robot")
    big = tmp_path / "big"
    big.write_bytes(b"1\n" * 600)
    with pytest.raises(
        ConfigError, match="^delay_trace: .*big is 1,200 bytes, more than the limit of 1,000$"
    ):
        read_bytes(big, "delay_trace", max_bytes=1000)
    assert len(read_bytes(big, "delay_trace", max_bytes=1200)) == 1200
    (tmp_path / "bin").write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match="is not UTF-8 text"):
        read_text(tmp_path / "bin", "grid")
