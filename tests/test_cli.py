"""Tests of the command line: run --json, and one-line errors with exit code 2 for bad input."""

import json
import os
import subprocess
import sys

import pytest

from bench.cli import main


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "-m", "bench", *args], capture_output=True, text=True, cwd=cwd, env=env
    )


def test_run_json_has_the_promised_fields():
    """`bench run --json` prints one JSON object with metrics, status and the resolved config."""
    p = _cli("run", "--algo", "ctc-pid", "--dist", "Zu", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    for key in (
        "ise",
        "ise_per_joint",
        "overshoot_pct",
        "max_abs_error",
        "saturation_fraction",
        "status",
        "config",
    ):
        assert key in doc
    assert set(doc["compute_us"]) == {"median", "p99", "max"}
    assert doc["config"]["controller"]["alpha"] == [18.0, 20.0]
    assert doc["config"]["scenario"]["dist"] == "Cf+Zu"


BAD = [
    (["run", "--algo", "mpc-xx"], "algo"),
    (["run", "--algo", "mpc-npln", "--dist", "Cf+Q"], "dist"),
    (["run", "--algo", "mpc-npln", "--solver", "nosuch"], "solver"),
    (["run", "--algo", "mpc-npln", "--tc", "0.00015"], "Tc"),
    (["run", "--algo", "mpc-npln", "--N", "1", "--Nu", "2"], "N"),
    (["run", "--algo", "mpc-npln", "--psi", "0,1"], "psi"),
    (["run", "--algo", "mpc-npln", "--lam", "-1"], "lam"),
    (["run", "--algo", "ctc-pid", "--alpha", "0,3"], "alpha"),
    (["run", "--algo", "ctc-pid", "--Nu", "3"], "Nu"),
    (["run", "--algo", "mpc-npln", "--levels", "0,0;1"], "levels"),
    (["run", "--algo", "mpc-npln", "--delay", "-2"], "delay"),
    (["run", "--algo", "ctc-pid", "--t-end", "-1"], "t_end"),
    (["run", "--algo", "ctc-pid", "--changes", "0.2,x"], "changes"),
    (["run", "--algo", "ctc-pid", "--levels", "0,0;1,1"], "levels"),
    (["run", "--algo", "mpc-npln", "--tref", "1.5"], "t_ref"),
    (["sweep", "--grid", "nosuch.toml"], "grid"),
    (["sweep", "--jobs", "0"], "jobs"),
    (["tables", "--results", "nowhere"], "results"),
]


@pytest.mark.parametrize("args,field", BAD, ids=[" ".join(a[1:]) for a, _ in BAD])
def test_bad_input_is_one_line_exit_2(args, field, capsys):
    """Bad input exits with code 2 and one line on stderr naming the field, never a traceback."""
    with pytest.raises(SystemExit) as info:
        code = main(args)
        raise SystemExit(code)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert field in err


def test_bad_grid_file_leaves_nothing_written(tmp_path, capsys):
    """A grid with an unknown key or a bad type fails before the output folder is created."""
    for text in ('[sweep]\nalgo = ["ctc-pid"]\nspeed = [1]\n', '[sweep]\nalgo = ["ctc-pid"]\ntc = ["x"]\n'):
        grid = tmp_path / "g.toml"
        grid.write_text(text)
        out = tmp_path / "out"
        assert main(["sweep", "--grid", str(grid), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ("speed" in err or "tc" in err)
        assert not out.exists()


def test_out_folder_of_another_grid_is_refused(tmp_path, capsys):
    """Sweeping into a folder that holds another grid's results is a one-line error, exit 2."""
    g1, g2 = tmp_path / "a.toml", tmp_path / "b.toml"
    short = 't_end = 0.65\nlevels = "0,0;0.1,0.1"\nt_changes = [0.05]\nt_move = 0.1\n'  # checked
    g1.write_text(f'[base]\n{short}[sweep]\nalgo = ["ctc-pid"]\n')
    g2.write_text(f'[base]\n{short}[sweep]\nalgo = ["ctc-pid2dof"]\n')
    out = tmp_path / "o"
    assert main(["sweep", "--grid", str(g1), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["sweep", "--grid", str(g2), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "out:" in err and "different grid" in err


def test_algo_in_any_case_runs_and_a_typo_gets_did_you_mean(capsys):
    """`--algo MPC-NPLn` runs mpc-npln; `--algo MPC-NPLm` is refused with "did you mean 'mpc-npln'"."""
    short = ["--ref", "step", "--t-end", "0.55", "--changes", "0.05", "--levels", "0,0;0.1,0.1"]  # checked
    assert main(["run", "--algo", "MPC-NPLn", *short]) == 0
    assert capsys.readouterr().out.startswith("mpc-npln | ")
    assert main(["run", "--algo", "MPC-NPLm", *short]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "did you mean 'mpc-npln'?" in err


@pytest.mark.parametrize("given,rounds", [(None, 3), ("1", 1), ("2", 2)])
def test_perf_peers_honours_timed_runs(given, rounds, monkeypatch):
    """`perf --peers --timed-runs N` times N interleaved rounds (3 when not given), never silently 3."""
    from bench.perf import controllers, peers

    seen = []

    class StopError(Exception):
        pass

    def peers_table(base, repeats, **kwargs):
        seen.append(repeats)
        raise StopError

    monkeypatch.setattr(controllers, "compile_seconds", lambda: {})
    monkeypatch.setattr(peers, "peers_table", peers_table)
    args = ["perf", "--peers", "--no-arms"] + (["--timed-runs", given] if given else [])
    with pytest.raises(StopError):
        main(args)
    assert seen == [rounds]


SHORT_RUN = ["--t-end", "0.3", "--changes", "0.05", "--levels", "0,0;0.3,0.4"]
"""A run too short to be checked (its move ends at 0.55 s)."""


def test_an_unchecked_run_exits_1_and_says_the_t_end_that_checks(capsys):
    """`run` exits 0 only for a checked run: an unchecked one exits 1, its status line naming t_end."""
    assert main(["run", "--algo", "ctc-pid", *SHORT_RUN]) == 1
    out = capsys.readouterr().out
    assert (
        "status   unchecked: settling and saturation not checked: the last reference move ends at 0.55 s"
        in out
    )
    assert "t_end >= 1.05 s is checked" in out


def test_a_closed_stdout_pipe_ends_quietly(tmp_path):
    """`run --json | head -c 10` and `golden --results DIR | head -1`: the reader has gone, the command
    stops without a traceback or any text, with 141 (128 + SIGPIPE) as a Unix tool killed by it."""
    from bench.runner import RunSpec
    from bench.scenarios import Scenario
    from bench.sweep import sweep

    one = Scenario(t_end=0.3, t_changes=(0.05,), levels=((0, 0), (0.3, 0.4)))
    sweep(
        [RunSpec.make("ctc-pid", one)], tmp_path / "res", progress=False
    )  # golden: 74 lines of missing runs
    golden = ["golden", "--results", str(tmp_path / "res")]
    for args in (["run", "--algo", "ctc-pid", *SHORT_RUN, "--json"], golden):
        p = subprocess.Popen(
            [sys.executable, "-m", "bench", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        p.stdout.close()
        err = p.stderr.read().decode()
        assert p.wait(timeout=120) == 141 and err == "", (args, err)


def _full_disk_folder(tmp_path):
    """A 64 KiB tmpfs (needs root; else None)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True
    )
    return disk if mounted.returncode == 0 else None


def test_rrd_on_a_full_disk_is_one_line_and_leaves_no_file(tmp_path, monkeypatch, capsys):
    """A --rrd write that fails (ENOSPC, simulated; and on a real 64 KiB tmpfs when this test may mount
    one) is one line naming --rrd, exit 2, with neither a partial file nor a changed existing one."""
    import errno

    import bench.cli as cli

    target = tmp_path / "run.rrd"
    target.write_bytes(b"old")
    real_open = open

    def full_open(path, mode="r", *a, **k):
        if "w" in mode and str(path).endswith(".part"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real_open(path, mode, *a, **k)

    monkeypatch.setattr(cli, "open", full_open, raising=False)
    assert main(["run", "--algo", "ctc-pid", *SHORT_RUN, "--rrd", str(target)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: rrd: cannot write {target}: No space left on device; nothing was written\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"] and target.read_bytes() == b"old"
    monkeypatch.undo()
    disk = _full_disk_folder(tmp_path)
    if disk is None:
        pytest.skip("cannot mount a tmpfs here (not root): the simulated ENOSPC above was checked")
    try:
        p = _cli("run", "--algo", "ctc-pid", *SHORT_RUN, "--rrd", str(disk / "x.rrd"))
        assert p.returncode == 2 and p.stderr.endswith("No space left on device; nothing was written\n"), (
            p.stderr
        )
        assert len(p.stderr.splitlines()) == 1 and list(disk.iterdir()) == []
    finally:
        subprocess.run(["umount", str(disk)], check=True)
