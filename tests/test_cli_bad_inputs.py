"""Every bad input to the CLI is one line on stderr, exit code 2, no traceback, and nothing written.

Table-driven: each case runs ``python -m bench ...`` as a subprocess in a fresh temporary folder
holding a file ``afile``, a folder ``adir``, a FIFO ``fifo``, a symlink loop ``loop1`` <-> ``loop2``,
two broken MJCF arms (``nan.xml``: a NaN mass, ``force.xml``: a forcerange of 1e300), a valid study
``s.toml`` and, for grid cases, ``g.toml``; the folder must be unchanged afterwards (no output
folder, no results/, no .rrd, no MUJOCO_LOG.TXT). Issue 17's hostile inputs are here by class:
ignored options, names that escape results/, non-regular files, the memory cap, tracebacks.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

LONG = ["--algo", "mpc-no", "--t-end", "600"]
"""A run of minutes: a --rrd checked only after the run would hit the subprocess timeout."""
SHORT = 't_end = 0.65\nlevels = "0,0;0.1,0.1"\nt_changes = [0.05]\nt_move = 0.1\n'
"""A valid short scenario for grid cases (so that only the bad value is wrong), checked: it lasts 0.5 s
after its move."""
HUGE = "1" + "0" * 400
"""An integer beyond the float range (TOML and --set values allow any integer)."""
TEN = "[" + ", ".join(str(i) for i in range(1, 11)) + "]"
ARM = """<mujoco model="bad">
  <worldbody>
    <body name="link1">
      <joint name="j1" axis="0 0 1"/>
      <inertial pos="0.2 0 0" mass="MASS" diaginertia="0.01 0.01 0.01"/>
    </body>
  </worldbody>
  <actuator><motor name="a1" joint="j1" forcerange="-LIMIT LIMIT"/></actuator>
