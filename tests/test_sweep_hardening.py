"""Tests of sweep robustness: signals, orphans, crashed workers, exit codes, the folder lock, bad files."""

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bench import sweep as sweep_mod
from bench.cli import main
from bench.results import NONDETERMINISTIC, Provenance, ResultsFile
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from bench.sweep import sweep
from bench.workers import process as worker_process
from models.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
ENV = "EDDM_SWEEP_TEST_DIR"
"""Folder where the fake run functions below find their modes and leave their pids."""
TINY_GRID = (
    '[base]\nlevels = "0,0;0.3,0.4"\nt_changes = [0.05]\nt_move = 0.2\n'
    '[sweep]\nalgo = ["ctc-pid"]\nt_end = [0.75, 0.8]\n'
)
"""Two short runs that are still checked (they last 0.5 s after the move ends at 0.25 s)."""


def tiny_specs(n: int = 4) -> list[RunSpec]:
    """n distinct closed-loop runs (status ok) of about 10 ms each, of one expected cost (the pool
    hands them out in this order: the tests below pick which run sleeps or crashes by its index)."""
    return [
        RunSpec.make(
            "ctc-pid",
            Scenario(levels=((0.0, 0.0), (0.3, 0.4)), t_changes=(0.05,), t_move=0.2 + 0.01 * i, t_end=0.8),
        )
        for i in range(n)
    ]


def marked_run(spec: RunSpec):
    """bench.runner.run, after noting this worker's pid and acting out the spec's mode (if any).

    Modes (file ``mode-RUN_ID`` in $EDDM_SWEEP_TEST_DIR): ``sleep:S`` sleeps S seconds first,
    ``crash`` kills the worker, ``crash-once`` kills it on the first attempt only.
    """
    d = Path(os.environ[ENV])
    (d / f"pid-{os.getpid()}").touch()
    mode_file = d / f"mode-{spec.run_id()}"
    mode = mode_file.read_text() if mode_file.exists() else ""
    if mode.startswith("sleep:"):
        time.sleep(float(mode.split(":")[1]))
    elif mode == "crash":
        os._exit(9)
    elif mode == "crash-once":
        marker = d / f"crashed-{spec.run_id()}"
        if not marker.exists():
            marker.touch()
            os._exit(9)
    return run(spec)


_SEEN_RESULTS = []


def slow_first_result(result) -> None:
    """An on_result that keeps the parent busy for 3 s with the first result."""
    _SEEN_RESULTS.append(result.spec.label())
    if len(_SEEN_RESULTS) == 1:
        time.sleep(3.0)


