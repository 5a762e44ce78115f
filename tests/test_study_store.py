"""Tests of study results: Parquet reads back into the summary, the leaderboard rebuilds, resume, the CLI."""

import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from bench.cli import main
from bench.results import COLUMNS
from bench.study.driver import Progress, run_study
from bench.study.engines import PoolEngine
from bench.study.report import LEADERBOARD_FILE, write_report
from bench.study.spec import parse_study
from bench.study.store import RUNS_FILE, read_table
from bench.study.summary import read_summary
from models.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]

STUDY = """
name = "store"
algorithms = ["ctc-pid", "mpc-npla"]
[[scenarios]]
levels = [[0.0, 0.0], [0.3, 0.4]]
t_changes = [0.05]
t_move = 0.15
t_end = 0.7
[montecarlo]
samples = 4
seed = 3
[montecarlo.payload]
mass = { dist = "uniform", min = 0.0, max = 3.0 }
[montecarlo.lag]
tau = { dist = "uniform", min = 0.0, max = 0.03 }
[criteria]
settle_window = 0.05
max_error = 0.004
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A small study run through the CLI on one pool worker."""
    root = tmp_path_factory.mktemp("store")
    path = root / "store.toml"
    path.write_text(STUDY)
    args = [
        "--out",
        str(root / "out"),
        "--jobs",
        "1",
        "--quiet",
        "--no-source-check",
    ]  # see test_study_engines
    code = main(["robust", "--study", str(path), *args])
    assert code == 0
    return path, root / "out"


def test_parquet_reads_back_into_the_summary(results):
    """runs.parquet, read with plain pyarrow, gives the summary's success rates, ISE ratios and statuses."""
    _, out = results
    table = pq.read_table(out / RUNS_FILE)
    study = parse_study(STUDY)
    assert len(table) == study.n_runs
    names = table.column_names
    assert names[: len(COLUMNS)] == [c for c, _ in COLUMNS]
    assert {"perturbation", "sample", "seed", "magnitude", "payload.mass", "lag.tau"} <= set(names)
    assert json.loads(table.schema.metadata[b"criteria"]) == {"settle_window": 0.05, "max_error": 0.004}
    rows = table.to_pylist()
    nominal = {r["base_run_id"]: r["ise"] for r in rows if r["perturbation"] == "nominal"}
    summary = read_summary(out)["groups"]
    assert len(summary) == 2 * 2
    for g in summary:
        mine = [r for r in rows if r["algo"] == g["algo"] and r["perturbation"] == g["perturbation"]]
        ok = [r["status"] in ("ok", "degraded") and r["max_abs_error_settled"] < 0.004 for r in mine]
        ratios = [r["ise"] / nominal[r["base_run_id"]] for r in mine if math.isfinite(r["ise"])]
        assert g["runs"] == len(mine) == 4
        assert g["success_rate"] == pytest.approx(sum(ok) / len(ok), abs=0)
        assert g["ise_ratio_p50"] == pytest.approx(float(np.percentile(ratios, 50)), rel=1e-15)
        assert g["ise_ratio_p99"] == pytest.approx(float(np.percentile(ratios, 99)), rel=1e-15)
        assert g["statuses"]["ok"] == sum(r["status"] == "ok" for r in mine)
        worst = max(mine, key=lambda r: r["ise"])
        if all(ok) or not any(ok):
            assert g["worst"]["run_id"] == worst["run_id"] and g["worst"]["seed"] == 3


def test_leaderboard_regenerates_from_the_results_alone(results, tmp_path):
    """From runs.parquet alone the leaderboard is the same (bar the provenance line) and figures are drawn."""
    _, out = results
    full = write_report(out, tmp_path / "full")
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(out / RUNS_FILE, alone / RUNS_FILE)
    again = write_report(alone, tmp_path / "again")
    assert [p.name for p in full] == [p.name for p in again]
    assert all(p.stat().st_size > 0 for p in again)

    def body(path):
        text = path.read_text().splitlines()
        return [
            line for line in text if line and not line.startswith("Produced by") and "--study" not in line
        ]

    assert body(tmp_path / "full" / LEADERBOARD_FILE) == body(tmp_path / "again" / LEADERBOARD_FILE)
    text = (tmp_path / "full" / LEADERBOARD_FILE).read_text()
    assert "## Overall" in text and "## payload" in text and "## lag" in text