</mujoco>
"""
"""A one-joint arm; MASS and LIMIT are replaced by the broken values."""
STUDY = (
    'name = "s"\nalgorithms = ["ctc-pid"]\n[[scenarios]]\n' + SHORT
    + "[montecarlo]\nsamples = 1\nseed = 1\n[montecarlo.model]\nscale = 1.1\n"
)
"""A valid one-algorithm study (so that only the option is wrong)."""

RUN = [
    ("unknown algo", ["--algo", "mpc-xx"], "algo"),
    ("unknown robot", ["--algo", "ctc-pid", "--robot", "nosuch"], "robot"),
    ("missing mjcf", ["--algo", "ctc-pid", "--robot", "mjcf:/nonexistent.xml"], "robot"),
    ("payload 1e300", ["--algo", "ctc-pid", "--dist", "payload:1e300"], "payload"),
    ("payload nan", ["--algo", "ctc-pid", "--dist", "payload:nan"], "payload"),
    ("payload negative", ["--algo", "ctc-pid", "--dist", "payload:-1"], "payload"),
    ("unknown dist", ["--algo", "mpc-npln", "--dist", "Cf+Q"], "dist"),
    ("t-end 1e9", ["--algo", "ctc-pid", "--t-end", "1e9"], "t_end"),
    ("t-end nan", ["--algo", "ctc-pid", "--t-end", "nan"], "t_end"),
    ("t-end 0", ["--algo", "ctc-pid", "--t-end", "0"], "t_end"),
    ("tc not a multiple of Tp", ["--algo", "ctc-pid", "--tc", "0.00015"], "Tc"),
    ("tc inf", ["--algo", "ctc-pid", "--tc", "inf"], "tc"),
    ("delay 1e9", ["--algo", "ctc-pid", "--delay", "1000000000"], "delay"),
    ("delay 1001", ["--algo", "ctc-pid", "--delay", "1001"], "delay"),
    (
        "ctc delay longer than the run",
        ["--algo", "ctc-pid", "--delay", "300", "--t-end", "1", "--changes", "0.15", "--levels", "0,0;1,1"],
        "delay",
    ),
    ("mpc delay beyond N - 2", ["--algo", "mpc-npln", "--delay", "30"], "delay"),
    ("levels too wide", ["--algo", "ctc-pid", "--levels", "0,0,0;1,1,1;1,1,1"], "levels"),
    ("levels too narrow", ["--algo", "ctc-pid", "--levels", "0;1;1"], "levels"),
    ("levels nan", ["--algo", "ctc-pid", "--levels", "0,0;nan,1;1,1"], "levels"),
    ("levels inf", ["--algo", "ctc-pid", "--levels", "0,0;inf,1;1,1"], "levels"),
    ("zu-joint 0", ["--algo", "ctc-pid", "--dist", "Zu", "--zu-joint", "0"], "zu-joint: must be"),
    ("zu-joint beyond n", ["--algo", "ctc-pid", "--dist", "Zu", "--zu-joint", "3"], "zu-joint: must be"),
    ("zu-torque 1e7", ["--algo", "ctc-pid", "--dist", "Zu", "--zu-torque", "1e7"], "zu_torque: must be"),
    ("zu-torque nan", ["--algo", "ctc-pid", "--dist", "Zu", "--zu-torque", "nan"], "zu_torque: must be"),
    ("set unknown key", ["--algo", "ctc-pid", "--set", "nokey=3"], "nokey"),
    ("set bad value", ["--algo", "ctc-pid", "--set", "alpha=x"], "alpha"),
    ("set wrong width", ["--algo", "ctc-pid", "--set", "alpha=[1,2,3]"], "alpha"),
    ("set string flag", ["--algo", "mpc-npln", "--set", 'delay_aware="false"'], "delay_aware"),
    ("set number flag", ["--algo", "mpc-npln", "--set", "delay_aware=1"], "delay_aware"),
    ("set no key", ["--algo", "ctc-pid", "--set", "=3"], "set"),
    ("set a table", ["--algo", "mpc-npln", "--set", "psi={a=1}"], "set"),
    ("set a huge integer", ["--algo", "mpc-npln", "--set", f"psi=[{HUGE}]"], "psi"),
    ("psi wrong width", ["--algo", "mpc-npln", "--psi", "1,1,1"], "psi"),
    ("psi nan", ["--algo", "mpc-npln", "--psi", "nan"], "psi"),
    ("N 1e9", ["--algo", "mpc-npln", "--N", "1000000000"], "N"),
    ("Nu 0", ["--algo", "mpc-npln", "--Nu", "0"], "Nu"),
    ("tref 1.5", ["--algo", "mpc-npln", "--tref", "1.5"], "t_ref"),
    ("unknown solver", ["--algo", "mpc-npln", "--solver", "nosuch"], "solver"),
    ("unknown plant", ["--algo", "ctc-pid", "--plant", "nosuch"], "plant"),
    ("changes not numbers", ["--algo", "ctc-pid", "--changes", "0.2,x"], "changes"),
    ("changes nan", ["--algo", "ctc-pid", "--changes", "nan"], "changes"),
    ("rrd under a file", [*LONG, "--rrd", "afile/x.rrd"], "rrd"),
    ("rrd deep under a file", [*LONG, "--rrd", "afile/a/b/x.rrd"], "rrd"),
    ("rrd in /proc", [*LONG, "--rrd", "/proc/x.rrd"], "rrd"),
    ("rrd in /sys", [*LONG, "--rrd", "/sys/x.rrd"], "rrd"),
    ("rrd a folder", [*LONG, "--rrd", "adir"], "rrd"),
    ("rrd the working folder", [*LONG, "--rrd", "."], "rrd"),
    ("rrd /proc itself", [*LONG, "--rrd", "/proc"], "rrd"),
    # options that would not act (issue 17, 2)
    ("zu-torque without Zu", ["--algo", "ctc-pid", "--zu-torque", "3"], "zu-torque: sets the Zu disturbance"),
    ("zu-joint without Zu", ["--algo", "ctc-pid", "--dist", "payload:1", "--zu-joint", "1"], "has no Zu"),
    (
        "Zu after t_end",
        ["--algo", "ctc-pid", "--t-end", "1.0", "--changes", "0.1,0.4", "--dist", "Cf+Zu"],
        "Zu would never act",
    ),
    ("solver on mpc-npla", ["--algo", "mpc-npla", "--solver", "daqp"], "solver: MPC-NPLa solves no QP"),
    ("y-max on mpc-npla", ["--algo", "mpc-npla", "--y-max", "1,1"], "y_max: MPC-NPLa solves no QP"),
    ("an SQP option on mpc-npln", ["--algo", "mpc-npln", "--set", "max_iter=5"], "max_iter: only MPC-NO"),
    ("delay-unaware without a delay", ["--algo", "mpc-npln", "--delay-unaware"], "delay_aware"),
    ("set and its option", ["--algo", "mpc-npln", "--set", "N=10", "--N", "12"], "N: given twice, by --N"),
    (
        "tref and set t_ref",
        ["--algo", "mpc-npln", "--tref", "0.5", "--set", "t_ref=0.5"],
        "t_ref: given twice",
    ),
    ("set twice", ["--algo", "mpc-npln", "--set", "N=10", "--set", "N=12"], "set: N is given twice"),
    ("changes duplicated", ["--algo", "ctc-pid", "--changes", "0.1,0.1"], "strictly increasing"),
    ("t-end not whole samples", ["--algo", "ctc-pid", "--t-end", "0.0123"], "0.01 or 0.015 s"),
    # the memory cap (issue 17, 4)
    (
        "memory above the cap",
        ["--algo", "mpc-no", "--N", "5000", "--Nu", "5000"],
        "memory: the run would need",
    ),
    (
        "memory above a lower cap",
        ["--algo", "mpc-npln", "--N", "600", "--Nu", "600", "--max-memory", "0.5"],
        "memory",
    ),
    ("max-memory 0", ["--algo", "ctc-pid", "--max-memory", "0"], "max-memory"),
    ("max-memory nan", ["--algo", "ctc-pid", "--max-memory", "nan"], "max-memory"),
    # files that are not regular files (issue 17, 4)
    ("delay-trace a fifo", ["--algo", "ctc-pid", "--delay-trace", "fifo"], "delay_trace: fifo is a FIFO"),
    ("delay-trace /dev/zero", ["--algo", "ctc-pid", "--delay-trace", "/dev/zero"], "character device"),
    ("delay-trace a folder", ["--algo", "ctc-pid", "--delay-trace", "adir"], "is a folder"),
    ("mjcf a fifo", ["--algo", "ctc-pid", "--robot", "mjcf:fifo"], "FIFO"),
    ("mjcf /dev/zero", ["--algo", "ctc-pid", "--robot", "mjcf:/dev/zero"], "character device"),
    # tracebacks and misleading messages (issue 17, 5 and 6)
    (
        "alpha 1e308",
        ["--algo", "ctc-pid", "--alpha", "1e308,1e308"],
        "alpha: each value must be in (0, 100000]",
    ),
    ("mjcf a symlink loop", ["--algo", "ctc-pid", "--robot", "mjcf:loop1"], "robot: cannot resolve"),
    ("mjcf mass nan", ["--algo", "ctc-pid", "--robot", "mjcf:nan.xml"], "robot: MuJoCo cannot compile"),
    (
        "mjcf forcerange 1e300",
        ["--algo", "ctc-pid", "--robot", "mjcf:force.xml"],
        "from forcerange is beyond",
    ),
    ("N 1 Nu 1", ["--algo", "mpc-npln", "--N", "1", "--Nu", "1"], "N: must be in [2, 10000]"),
]

GRID = [
    ("t_changes strings", '[base]\nt_changes = ["a", "b"]\n[sweep]\nalgo = ["ctc-pid"]\n', "t_changes"),
    ("t_changes nested", '[base]\nt_changes = [[0.1], [0.2]]\n[sweep]\nalgo = ["ctc-pid"]\n', "t_changes"),
    ("t_changes swept strings", '[sweep]\nalgo = ["ctc-pid"]\nt_changes = [["a"]]\n', "t_changes"),
    ("levels nan", '[base]\nlevels = [[0, 0], [nan, 1], [1, 1]]\n[sweep]\nalgo = ["ctc-pid"]\n', "levels"),
    ("levels inf", '[base]\nlevels = [[0, 0], [inf, 1], [1, 1]]\n[sweep]\nalgo = ["ctc-pid"]\n', "levels"),
    ("levels text nan", '[base]\nlevels = "0,0;nan,1;1,1"\n[sweep]\nalgo = ["ctc-pid"]\n', "levels"),
    (
        "levels wrong width",
        '[base]\nlevels = [[0, 0, 0], [1, 1, 1], [1, 1, 1]]\n[sweep]\nalgo = ["ctc-pid"]\n',
        "levels",
    ),
    (
        "levels not numbers",
        '[base]\nlevels = [[0, 0], [1, "a"], [1, 1]]\n[sweep]\nalgo = ["ctc-pid"]\n',
        "levels",
    ),
    (
        "payload_distance nan",
        '[base]\ndist = "payload:1"\npayload_distance = nan\n[sweep]\nalgo = ["ctc-pid"]\n',
        "payload_distance",
    ),
    ("string flag", '[base]\ndelay_aware = "false"\n[sweep]\nalgo = ["mpc-npln"]\n', "delay_aware"),
    ("swept string flag", '[sweep]\nalgo = ["mpc-npln"]\ndelay_aware = ["false"]\n', "delay_aware"),
    ("string config flag", '[sweep]\nalgo = ["ctc-pid"]\nanti_windup = ["yes"]\n', "anti_windup"),
    ("delay 1e9", '[sweep]\nalgo = ["ctc-pid"]\ndelay = [1000000000]\n', "delay"),
    ("delay a float", '[sweep]\nalgo = ["ctc-pid"]\ndelay = [1.5]\n', "delay"),
    (
        "ctc delay longer than the run",
        '[base]\nt_end = 1.0\nt_changes = [0.15]\nlevels = "0,0;1,1"\n'
        '[sweep]\nalgo = ["ctc-pid"]\ndelay = [300]\n',
        "delay",
    ),
    ("unknown robot", '[sweep]\nalgo = ["ctc-pid"]\nrobot = ["nosuch"]\n', "robot"),
    ("missing mjcf", '[sweep]\nalgo = ["ctc-pid"]\nrobot = ["mjcf:/nonexistent.xml"]\n', "robot"),
    ("psi wrong width", '[sweep]\nalgo = ["mpc-npln"]\npsi = [[1, 1, 1]]\n', "psi"),
    ("du_max wrong width", '[sweep]\nalgo = ["mpc-no"]\ndu_max = [[1, 2, 3]]\n', "du_max"),
    ("psi nan", '[sweep]\nalgo = ["mpc-npln"]\npsi = [[nan, 1]]\n', "psi"),
    ("psi a huge integer", f'[sweep]\nalgo = ["mpc-npln"]\npsi = [{HUGE}]\n', "psi"),
    ("tc a huge integer", f'[sweep]\nalgo = ["ctc-pid"]\ntc = [{HUGE}]\n', "tc"),
    ("t_end a huge integer", f'[sweep]\nalgo = ["ctc-pid"]\nt_end = [{HUGE}]\n', "t_end"),
    (
        "levels a huge integer",
        f'[base]\nlevels = [[0, 0], [{HUGE}, 1], [1, 1]]\n[sweep]\nalgo = ["ctc-pid"]\n',
        "levels",
    ),
    ("tc not a multiple of Tp", '[sweep]\nalgo = ["ctc-pid"]\ntc = [0.00015]\n', "Tc"),
    ("tc nan", '[base]\ntc = nan\n[sweep]\nalgo = ["ctc-pid"]\n', "tc"),
    ("t_end 1e9", '[sweep]\nalgo = ["ctc-pid"]\nt_end = [1e9]\n', "t_end"),
    ("t_end inf", '[sweep]\nalgo = ["ctc-pid"]\nt_end = [inf]\n', "t_end"),
    ("zu_torque nan", '[sweep]\nalgo = ["ctc-pid"]\ndist = ["Zu"]\nzu_torque = [nan]\n', "zu_torque"),
    ("zu_joint 0", '[sweep]\nalgo = ["ctc-pid"]\ndist = ["Zu"]\nzu_joint = [0]\n', "zu_joint: must be"),
    ("zu_joint a bool", '[sweep]\nalgo = ["ctc-pid"]\nzu_joint = [true]\n', "zu_joint"),
    ("payload 1e300", '[sweep]\nalgo = ["ctc-pid"]\ndist = ["payload:1e300"]\n', "payload"),
    ("N a float", '[sweep]\nalgo = ["mpc-npln"]\nN = [1.5]\n', "N"),
    ("unknown key", '[sweep]\nalgo = ["ctc-pid"]\nspeed = [1]\n', "speed"),
    ("unknown top-level key", 'colour = "red"\n[sweep]\nalgo = ["ctc-pid"]\n', "colour"),
    ("not TOML", "[sweep\nalgo = 1\n", "TOML"),
    ("empty sweep list", "[sweep]\nalgo = []\n", "sweep.algo"),
    (
        "10^8 runs",
        '[sweep]\nalgo = ["ctc-pid"]\n'
        + "".join(
            f"{k} = {TEN}\n"
            for k in (
                "t_end",
                "t_move",
                "zu_time",
                "zu_torque",
                "tc",
                "payload_distance",
                "alpha",
                "coulomb_deadband",
            )
        ),
        "100,000,000 runs",
    ),
    (
        "20 001 runs",
        '[sweep]\nalgo = ["ctc-pid"]\nzu_time = [' + ", ".join(str(i * 1e-4) for i in range(20_001)) + "]\n",
        "20,001 runs",
    ),
    # names that would write outside results/ (issue 17, 3)
    (
        "name ../../x",
        f'name = "../../x"\n[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid"]\n',
        "grid: name: must be",
    ),
    ("name absolute", f'name = "/tmp/x"\n[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid"]\n', "grid: name"),
    ("name empty", f'name = ""\n[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid"]\n', "grid: name"),
    ("name ..", f'name = ".."\n[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid"]\n', "grid: name"),
    # keys that would act in no run (issue 17, 2)
    (
        "zu_time without Zu",
        f'[base]\n{SHORT}zu_time = 0.3\n[sweep]\nalgo = ["ctc-pid"]\n',
        "zu_time: acts in no run of the grid",
    ),
    (
        "payload_distance without payload",
        f'[base]\n{SHORT}payload_distance = 0.1\n[sweep]\nalgo = ["ctc-pid"]\ndist = ["Cf", "Cf+P1"]\n',
        "payload_distance: acts in no run",
    ),
    (
        "zu_torque of a run without Zu",
        f'[base]\n{SHORT}[[runs]]\nalgo = "ctc-pid"\nzu_torque = 3.0\n',
        "grid runs[0]: zu_torque: sets the Zu disturbance",
    ),
    (
        "solver on mpc-npla",
        f'[base]\n{SHORT}solver = "daqp"\n[sweep]\nalgo = ["mpc-npla"]\n',
        "solver: acts in no run",
    ),
    ("Zu after t_end", f'[base]\n{SHORT}dist = "Cf+Zu"\n[sweep]\nalgo = ["ctc-pid"]\n', "Zu would never act"),
    (
        "t_changes duplicated",
        '[base]\nt_changes = [0.1, 0.1]\n[sweep]\nalgo = ["ctc-pid"]\n',
        "strictly increasing",
    ),
    ("t_end not whole samples", '[sweep]\nalgo = ["ctc-pid"]\nt_end = [0.0123]\n', "whole number of samples"),
    (
        "memory above the cap",
        '[sweep]\nalgo = ["mpc-no"]\nN = [5000]\nNu = [5000]\n',
        "memory: the run would need",
    ),
]

GRID_OPTIONS = [
    ("out under a file", ["--out", "afile/x"], "out"),
    ("out is a file", ["--out", "afile"], "out"),
    ("out in /proc", ["--out", "/proc/x"], "out"),
    ("out in /sys", ["--out", "/sys/x"], "out"),
    ("max-runs 0", ["--max-runs", "0"], "max-runs"),
    ("max-runs below the grid", ["--max-runs", "1"], "2 runs"),
    ("jobs 0", ["--jobs", "0"], "jobs"),
    ("rrd in /proc", ["--rrd", "/proc/x.rrd"], "--rrd"),
    ("rrd in /sys", ["--rrd", "/sys/x.rrd"], "--rrd"),
    ("rrd a folder", ["--rrd", "adir"], "--rrd"),
    ("rrd under a file", ["--rrd", "afile/x.rrd"], "--rrd"),
]
"""Options of a sweep over a valid two-run grid (so that only the option is wrong)."""

OTHER = [
    ("perf samples 0", ["perf", "--samples", "0"], "samples"),
    ("perf samples 1e12", ["perf", "--samples", "1000000000000"], "samples"),
    ("perf repeats 0", ["perf", "--repeats", "0"], "repeats"),
    ("perf repeats 1e6", ["perf", "--repeats", "1000000"], "repeats"),
    ("perf timed-runs 0", ["perf", "--what", "controllers", "--timed-runs", "0"], "repeats"),
    ("perf unknown what", ["perf", "--what", "x"], "what"),
    ("perf baseline without --grid", ["perf", "--what", "plants", "--grid-baseline", "."], "grid-baseline"),
    ("figures out a file", ["figures", "--out", "afile"], "out"),
    ("figures out under a file", ["figures", "--out", "afile/sub"], "out"),
    ("figures out in /proc", ["figures", "--out", "/proc/x"], "out"),
    ("figures out in /sys", ["figures", "--out", "/sys/x"], "out"),
    ("figures jobs 0", ["figures", "--jobs", "0"], "jobs"),
    ("tables missing folder", ["tables", "--results", "nowhere"], "results"),
    ("tables a file", ["tables", "--results", "afile"], "results"),
    ("tables empty folder", ["tables", "--results", "adir"], "results"),
    ("tables unknown format", ["tables", "--format", "xx"], "format"),
    ("view missing file", ["view", "nowhere.rrd"], "view"),
    ("view a folder", ["view", "adir"], "view"),
    ("view no file", ["view"], "file"),
    ("sweep missing grid", ["sweep", "--grid", "nosuch.toml"], "grid"),
    ("sweep grid a fifo", ["sweep", "--grid", "fifo"], "grid: fifo is a FIFO"),
    ("sweep grid /dev/zero", ["sweep", "--grid", "/dev/zero"], "grid: /dev/zero is a character device"),
    ("sweep grid a folder", ["sweep", "--grid", "adir"], "grid: adir is a folder"),
    ("sweep grid a symlink loop", ["sweep", "--grid", "loop1"], "grid: cannot read loop1"),
    ("robust study a fifo", ["robust", "--study", "fifo"], "study: fifo is a FIFO"),
    ("robust study /dev/zero", ["robust", "--study", "/dev/zero"], "character device"),
    ("robust task-seconds nan", ["robust", "--study", "s.toml", "--task-seconds", "nan"], "task-seconds"),
    ("robust task-seconds inf", ["robust", "--study", "s.toml", "--task-seconds", "inf"], "task-seconds"),
    ("robust report nope", ["robust", "--report", "nope"], "report: nope is not a folder"),
    ("robust report-out a file", ["robust", "--report", "adir", "--report-out", "afile"], "report-out"),
    ("robust max-memory -1", ["robust", "--study", "s.toml", "--max-memory", "-1"], "max-memory"),
    ("no command", [], "command"),
    ("unknown command", ["fly"], "fly"),
]

STUDY_CASES = [
    ("name ../x", STUDY.replace('name = "s"', 'name = "../x"'), "name: must be a plain folder name"),
    ("name empty", STUDY.replace('name = "s"', 'name = ""'), "name: must be"),
    ("runs too short to check", STUDY.replace("t_end = 0.65", "t_end = 0.3"), "t_end >= 0.65 s is checked"),
    ("zu_time without Zu", STUDY.replace("t_end = 0.65", "t_end = 0.65\nzu_time = 0.3"), "zu_time"),
    (
        "solver on mpc-npla",
        STUDY.replace('["ctc-pid"]', '["mpc-npla"]') + '[options.mpc-npla]\nsolver = "daqp"\n',
        "solver: MPC-NPLa solves no QP",
    ),
]
"""Bad studies (``robust --study g.toml``)."""

CASES = (
    [(f"run: {name}", ["run", *args], None, needle) for name, args, needle in RUN]
    + [
        (f"sweep grid: {name}", ["sweep", "--grid", "g.toml", "--quiet"], text, needle)
        for name, text, needle in GRID
    ]
    + [
        (
            f"sweep: {name}",
            ["sweep", "--grid", "g.toml", "--quiet", *args],
            f'[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid", "ctc-pid2dof"]\n',
            needle,
        )
        for name, args, needle in GRID_OPTIONS
    ]
    + [(name, args, None, needle) for name, args, needle in OTHER]
    + [
        (f"robust study: {name}", ["robust", "--study", "g.toml", "--quiet"], text, needle)
        for name, text, needle in STUDY_CASES
    ]
)


def _snapshot(folder: Path) -> dict[str, tuple[int, int, int]]:
    return {
        str(p.relative_to(folder)): (p.lstat().st_mode, p.lstat().st_size, p.lstat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
    }


def _hostile_folder(folder: Path) -> None:
    """The files every case may name (see the module docstring)."""
    (folder / "afile").write_text("")
    (folder / "adir").mkdir()
    os.mkfifo(folder / "fifo")
    (folder / "loop1").symlink_to("loop2")
    (folder / "loop2").symlink_to("loop1")
    (folder / "nan.xml").write_text(ARM.replace("MASS", "nan").replace("LIMIT", "5"))
    (folder / "force.xml").write_text(ARM.replace("MASS", "1").replace("LIMIT", "1e300"))
    (folder / "s.toml").write_text(STUDY)


def test_the_suite_is_large_enough():
    """The issue asks for at least 40 bad inputs."""
    assert len(CASES) >= 40
    assert len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("name,args,toml,needle", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, name, args, toml, needle):
    """One line on stderr naming the field, exit code 2, no traceback, the working folder unchanged."""
    _hostile_folder(tmp_path)
    if toml is not None:
        (tmp_path / "g.toml").write_text(toml)
    before = _snapshot(tmp_path)
    p = subprocess.run(
        [sys.executable, "-m", "bench", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=dict(os.environ),
        timeout=60,
    )
    err = p.stderr
    assert p.returncode == 2, (p.returncode, err[-2000:])
    assert "Traceback" not in err, err
    assert len(err.splitlines()) == 1 and err.endswith("\n"), err
    assert err.startswith("error: ") and needle in err, err
    assert p.stdout == "", p.stdout
    assert _snapshot(tmp_path) == before


def test_a_huge_grid_is_refused_before_any_spec_is_built(tmp_path):
    """A 10^8-run grid fails at once, naming the count; the limit is MAX_RUNS unless max_runs is given."""
    import time

    from bench import grid
    from models.errors import ConfigError

    path = tmp_path / "huge.toml"
    path.write_text(next(c[2] for c in CASES if c[0] == "sweep grid: 10^8 runs"))
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"100,000,000 runs .* limit of 20,000"):
        grid.load_grid(path)
    assert time.perf_counter() - t0 < 1.0
    small = tmp_path / "small.toml"
    runs = '[[runs]]\nalgo = "ctc-pid"\n'
    small.write_text(f'[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid", "ctc-pid2dof"]\n{runs}')
    with pytest.raises(ConfigError, match="3 runs"):
        grid.load_grid(small, max_runs=2)
    assert len(grid.load_grid(small, max_runs=3)[1]) == 3


def test_max_runs_raises_the_cap(tmp_path):
    """`sweep --max-runs N` lets a grid of N runs through (and refuses N + 1, exit 2, nothing written)."""
    (tmp_path / "g.toml").write_text(f'[base]\n{SHORT}[sweep]\nalgo = ["ctc-pid", "ctc-pid2dof"]\n')
    args = [sys.executable, "-m", "bench", "sweep", "--grid", "g.toml", "--out", "out", "--quiet"]
    kw = {"capture_output": True, "text": True, "cwd": tmp_path, "timeout": 120}
    refused = subprocess.run([*args, "--max-runs", "1"], **kw)
    assert refused.returncode == 2 and "2 runs" in refused.stderr and not (tmp_path / "out").exists()
    done = subprocess.run([*args, "--max-runs", "2"], **kw)
    assert done.returncode == 0, done.stderr
    assert len((tmp_path / "out" / "runs.csv").read_text().splitlines()) == 3  # header and two rows