def _stable(rows):
    return sorted(
        ({k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows), key=lambda r: r["run_id"]
    )


def _modes(d: Path, specs, modes: dict[int, str]) -> None:
    for i, mode in modes.items():
        (d / f"mode-{specs[i].run_id()}").write_text(mode)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")  # a zombie has exited
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


def _worker_pids(d: Path) -> set[int]:
    return {int(p.name.split("-")[1]) for p in d.glob("pid-*")}


def _wait_for(cond, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _rows(out: Path) -> list[dict]:
    path = out / "runs.csv"
    return ResultsFile(path).read() if path.exists() else []


DRIVER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from bench.sweep import SweepInterrupted, sweep
    from tests.test_sweep_hardening import marked_run, slow_first_result, tiny_specs

    on_result = slow_first_result if sys.argv[3] == "slow-on-result" else None
    try:
        sweep(tiny_specs(int(sys.argv[2])), Path(sys.argv[1]), grid="t", jobs=2, progress=False,
              run_fn=marked_run, on_result=on_result)
    except SweepInterrupted as exc:
        sys.exit(128 + exc.signum)
    """
)


def _driver(out: Path, d: Path, n: int, extra: str = "-") -> subprocess.Popen:
    env = dict(os.environ, **{ENV: str(d)}, PYTHONWARNINGS="ignore")
    return subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(out), str(n), extra],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_workers_within_1s_and_keeps_finished_rows(tmp_path, sig):
    """SIGINT/SIGTERM stop both busy workers within 1 s; the finished rows stay; resume completes exactly."""
    d, out = tmp_path / "d", tmp_path / "out"
    d.mkdir()
    specs = tiny_specs(6)
    _modes(d, specs, {1: "sleep:60", 3: "sleep:60"})  # runs 0 and 2 finish, then both workers sleep
    proc = _driver(out, d, 6)
    try:
        _wait_for(lambda: len(_rows(out)) == 2 and len(_worker_pids(d)) == 2, 60, "two rows")
        time.sleep(0.3)  # both workers now inside their 60 s runs
        pids = _worker_pids(d)
        assert all(map(_alive, pids))
        t0 = time.monotonic()
        proc.send_signal(sig)
        _wait_for(lambda: not any(map(_alive, pids)), 10, "the workers to exit")
        elapsed = time.monotonic() - t0
        code = proc.wait(timeout=10)
    finally:
        proc.kill()
        err = proc.stderr.read()
    assert code == 128 + sig, err
    assert elapsed < 1.0, f"workers stopped after {elapsed:.2f} s"
    assert "Traceback" not in err
    rows = _rows(out)
    assert sorted(r["run_id"] for r in rows) == sorted(specs[i].run_id() for i in (0, 2))
    assert not (out / sweep_mod.LOCK_FILE).exists()
    resumed = sweep(specs, out, grid="t", resume=True, progress=False)
    whole = sweep(specs, tmp_path / "whole", grid="t", progress=False)
    assert _stable(resumed) == _stable(whole) == _stable(_rows(out))


def test_rows_finished_while_the_parent_was_busy_are_kept(tmp_path):
    """A run that finishes while the parent handles another result and a SIGINT comes is still recorded."""
    d, out = tmp_path / "d", tmp_path / "out"
    d.mkdir()
    specs = tiny_specs(5)
    _modes(d, specs, {1: "sleep:0.5", 2: "sleep:60", 3: "sleep:60", 4: "sleep:60"})
    proc = _driver(out, d, 5, "slow-on-result")
    try:
        _wait_for(lambda: len(_rows(out)) >= 1, 60, "the first row")
        proc.send_signal(signal.SIGINT)  # while on_result holds the parent for 3 s
        code = proc.wait(timeout=20)
    finally:
        proc.kill()
        err = proc.stderr.read()
    assert code == 130, err
    assert sorted(r["run_id"] for r in _rows(out)) == sorted(s.run_id() for s in specs[:2])


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    """SIGKILL of the sweep's process leaves no worker behind (PR_SET_PDEATHSIG / watchdog)."""
    d, out = tmp_path / "d", tmp_path / "out"
    d.mkdir()
    specs = tiny_specs(2)
    _modes(d, specs, {0: "sleep:60", 1: "sleep:60"})
    proc = _driver(out, d, 2)
    try:
        _wait_for(lambda: len(_worker_pids(d)) == 2, 60, "two workers")
        pids = _worker_pids(d)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        _wait_for(lambda: not any(map(_alive, pids)), 2, "the orphaned workers to exit")
    finally:
        proc.kill()
        proc.stderr.read()


def test_watchdog_alone_ends_an_orphan(tmp_path):
    """Without PR_SET_PDEATHSIG (not Linux) the getppid watchdog still ends a worker whose parent died."""
    code = textwrap.dedent(
        """
        import os, subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c",
            "import os, time; from bench.workers import die_with_parent; "
            "die_with_parent(os.getppid(), use_pdeathsig=False); "
            "print(os.getpid(), flush=True); time.sleep(60)"],
            stdout=subprocess.PIPE, text=True)
        print(child.stdout.readline().strip(), flush=True)
        os._exit(0)
        """
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    pid = int(p.stdout.split()[0])
    _wait_for(lambda: not _alive(pid), 2, "the orphan to exit")


def test_a_crashed_worker_is_replaced_and_its_run_retried(tmp_path, monkeypatch):
    """A worker killed once is replaced and its run redone; a run that kills two workers is a failed row."""
    d = tmp_path / "d"
    d.mkdir()
    monkeypatch.setenv(ENV, str(d))
    specs = tiny_specs(4)
    _modes(d, specs, {0: "crash-once", 1: "crash"})
    rows = sweep(specs, tmp_path / "out", grid="t", jobs=2, progress=False, run_fn=marked_run)
    by_id = {r["run_id"]: r for r in rows}
    crashed = by_id[specs[1].run_id()]
    assert crashed["status"] == "failed" and crashed["reason"].startswith("worker crashed twice: ")
    assert "exit code 9" in crashed["reason"]
    others = [by_id[s.run_id()] for s in (specs[0], specs[2], specs[3])]
    assert all(r["status"] == "ok" for r in others)
    assert _stable(others) == _stable(sweep([specs[0], specs[2], specs[3]], tmp_path / "ref", progress=False))
    assert len(_rows(tmp_path / "out")) == 4


@pytest.mark.parametrize("method", ["spawn", "fork"])
def test_a_driver_only_algorithm_in_the_workers(tmp_path, monkeypatch, method):
    """A controller registered only in the driver: a spawned worker does not know it (a failed row with the
    fix, not an exception); a forked worker inherits it and runs it as this process does."""
    from controllers import registry

    monkeypatch.setattr(worker_process, "START_METHOD", method)
    entry = registry.entry("ctc-pid")
    registry.register(type(entry)(**{**entry.__dict__, "name": "driver-only-ctc"}))
    try:
        sc = tiny_specs(1)[0].scenario
        specs = [RunSpec.make("driver-only-ctc", sc), RunSpec.make("ctc-pid", sc)]
        rows = sweep(specs, tmp_path / "out", jobs=2, progress=False)
    finally:
        registry.unregister("driver-only-ctc")
    by_algo = {r["algo"]: r for r in rows}
    assert by_algo["ctc-pid"]["status"] == "ok"
    driver_only = by_algo["driver-only-ctc"]
    assert driver_only["run_id"] == specs[0].run_id()
    if method == "fork":
        assert driver_only["status"] == "ok" and driver_only["ise"] == by_algo["ctc-pid"]["ise"]
        return
    assert driver_only["status"] == "failed"
    assert (
        "unknown algorithm in the worker process: register it through the eddm_bench.controllers "
        in (driver_only["reason"])
    )


def test_work_never_raises():
    """_work turns a spec that cannot even be resolved into a failed row (failed_row itself would raise)."""
    spec = RunSpec("no-such-algo", tiny_specs(1)[0].scenario)
    row, result = sweep_mod._work(spec, True)
    assert result is None and row["status"] == "failed" and "no-such-algo" in row["reason"]
    assert row["run_id"] and row["label"].startswith("no-such-algo")
    kind, reason, _ = sweep_mod._attempt(spec, False, None, ("abc", "label"))
    assert kind == "failed" and reason.startswith("unknown algorithm in the worker process")


def _grid(tmp_path: Path) -> Path:
    grid = tmp_path / "tiny.toml"
    grid.write_text(TINY_GRID)
    return grid


def _sweep_cli(grid: Path, out: Path, *extra: str) -> int:
    return main(["sweep", "--grid", str(grid), "--out", str(out), "--quiet", "--jobs", "1", *extra])


def test_exit_code_3_when_a_run_failed_or_is_unstable(tmp_path, monkeypatch, capsys):
    """sweep exits 3 if a run failed, is unstable or unchecked, 0 with --allow-failures or when all are ok."""
    grid = _grid(tmp_path)
    monkeypatch.setattr(worker_process, "START_METHOD", "fork")  # a forked worker sees the patched run
    assert _sweep_cli(grid, tmp_path / "ok") == 0
    for status in ("failed", "unstable", "unchecked"):

        def bad_run(spec, status=status):
            result = run(spec)
            if spec.scenario.t_end > 0.775:
                result.status, result.reason = status, "made bad by the test"
            return result

        monkeypatch.setattr(sweep_mod, "run", bad_run)
        assert _sweep_cli(grid, tmp_path / status) == 3
        assert f"{status}: ctc-pid" in capsys.readouterr().err
        assert _sweep_cli(grid, tmp_path / status, "--allow-failures") == 0
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    help_text = capsys.readouterr().out
    assert "exit codes:" in help_text and "--allow-failures" in help_text
    assert all(f"\n  {code} " in help_text for code in (0, 2, 3, 130))


def test_a_second_sweep_into_a_locked_folder_is_refused(tmp_path, capsys):
    """While a sweep holds the folder, another gets a one-line 'in use by another sweep (pid N)', exit 2."""
    grid, out = _grid(tmp_path), tmp_path / "out"
    out.mkdir()
    with sweep_mod._locked(out):
        with pytest.raises(
            ConfigError, match=rf"out: {out} is in use by another sweep \(pid {os.getpid()}\)"
        ):
            sweep(tiny_specs(1), out, progress=False)
        assert _sweep_cli(grid, out) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"error: out: {out} is in use by another sweep (pid {os.getpid()})"
        assert not (out / "runs.csv").exists()
    assert _sweep_cli(grid, out) == 0
    assert not (out / sweep_mod.LOCK_FILE).exists()


def test_two_sweeps_started_at_once_leave_each_row_once(tmp_path):
    """Two sweeps into one folder at once: one runs, the other is refused or runs after; no row twice."""
    grid, out = _grid(tmp_path), tmp_path / "out"
    cmd = [sys.executable, "-m", "bench", "sweep", "--grid", str(grid), "--out", str(out), "--quiet"]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    procs = [subprocess.Popen(cmd + ["--jobs", "1"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)]
    procs.append(
        subprocess.Popen(cmd + ["--jobs", "1"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    )
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    assert 0 in [c for c, _ in results]
    for code, err in results:
        assert code == 0 or (code == 2 and "is in use by another sweep (pid " in err), err
    ids = [r["run_id"] for r in _rows(out)]
    assert len(ids) == 2 == len(set(ids))


def test_resume_keeps_one_row_per_run(tmp_path, monkeypatch):
    """--resume on a runs.csv with duplicated rows keeps the first finished row of each run, rewritten."""
    out = tmp_path / "r"
    specs = tiny_specs(2)
    first = sweep(specs, out, grid="g", progress=False)
    rf = ResultsFile(out / "runs.csv")
    a, b = first
    failed_a = dict(a, status="failed", reason="an older failure")
    later_a = dict(a, wall_s=123.0)
    rf.start([failed_a, a, later_a, b, b])
    calls = []
    real = sweep_mod._run_pool  # given the runs to do (they run in worker processes)

    def counted(tasks, *a):
        calls.extend(s for s, _ in tasks)
        return real(tasks, *a)

    monkeypatch.setattr(sweep_mod, "_run_pool", counted)
    rows = sweep(specs, out, grid="g", resume=True, progress=False)
    assert calls == []
    assert [r["run_id"] for r in rows] == [s.run_id() for s in specs]
    on_disk = rf.read()
    assert len(on_disk) == 2 and {r["run_id"]: r for r in on_disk}[a["run_id"]]["wall_s"] == a["wall_s"]
    assert len((out / "runs.csv").read_text().splitlines()) == 3


CORRUPT = {
    "non-utf8": b"run_id,label\n\xff\xfe\xfa not text\n",
    "binary": bytes(range(256)) * 4,
    "nul-filled": b"\x00" * 4096,
    "long-field": None,  # a valid header and a 200000-character field
    "directory": None,
}


def _corrupt(path: Path, kind: str) -> None:
    if kind == "directory":
        path.mkdir()
        (path / "x").write_text("x")
    elif kind == "long-field":
        header = ",".join(c for c, _ in __import__("bench.results").results.COLUMNS)
        path.write_text(header + "\r\n" + "a" * 200_000 + "\r\n")
    else:
        path.write_bytes(CORRUPT[kind])


@pytest.mark.parametrize("command", ["tables", "golden", "sweep --resume"])
@pytest.mark.parametrize("kind", list(CORRUPT))
def test_a_corrupted_runs_csv_is_one_line_exit_2(tmp_path, capsys, command, kind):
    """tables, golden --results and sweep --resume on a corrupted runs.csv: one line, exit 2, untouched."""
    from bench.grid import load_grid

    grid, out = _grid(tmp_path), tmp_path / "out"
    out.mkdir()
    name, specs = load_grid(grid)
    Provenance.collect(name, specs).write(out / "provenance.json")
    _corrupt(out / "runs.csv", kind)
    before = sorted(p.name for p in out.iterdir())
    if command == "tables":
        code = main(["tables", "--results", str(out)])
    elif command == "golden":
        code = main(["golden", "--results", str(out)])
    else:
        code = _sweep_cli(grid, out, "--resume")
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and "runs.csv" in err, err
    assert sorted(p.name for p in out.iterdir()) == before


@pytest.mark.parametrize("where", ["under-a-file", "proc", "sys", "proc-itself"])
def test_unwritable_out_is_one_line_exit_2(tmp_path, capsys, where):
    """--out under a file, in /proc or /sys: one line naming --out, exit 2."""
    f = tmp_path / "file"
    f.write_text("x")
    out = {
        "under-a-file": f / "out",
        "proc": Path("/proc/eddm-bench-out"),
        "sys": Path("/sys/eddm-bench-out"),
        "proc-itself": Path("/proc"),
    }[where]
    if where != "under-a-file" and not Path(f"/{where.split('-')[0]}").is_dir():
        pytest.skip("no /proc or /sys here")
    assert _sweep_cli(_grid(tmp_path), out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"error: out: cannot write to {out}"), err


def _csv_line(row: dict, **override: str) -> str:
    import csv
    import io

    from bench.results import COLUMNS, _encode

    buf = io.StringIO()
    csv.writer(buf).writerow([override.get(c, _encode(row[c], t)) for c, t in COLUMNS])
    return buf.getvalue()


def test_results_reader_reports_bad_rows(tmp_path):
    """scan() keeps the good rows and names each NUL, non-numeric, non-JSON or torn row by its line."""
    out = tmp_path / "s"
    rows = sweep(tiny_specs(2), out, progress=False)
    path = out / "runs.csv"
    good = path.read_text()
    torn = _csv_line(rows[1])
    path.write_text(
        good
        + "\x00" * 40
        + "\r\n"
        + _csv_line(rows[0], ise="abc")
        + _csv_line(rows[0], config='{"algo": "ctc')
        + torn[: len(torn) // 2]
    )
    kept, problems = ResultsFile(path).scan()
    assert _stable(kept) == _stable(rows)
    assert [p.split(":")[0] for p in problems] == ["line 4", "line 5", "line 6", "line 7"]
    assert "NUL" in problems[0] and "'abc' is not a float" in problems[1]
    assert "JSON" in problems[2] and "torn" in problems[3]
    assert _stable(ResultsFile(path).read()) == _stable(rows)


def test_an_aborted_sweep_keeps_rows_already_sent(tmp_path, monkeypatch):
    """When recording one result raises, results the other worker had already sent are still written."""
    d = tmp_path / "d"
    d.mkdir()
    monkeypatch.setenv(ENV, str(d))
    specs = tiny_specs(4)
    _modes(d, specs, {2: "sleep:60", 3: "sleep:60"})
    calls = []

    def on_result(result):
        calls.append(result.spec.label())
        if len(calls) == 1:
            time.sleep(1.5)  # the other worker's result arrives meanwhile
            raise RuntimeError("the recorder broke")

    out = tmp_path / "out"
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="the recorder broke"):
        sweep(specs, out, jobs=2, progress=False, run_fn=marked_run, on_result=on_result)
    assert time.monotonic() - t0 < 30
    assert sorted(r["run_id"] for r in _rows(out)) == sorted(s.run_id() for s in specs[:2])
    assert not any(map(_alive, _worker_pids(d)))


def _spawned_children(pid: int) -> set[int]:
    """The sweep workers of process pid: its children that are spawned interpreters or forks of it."""
    found = set()
    try:
        own = (Path("/proc") / str(pid) / "cmdline").read_bytes()
    except OSError:
        return found
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes()
            if ppid == pid and (b"spawn_main" in cmdline or cmdline == own):
                found.add(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_ctrl_c_stops_the_sweep_cli(tmp_path):
    """`python -m bench sweep`: SIGINT while both workers compute ends them within 1 s, exit 130, one line."""
    grid = tmp_path / "slow.toml"
    grid.write_text('[base]\nt_end = 30\n[sweep]\nalgo = ["mpc-no"]\ndist = ["Cf", "Cf+Zu", "Cf+P1"]\n')
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bench", "sweep", "--grid", str(grid), "--out", str(out), "--jobs", "2"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore")
    )
    try:
        _wait_for(lambda: len(_spawned_children(proc.pid)) == 2, 60, "two workers")
        time.sleep(0.3)  # the workers are starting (importing MuJoCo) or computing
        workers = _spawned_children(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _wait_for(lambda: not any(map(_alive, workers)), 10, "the workers to exit")
        elapsed = time.monotonic() - t0
        code = proc.wait(timeout=10)
    finally:
        proc.kill()
        err = proc.stderr.read()
    assert "Traceback" not in err, err
    assert code == 130 and elapsed < 1.0, (code, elapsed, err)
    assert err.strip().splitlines()[-1].startswith("interrupted (SIGINT); finished runs are kept in ")
    assert _rows(out) == [] and (out / "runs.csv").exists()


def inspecting_run(spec: RunSpec):
    """bench.runner.run, after writing the files this worker holds open (``fds-PID``) and, in mode
    ``sigterm`` (as marked_run's modes), sending itself SIGTERM (a worker must die of it)."""
    d = Path(os.environ[ENV])
    names = []
    for fd in Path("/proc/self/fd").iterdir():
        with contextlib.suppress(OSError):
            names.append(os.readlink(fd))
    (d / f"fds-{os.getpid()}").write_text("\n".join(names))
    mode_file = d / f"mode-{spec.run_id()}"
    if mode_file.exists() and mode_file.read_text() == "sigterm":
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)  # only reached if SIGTERM was caught: the run would then finish ok
    return run(spec)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers are forked on Linux only")
def test_forked_workers_keep_no_lock_and_die_of_sigterm(tmp_path, monkeypatch):
    """A forked worker closes its copy of the folder lock and of the other workers' pipes, and does not
    inherit the sweep's SIGTERM handler: SIGTERM kills it (a crash, retried, then a failed row)."""
    import threading

    assert threading.active_count() > 1 or worker_process.start_method() == "fork"
    monkeypatch.setattr(worker_process, "START_METHOD", "fork")
    d = tmp_path / "d"
    d.mkdir()
    monkeypatch.setenv(ENV, str(d))
    specs = tiny_specs(4)
    _modes(d, specs, {3: "sigterm"})
    rows = sweep(specs, tmp_path / "out", jobs=2, progress=False, run_fn=inspecting_run)
    by_id = {r["run_id"]: r for r in rows}
    bad = by_id[specs[3].run_id()]
    assert bad["status"] == "failed" and "killed by SIGTERM" in bad["reason"], bad["reason"]
    assert all(by_id[s.run_id()]["status"] == "ok" for s in specs[:3])
    held = [p.read_text() for p in d.glob("fds-*")]
    assert len(held) >= 2 and not any(sweep_mod.LOCK_FILE in h for h in held)  # one file per worker that ran


def test_start_method_forks_only_a_single_threaded_process(monkeypatch):
    """fork on Linux with one thread; spawn while another thread runs (or off Linux); START_METHOD forces."""
    import threading

    release = threading.Event()
    other = threading.Thread(target=release.wait, daemon=True)
    other.start()
    try:
        assert worker_process.start_method() == "spawn"
    finally:
        release.set()
        other.join()
    if threading.active_count() == 1:
        assert worker_process.start_method() == ("fork" if sys.platform.startswith("linux") else "spawn")
    monkeypatch.setattr(worker_process, "START_METHOD", "spawn")
    assert worker_process.start_method() == "spawn"
