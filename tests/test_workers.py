"""Tests of the worker supervisor: hung runs time out, stopped workers are replaced, crashes cost one run."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import tests.misbehaving  # noqa: F401 - registers the misbehaving controllers here (forked workers see them)
from bench.cli import main
from bench.results import ResultsFile
from bench.runner import RunSpec
from bench.scenarios import Scenario
from bench.sweep import LOCK_FILE, sweep
from bench.workers import Job, Supervisor
from bench.workers import process as worker_process
from bench.workers import supervisor as worker_supervisor

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2}
GRID = (
    '[base]\nlevels = "0,0;0.3,0.4"\nt_changes = [0.05]\nt_move = 0.2\nt_end = 0.75\n'
    "[sweep]\nalgo = [{algos}]\n"
)


def _specs(bad: str) -> list[RunSpec]:
    """The misbehaving run first, then two plain ones (with one job they run after it, in new workers)."""
    return [RunSpec.make(bad, Scenario(**SHORT, t_end=0.75))] + [
        RunSpec.make("ctc-pid", Scenario(**SHORT, t_end=t)) for t in (0.75, 0.8)
    ]  # short runs that are still checked (0.5 s after the move)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.fixture()
def forked(monkeypatch, tmp_path):
    """Forked workers (they inherit the controllers registered here) and a folder for their notes."""
    if not sys.platform.startswith("linux"):
        pytest.skip("forked workers and /proc: Linux only")
    monkeypatch.setattr(worker_process, "START_METHOD", "fork")
    d = tmp_path / "notes"
    d.mkdir()
    monkeypatch.setenv("MISBEHAVING_DIR", str(d))
    return d


def _check_rest(rows: list[dict], out: Path) -> None:
    assert [r["status"] for r in rows[1:]] == ["ok", "ok"], [r["reason"] for r in rows]
    assert len(ResultsFile(out / "runs.csv").read()) == 3
    assert not (out / LOCK_FILE).exists()


def test_a_run_whose_step_never_returns_times_out_and_the_sweep_goes_on(tmp_path, forked):
    """With one job, a controller whose step sleeps forever is a failed row 'timed out after 1 s'; a new
    worker runs the other runs."""
    t0 = time.monotonic()
    rows = sweep(_specs("hang-ctc"), tmp_path / "out", jobs=1, progress=False, run_timeout=1.0)
    assert time.monotonic() - t0 < 60
    hung = rows[0]
    assert hung["status"] == "failed" and hung["reason"].startswith("timed out after 1 s"), hung["reason"]
    _check_rest(rows, tmp_path / "out")


def test_run_timeout_on_the_cli(tmp_path, forked, capsys):
    """`sweep --run-timeout 1`: the hung run is listed as failed (timed out), exit 3; a bad value, or the
    option with Dask, is one line and exit 2 (sweep and robust)."""
    grid = tmp_path / "g.toml"
    grid.write_text(GRID.format(algos='"hang-ctc", "ctc-pid"'))
    args = ["sweep", "--grid", str(grid), "--out", str(tmp_path / "out"), "--jobs", "1", "--quiet"]
    assert main([*args, "--run-timeout", "1"]) == 3
    err = capsys.readouterr().err
    assert "failed: hang-ctc" in err and "timed out after 1 s" in err, err
    study_file = ROOT / "studies" / "eddm_robustness.toml"
    study = ["robust", "--study", str(study_file), "--out", str(tmp_path / "r")]
    for command in (args, study):
        for bad in ("0", "-1", "nan", "inf"):
            assert main([*command, "--run-timeout", bad]) == 2
            err = capsys.readouterr().err.strip()
            assert err.startswith("error: run-timeout: must be a number of seconds > 0") and "\n" not in err
        assert main([*command, "--engine", "dask", "--local", "1", "--run-timeout", "5"]) == 2
        err = capsys.readouterr().err
        assert err == "error: run-timeout: applies to --engine pool, not to --engine dask\n"
    assert not (tmp_path / "r").exists()


def test_a_stopped_worker_is_killed_and_replaced(tmp_path, forked, monkeypatch):
    """A worker stopped by SIGSTOP (no heartbeat, no CPU time) is a failed row 'timed out' after the
    liveness timeout, long before its run's time limit; it is killed and the sweep goes on."""
    monkeypatch.setattr(worker_supervisor, "LIVENESS_TIMEOUT", 1.0)
    t0 = time.monotonic()
    rows = sweep(_specs("stop-ctc"), tmp_path / "out", jobs=1, progress=False)
    assert time.monotonic() - t0 < 60
    stopped = rows[0]
    assert stopped["status"] == "failed", stopped
    assert stopped["reason"].startswith("timed out: the worker process gave no sign of life for 1 s")
    assert not _alive(int((forked / "stopped").read_text()))
    _check_rest(rows, tmp_path / "out")


