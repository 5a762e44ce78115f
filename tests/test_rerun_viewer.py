"""Tests of bench/rerun/viewer.py: `bench view` says in one line why it cannot show a file; exit non-zero."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.rerun import viewer
from models.errors import EddmError

pytest_plugins = ("tests.rerun_runs",)  # the fixtures results, files and panda

REPO = Path(__file__).resolve().parents[1]


def _view(*args: str, **env: str | None) -> subprocess.CompletedProcess:
    """``python -m bench view ARGS`` in the checkout, with ``env`` changes (None unsets)."""
    environ = dict(os.environ)
    for key, value in env.items():
        environ.pop(key, None)
        if value is not None:
            environ[key] = value
    cmd = [sys.executable, "-m", "bench", "view", *args]
    return subprocess.run(cmd, cwd=REPO, env=environ, capture_output=True, text=True, timeout=300)


def _one_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_missing_file_folder_and_non_recording_are_bad_input(tmp_path):
    """No file, a folder, an empty file and a text file: exit 2, one line saying what the path is."""
    (tmp_path / "notes.rrd").write_text("not a recording\n")
    (tmp_path / "empty.rrd").write_bytes(b"")
    for name, says in (
        ("nothing.rrd", "no Rerun file at"),
        (".", "is a folder"),
        ("empty.rrd", "is an empty file"),
        ("notes.rrd", "is not a Rerun recording"),
    ):
        proc = _view(str(tmp_path / name))
        assert proc.returncode == 2, (name, proc.stderr)
        assert says in _one_line(proc)
    with pytest.raises(EddmError, match="no Rerun file"):
        viewer.view(tmp_path / "nothing.rrd")


def test_no_display_is_exit_3_with_what_to_do(files):
    """Without DISPLAY or WAYLAND_DISPLAY the viewer is not started: exit 3, one line naming the way out."""
    if sys.platform in ("darwin", "win32"):
        pytest.skip("a window needs no DISPLAY here")
    proc = _view(str(files["ctc-pid"]), DISPLAY=None, WAYLAND_DISPLAY=None, WAYLAND_SOCKET=None)
    assert proc.returncode == viewer.EXIT_NO_VIEWER == 3
    line = _one_line(proc)
    assert "no display" in line and "--screenshot" in line and "xvfb-run" in line


def test_a_display_that_cannot_be_opened_is_exit_3(files):
    """A DISPLAY with no X server behind it: the viewer fails, `view` exits 3 with its error in one line."""
    if sys.platform in ("darwin", "win32"):
        pytest.skip("no X11 here")
    proc = _view(str(files["ctc-pid"]), DISPLAY=":97", WAYLAND_DISPLAY=None, WAYLAND_SOCKET=None)
    assert proc.returncode == 3, proc.stderr
    line = _one_line(proc)
    assert "the Rerun viewer could not start (exit " in line


def test_bad_screenshot_arguments_are_bad_input(files, tmp_path):
    """A --screenshot that is not a .png, or a --size out of range: exit 2 before any viewer starts."""
    proc = _view(str(files["ctc-pid"]), "--screenshot", str(tmp_path / "x.jpg"))
    assert proc.returncode == 2 and "screenshot: must be a .png" in _one_line(proc)
    proc = _view(str(files["ctc-pid"]), "--screenshot", str(tmp_path / "x.png"), "--size", "10x10")
    assert proc.returncode == 2 and "size: must be WIDTHxHEIGHT" in _one_line(proc)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run (apt-get install xvfb)")
def test_screenshot_without_a_display_is_a_small_png(files, tmp_path):
    """`view FILE --screenshot PNG` without a display draws the recording under xvfb-run into a PNG."""
    pytest.importorskip("PIL", reason="Pillow shrinks the screenshot (the figures extra)")
    from PIL import Image

    out = tmp_path / "shot.png"
    proc = _view(str(files["mpc-npla"]), "--screenshot", str(out), "--size", "800x500", DISPLAY=None)
    assert proc.returncode == 0, proc.stderr
    with Image.open(out) as im:
        assert im.size == (800, 500)
        colours = im.convert("RGB").getcolors(maxcolors=1 << 16)
    assert colours is not None and len(colours) > 20  # not a blank window
    assert not list(tmp_path.glob(".*.full.png"))
