"""The Rerun viewer on a recording file: the file checked, the display checked, and screenshots without one.

:func:`view` opens the viewer of this environment's rerun-sdk and raises :class:`ViewerError`
(one line: why, and what to do instead) when it cannot start, e.g. on a machine without a
display. :func:`screenshot` takes a picture of a recording's default layout, under ``xvfb-run``
when there is no display.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections import deque
from pathlib import Path

from bench.rerun.sdk import viewer_cli
from models.errors import EddmError

EXIT_NO_VIEWER = 3
"""Exit code of ``python -m bench view`` when the viewer cannot start (bad input is 2)."""
RRD_MAGIC = (b"RRF0", b"RRF1", b"RRF2")
"""The first four bytes of a Rerun file (.rrd recording or .rbl blueprint), by format version."""
SCREENSHOT_SIZE = (1600, 1000)
"""Default window of a screenshot [logical pixels]."""
SCREENSHOT_TIMEOUT = 300.0  # [s] a software-rendered screenshot takes 10-40 s on a loaded 2-core machine
NO_DISPLAY_HINT = (
    "use --rrd and open the file on a machine with a screen, run under xvfb-run, "
    "or take a picture with `python -m bench view FILE --screenshot shot.png`"
)


class ViewerError(EddmError):
    """The viewer cannot start here (no display, or it failed to start); the message says why."""


def check_recording(path: str | Path) -> Path:
    """``path`` as a Path if it is a Rerun file, else an EddmError saying what it is instead."""
    p = Path(path)
    write_one = "write one with `python -m bench run --algo ctc-pid --rrd run.rrd`"
    if p.is_dir():
        raise EddmError(f"view: {p} is a folder, not a Rerun file; pass the .rrd written by run --rrd")
    if not p.is_file():
        raise EddmError(f"view: no Rerun file at {p}; {write_one}")
    try:
        with p.open("rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise EddmError(f"view: cannot read {p}: {exc.strerror or exc}") from None
    if head not in RRD_MAGIC:
        what = "an empty file" if not head else "not a Rerun recording (no RRF header)"
        raise EddmError(f"view: {p} is {what}; {write_one}")
    return p


def display_problem() -> str | None:
    """Why no window can open here (Linux and other X11/Wayland systems without a display), or None."""
    if sys.platform in ("darwin", "win32"):
        return None
    if any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"


def _last_error(lines: list[str]) -> str:
    """The viewer's last error line, without colour codes (or its last line)."""
    plain = [re.sub(r"\x1b\[[0-9;]*m", "", line).strip() for line in lines]
    plain = [line for line in plain if line]
    errors = [line for line in plain if line.startswith("Error") or " ERROR " in line]
    text = (errors or plain or ["no message"])[-1]
    text = re.sub(r"\s+at \S+\.rs:\d+:", ":", text)  # the Rust source location of the error
    return text if len(text) <= 240 else text[:237] + "..."


def _failure(rc: int, lines: list[str]) -> ViewerError:
    message = _last_error(lines)
    hint = ""
    if re.search(r"X server|DISPLAY|WAYLAND|winit|EventLoop", message):
        hint = f" (DISPLAY={os.environ.get('DISPLAY', '')!r}); {NO_DISPLAY_HINT}"
    return ViewerError(f"view: the Rerun viewer could not start (exit {rc}): {message}{hint}")


def view(path: str | Path) -> int:
    """Open the Rerun viewer (of this environment's rerun-sdk) on a recording; 0 when it is closed.

    Raises EddmError when ``path`` is not a Rerun file, ViewerError when the viewer cannot
    start (checked before starting it when there is no display). The viewer's log is kept from
    the terminal; its last error line is in the exception.
    """
    p = check_recording(path)
    why = display_problem()
    if why:
        raise ViewerError(f"view: {why}: {NO_DISPLAY_HINT}")
    proc = subprocess.Popen([*viewer_cli(), str(p)], stderr=subprocess.PIPE, text=True, errors="replace")
    assert proc.stderr is not None
    tail: deque[str] = deque(maxlen=50)
    for line in proc.stderr:  # read as it comes: the viewer may run for hours
        tail.append(line)
    rc = proc.wait()
    if rc != 0:
        raise _failure(rc, list(tail))
    return 0


def parse_size(text: str) -> tuple[int, int]:
    """'1600x1000' -> (1600, 1000) [logical pixels], each in [320, 4000]."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or not all(320 <= int(v) <= 4000 for v in m.groups()):
        raise EddmError(f"size: must be WIDTHxHEIGHT in logical pixels, each in [320, 4000], got {text!r}")
    return int(m.group(1)), int(m.group(2))


def screenshot(path: str | Path, png: str | Path, size: tuple[int, int] = SCREENSHOT_SIZE) -> Path:
    """A PNG of the viewer showing ``path`` in its default layout, ``size`` logical pixels; returns ``png``.

    Without a display the viewer runs under ``xvfb-run`` on a screen twice the window's size: the
    pointer starts at the screen's centre, outside the window, so no hover tooltip is drawn. The
    viewer renders at two pixels per point; with Pillow the picture is scaled back to ``size``
    and stored with a 256-colour palette (about 5x smaller). The picture is taken once the
    recording is loaded; the time cursor is wherever playback has reached by then.
    """
    p = check_recording(path)
    out = Path(png)
    if out.suffix.lower() != ".png":
        raise EddmError(f"screenshot: must be a .png file, got {str(out)!r}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EddmError(f"screenshot: cannot write {out}: {exc.strerror or exc}") from None
    w, h = size
    tmp = out.with_name(f".{out.stem}.full.png")
    cmd = [*viewer_cli(), str(p), "--screenshot-to", str(tmp), "--window-size", f"{w}x{h}"]
    if display_problem():
        xvfb = shutil.which("xvfb-run")
        if xvfb is None:
            raise ViewerError(
                "view: no display and no xvfb-run for --screenshot; apt-get install xvfb libgl1-mesa-dri "
                "mesa-vulkan-drivers, or take the picture on a machine with a screen"
            )
        cmd = [xvfb, "-a", "-s", f"-screen 0 {2 * w + 2}x{2 * h + 2}x24", *cmd]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, errors="replace", timeout=SCREENSHOT_TIMEOUT
        )
    except subprocess.TimeoutExpired:
        tmp.unlink(missing_ok=True)
        raise ViewerError(
            f"view: no screenshot within {SCREENSHOT_TIMEOUT:g} s; the viewer was stopped"
        ) from None
    if proc.returncode != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        raise _failure(proc.returncode, proc.stderr.splitlines())
    _shrink(tmp, out, size)
    return out


def _shrink(full: Path, out: Path, size: tuple[int, int]) -> None:
    """``full`` scaled to ``size`` with a 256-colour palette into ``out`` (Pillow), else moved as it is."""
    try:
        from PIL import Image
    except ImportError:
        print(
            f"(Pillow is not installed: {out} keeps the viewer's {2 * size[0]}x{2 * size[1]} pixels; "
            "pip install pillow to shrink it)",
            file=sys.stderr,
        )
        full.replace(out)
        return
    with Image.open(full) as im:
        small = im.convert("RGB").resize(size, Image.Resampling.LANCZOS)
    small.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    full.unlink()