def test_a_crash_with_one_job_costs_only_its_run(tmp_path, forked):
    """With one job, a controller that calls os.abort() is a failed row (retried once in a new worker,
    'worker crashed twice ... killed by SIGABRT'); this process, the other runs and the lock are fine."""
    rows = sweep(_specs("abort-ctc"), tmp_path / "out", jobs=1, progress=False)
    crashed = rows[0]
    assert crashed["status"] == "failed" and crashed["reason"].startswith("worker crashed twice: ")
    assert "killed by SIGABRT" in crashed["reason"]
    _check_rest(rows, tmp_path / "out")


def test_a_killed_worker_with_one_job_on_the_cli(tmp_path):
    """`sweep --jobs 1` whose controller SIGKILLs its process: the sweep survives, records the run as failed,
    exits 3 and leaves no .sweep.lock (before, the run ran in the sweep's own process)."""
    grid = tmp_path / "g.toml"
    grid.write_text(GRID.format(algos='"kill-ctc", "ctc-pid"'))
    out = tmp_path / "out"
    driver = "import sys, tests.misbehaving; from bench.cli import main; sys.exit(main(sys.argv[1:]))"
    cmd = [
        sys.executable,
        "-c",
        driver,
        "sweep",
        "--grid",
        str(grid),
        "--out",
        str(out),
        "--jobs",
        "1",
        "--quiet",
    ]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 3, p.stderr
    assert (
        "Traceback" not in p.stderr and "worker crashed twice" in p.stderr and "killed by SIGKILL" in p.stderr
    )
    rows = {r["algo"]: r for r in ResultsFile(out / "runs.csv").read()}
    assert rows["kill-ctc"]["status"] == "failed" and rows["ctc-pid"]["status"] == "ok"
    assert not (out / LOCK_FILE).exists()


# -- the supervisor itself ------------------------------------------------------------------------


def compiling_then_sleeping(payload: tuple[float, float]):
    """Worker function: 'compile' (numba's compiler-lock event) for payload[0] s, sleep payload[1] s."""
    from numba.core import event

    with event.trigger_event("numba:compiler_lock"):
        time.sleep(payload[0])
    time.sleep(payload[1])
    yield os.getpid()


def counting(payload: int):
    """Worker function: yields 0, 1, ... payload - 1; raises for a negative payload."""
    if payload < 0:
        raise ValueError("a negative payload")
    yield from range(payload)


def test_the_run_clock_stops_while_numba_compiles(forked):
    """Time inside numba's compiler lock does not count against a run's limit; time outside does."""
    events = []
    with Supervisor(compiling_then_sleeping, 1) as sup:
        sup.run([Job("compiles", (1.5, 0.0), (0.8,)), Job("sleeps", (0.0, 1.5), (0.8,))], events.append)
    assert [(e.job.key, e.kind) for e in events] == [("compiles", "output"), ("sleeps", "timeout")]
    assert events[1].reason.startswith("timed out after 0.8 s")


def test_outputs_stream_in_order_and_an_exception_keeps_the_worker(forked):
    """A job's outputs arrive in order as events; a function that raises is a 'raised' event with the
    traceback, and the same worker runs the next job."""
    events = []
    with Supervisor(counting, 1) as sup:
        sup.run([Job("a", 3, (5.0,) * 3), Job("b", -1, (5.0,)), Job("c", 1, (5.0,))], events.append)
        pids = {w.process.pid for w in sup.workers}
    assert [(e.job.key, e.kind, e.part, e.value) for e in events if e.kind == "output"] == [
        ("a", "output", 0, 0),
        ("a", "output", 1, 1),
        ("a", "output", 2, 2),
        ("c", "output", 0, 0),
    ]
    raised = [e for e in events if e.kind == "raised"]
    assert len(raised) == 1 and "ValueError: a negative payload" in raised[0].reason
    assert len(pids) == 1


def test_workers_die_with_an_interrupted_supervisor(forked):
    """An exception in the event handler kills every worker at once and goes on (nothing is left running)."""
    seen = []

    def handle(event):
        seen.append(event)
        raise KeyboardInterrupt

    sup = Supervisor(compiling_then_sleeping, 2)
    with pytest.raises(KeyboardInterrupt):
        sup.run([Job("fast", (0.0, 0.0), (60.0,)), Job("slow", (0.0, 60.0), (60.0,))], handle)
    assert [e.job.key for e in seen] == ["fast"]
    pid = seen[0].value
    assert sup.workers == [] and not _alive(pid)


def test_a_workers_parent_death_kills_it_even_when_it_is_stopped():
    """SIGKILL of a supervisor's process ends its workers, also a stopped one (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG: Linux only")
    code = textwrap.dedent(
        """
        import os, signal, sys, time
        from bench import workers
        from bench.workers import process
        from tests.test_workers import compiling_then_sleeping
        process.START_METHOD = "fork"
        sup = workers.Supervisor(compiling_then_sleeping, 1)
        sup._start_one()
        w = sup.workers[0]
        w.give(workers.Job("x", (0.0, 60.0), (120.0,)))
        time.sleep(0.5)
        os.kill(w.process.pid, signal.SIGSTOP)
        print(w.process.pid, flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        pid = int(proc.stdout.readline())
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        t0 = time.monotonic()
        while _alive(pid) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert not _alive(pid)
    finally:
        proc.kill()
