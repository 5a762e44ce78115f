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
    short = 't_end = 0.2\nlevels = "0,0;0.1,0.1"\nt_changes = [0.05]\nt_move = 0.1\n'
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
    short = ["--t-end", "0.2", "--changes", "0.05", "--levels", "0,0;0.1,0.1"]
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