def test_replay_gives_the_row_again(results, capsys):
    """`robust --replay RUN_ID` reruns a row from the study file alone: the same ISE and sampled values."""
    path, out = results
    row = next(r for r in read_table(out).to_pylist() if r["perturbation"] == "lag" and r["sample"] == 2)
    capsys.readouterr()
    assert main(["robust", "--study", str(path), "--replay", row["run_id"]]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ise"] == row["ise"] and doc["sampled"]["lag.tau"] == row["lag.tau"]
    assert main(["robust", "--study", str(path), "--replay", "nope/lag/2"]) == 2


class _StopAfterFirst(PoolEngine):
    """A pool interrupted (as by Ctrl-C) right after its first finished task."""

    def run(self, tasks, on_rows, on_lost, note):
        def once(task, rows):
            on_rows(task, rows)
            raise KeyboardInterrupt

        super().run(tasks, once, on_lost, note)


def test_an_interrupted_study_resumes_to_the_same_rows(results, tmp_path, stable_rows):
    """Rows finished before an interrupt are kept; --resume runs only the rest and ends with the same rows."""
    _, out = results
    study = parse_study(STUDY)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        run_study(study, part, _StopAfterFirst(1, check_source=False), progress=False, task_seconds=0.05)
    kept = read_table(part).to_pylist()
    assert 0 < len(kept) < study.n_runs
    with pytest.raises(ConfigError, match="already holds results of this study; add --resume"):
        run_study(study, part, PoolEngine(1, check_source=False), progress=False)
    other = parse_study(STUDY.replace("seed = 3", "seed = 4"))
    with pytest.raises(ConfigError, match="holds results of another study"):
        run_study(other, part, PoolEngine(1, check_source=False), resume=True, progress=False)
    outcome = run_study(study, part, PoolEngine(1, check_source=False), resume=True, progress=False)
    assert outcome.complete and outcome.runs_this_session == study.n_runs - len(kept)
    assert stable_rows(part) == stable_rows(out)
    assert not list((part / "parts").glob("*.parquet"))  # compacted


def test_progress_line_without_a_terminal():
    """Off a terminal the progress is a plain line with the rate, ETA and failure counts."""
    stream = io.StringIO()
    bar = Progress(total=10, done=2, interval=0.0, stream=stream)
    bar.update([{"status": "ok"}, {"status": "failed"}, {"status": "unstable"}])
    line = stream.getvalue().strip().splitlines()[-1]
    assert line.startswith("5/10 runs (50.0 %), ") and "runs/s" in line and "ETA" in line
    assert line.endswith("1 unstable, 1 failed")
    assert "\r" not in stream.getvalue()


def test_bad_study_file_on_the_cli_is_one_line(tmp_path, capsys):
    """A bad study file is a one-line error and exit code 2, before anything runs."""
    path = tmp_path / "bad.toml"
    path.write_text(STUDY.replace("samples = 4", "samples = -1"))
    assert main(["robust", "--study", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "montecarlo.samples" in err
    assert not (tmp_path / "o").exists()
    assert main(["robust", "--study", str(path), "--engine", "pool", "--local", "2"]) == 2


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


def _wait_for(cond, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_sigkill_of_robust_keeps_every_row_finished_before(tmp_path, monkeypatch, stable_rows):
    """`robust` SIGKILLed 1.2 s after its 4th run started (and hung) keeps the 3 rows finished before (they
    are journalled as they come, not every 30 s); its worker dies too; --resume completes to the rows of
    an uninterrupted study."""
    import tests.misbehaving  # noqa: F401 - counted-ctc, in the driver (its workers: --import)

    text = STUDY.replace('["ctc-pid", "mpc-npla"]', '["counted-ctc"]').replace("samples = 4", "samples = 2")
    path = tmp_path / "journal.toml"
    path.write_text(text)
    notes, out = tmp_path / "notes", tmp_path / "out"
    notes.mkdir()
    monkeypatch.setenv("MISBEHAVING_DIR", str(notes))
    args = ["--out", str(out), "--jobs", "1", "--quiet", "--no-source-check", "--import", "tests.misbehaving"]
    cmd = [sys.executable, "-m", "bench", "robust", "--study", str(path), *args]
    env = dict(os.environ, MISBEHAVING_HANG_AT="4")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: (notes / "hanging").exists() or proc.poll() is not None, 120, "the 4th run")
        assert proc.poll() is None
        time.sleep(1.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
    worker = int((notes / "hanging").read_text())
    _wait_for(lambda: not _alive(worker), 5, "the worker to die with its driver")
    kept = read_table(out).to_pylist()
    assert len(kept) == 3

    monkeypatch.setenv("MISBEHAVING_DIR", str(tmp_path))  # no MISBEHAVING_HANG_AT: nothing hangs
    whole = tmp_path / "whole"
    run_study(parse_study(text), whole, PoolEngine(1, imports=("tests.misbehaving",), check_source=False))
    reference = {r["run_id"]: r for r in stable_rows(whole)}
    assert all(reference[r["run_id"]] == r for r in stable_rows(kept))
    assert main(["robust", "--study", str(path), *args, "--resume"]) == 0
    assert stable_rows(out) == stable_rows(whole)


def test_a_full_disk_is_one_line_and_leaves_no_partial_part(tmp_path, monkeypatch, capsys):
    """A part file that cannot be written (ENOSPC, simulated; and on a real 8 KiB tmpfs when this test may
    mount one) ends `robust` with one line naming --out, exit 2, and no half-written file."""
    import errno
    import subprocess
    import sys

    path = tmp_path / "store.toml"
    path.write_text(STUDY)
    out = tmp_path / "out"

    def full(table, where, **kw):
        with open(where, "wb") as fh:  # a partial file, as a real full disk leaves
            fh.write(b"PAR1")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pq, "write_table", full)
    args = ["robust", "--study", str(path), "--out", str(out), "--jobs", "1", "--quiet", "--no-source-check"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: out: cannot write to {out}: No space left on device;")
    assert err.count("\n") == 1
    assert not [p for p in out.rglob("*") if p.suffix == ".tmp" or p.name.endswith(".parquet")]
    monkeypatch.undo()
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=8k", "tmpfs", str(disk)], capture_output=True
    ).returncode:
        pytest.skip("cannot mount a tmpfs here (not root): the simulated ENOSPC above was checked")
    try:
        p = subprocess.run(
            [sys.executable, "-m", "bench", *args[:4], str(disk / "o"), *args[5:]],
            capture_output=True,
            text=True,
        )
        assert p.returncode == 2 and len(p.stderr.splitlines()) == 1, p.stderr
        assert "No space left on device" in p.stderr
        assert not [q for q in disk.rglob("*") if q.suffix == ".tmp"]
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_an_engine_that_cannot_start_leaves_no_folder(tmp_path):
    """An unreachable cluster (its start raises) is reported before the output folder exists; the engine
    is closed."""

    class Unreachable:
        closed = False

        def start(self):
            raise ConfigError("engine: cannot reach the Dask scheduler at tcp://127.0.0.1:1")

        def close(self):
            Unreachable.closed = True

    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="cannot reach"):
        run_study(parse_study(STUDY), out, Unreachable(), progress=False)
    assert not out.exists() and Unreachable.closed


def test_a_report_of_no_results_writes_nothing(tmp_path):
    """`robust --report nope` (a folder that is not there) is an error before any folder is made."""
    with pytest.raises(ConfigError, match="^report: .*nope is not a folder of study results"):
        write_report(tmp_path / "nope", tmp_path / "report")
    assert list(tmp_path.iterdir()) == []
