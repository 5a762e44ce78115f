"""Tests of sweeps: determinism across worker counts, streaming rows, resume, refusing other grids."""

import json

import pytest

from bench import sweep as sweep_mod
from bench.results import NONDETERMINISTIC, ResultsFile
from bench.runner import RunSpec
from bench.scenarios import Scenario
from bench.sweep import sweep
from bench.workers import process as worker_process
from models.errors import ConfigError

SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2, "t_end": 0.75}
"""A short run that is still checked: it lasts SETTLE_TIME = 0.5 s after its move ends (0.25 s)."""


def _specs():
    sc = Scenario(**SHORT, dist="Cf+Zu", zu_time=0.2)
    return [
        RunSpec.make("ctc-pid", sc),
        RunSpec.make("mpc-npla", sc),
        RunSpec.make("mpc-npln", sc, Nu=1),
        RunSpec.make("ctc-pid2dof", Scenario(**SHORT, ref="step")),
    ]


def _stable(rows):
    return sorted(
        ({k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows), key=lambda r: r["run_id"]
    )


def test_one_and_two_jobs_give_identical_rows(tmp_path):
    """Rows (all but the timing columns) are the same with 1 and 2 worker processes."""
    a = sweep(_specs(), tmp_path / "a", jobs=1, progress=False)
    b = sweep(_specs(), tmp_path / "b", jobs=2, progress=False)
    assert _stable(a) == _stable(b)
    assert _stable(ResultsFile(tmp_path / "b" / "runs.csv").read()) == _stable(b)


def test_resume_skips_finished_runs(tmp_path, monkeypatch):
    """--resume keeps finished rows and runs only what is missing."""
    out = tmp_path / "r"
    first = sweep(_specs()[:2], out, grid="g", progress=False)
    calls = []
    real = sweep_mod._run_pool  # given the runs to do (they run in worker processes)

    def counted(tasks, *a):
        calls.extend(s.label() for s, _ in tasks)
        return real(tasks, *a)

    monkeypatch.setattr(sweep_mod, "_run_pool", counted)
    with pytest.raises(ConfigError, match="different grid"):
        sweep(_specs(), out, grid="g", resume=True, progress=False)
    # same grid, one row lost (as after an interruption): only that run is redone
    rf = ResultsFile(out / "runs.csv")
    rf.start(rf.read()[:1])
    with (out / "runs.csv").open("a") as fh:
        fh.write("torn,line")
    rows = sweep(_specs()[:2], out, grid="g", resume=True, progress=False)
    assert len(calls) == 1 and len(rows) == 2
    assert _stable(rows) == _stable(first)


def test_other_grid_in_out_folder_is_refused_untouched(tmp_path):
    """An output folder with another grid's results is refused before anything is written."""
    out = tmp_path / "o"
    sweep(_specs()[:1], out, progress=False)
    before = (out / "runs.csv").read_text(), (out / "provenance.json").read_text()
    with pytest.raises(ConfigError, match="out: .* different grid"):
        sweep(_specs()[1:2], out, progress=False)
    assert ((out / "runs.csv").read_text(), (out / "provenance.json").read_text()) == before


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    """A run that raises is a failed row with its reason; the other runs still finish."""
    real = sweep_mod.run

    def flaky(spec):
        if spec.algo == "mpc-npla":
            raise RuntimeError("boom")
        return real(spec)

    monkeypatch.setattr(sweep_mod, "run", flaky)
    monkeypatch.setattr(worker_process, "START_METHOD", "fork")  # a forked worker sees the patched run
    rows = sweep(_specs(), tmp_path / "f", progress=False)
    by_algo = {r["algo"]: r for r in rows}
    assert by_algo["mpc-npla"]["status"] == "failed" and "boom" in by_algo["mpc-npla"]["reason"]
    assert sum(r["status"] == "ok" for r in rows) == 3


def test_provenance_is_written(tmp_path):
    """The output folder holds provenance: grid hash, versions, CPU, commit."""
    sweep(_specs()[:1], tmp_path / "p", grid="mine", progress=False)
    prov = json.loads((tmp_path / "p" / "provenance.json").read_text())
    assert prov["grid"] == "mine" and prov["n_runs"] == 1
    assert {"mujoco", "numpy", "proxsuite"} <= set(prov["versions"])
    assert prov["cpu"] and prov["commit"]


def started_run(spec):
    """bench.runner.run, after leaving a file named by the time it started and the run id (pool test)."""
    import os
    import time
    from pathlib import Path

    from bench.runner import run

    (Path(os.environ["EDDM_SWEEP_ORDER_DIR"]) / f"{time.monotonic_ns():020d}-{spec.run_id()}").touch()
    return run(spec)


def test_expected_cost_ranks_longer_and_predictive_runs_higher():
    """The scheduling estimate grows with the horizon t_end and with a predictive controller's N x Nu."""
    short, long = Scenario(**SHORT), Scenario(**{**SHORT, "t_end": 1.0})
    cost = sweep_mod.expected_cost
    assert cost(RunSpec.make("ctc-pid", long)) > cost(RunSpec.make("ctc-pid", short))
    assert cost(RunSpec.make("mpc-npla", short, Nu=2)) > cost(RunSpec.make("ctc-pid", short))
    assert cost(RunSpec.make("mpc-npla", short, Nu=3)) > cost(RunSpec.make("mpc-npla", short, Nu=2))
    assert cost(RunSpec("no-such-algo", short)) == 0.0


def test_the_pool_hands_out_the_longest_runs_first(tmp_path, monkeypatch):
    """With two workers the first two runs started are the two of highest expected cost; rows do not
    depend on the order."""
    monkeypatch.setenv("EDDM_SWEEP_ORDER_DIR", str(tmp_path))
    specs = [RunSpec.make("ctc-pid", Scenario(**{**SHORT, "t_end": 0.75 + 0.05 * i})) for i in range(5)]
    rows = sweep(specs, tmp_path / "out", jobs=2, progress=False, run_fn=started_run)
    started = [p.name.split("-", 1)[1] for p in sorted(tmp_path.glob("0*"))]
    assert len(started) == 5
    assert set(started[:2]) == {specs[4].run_id(), specs[3].run_id()}
    assert [r["run_id"] for r in rows] == [s.run_id() for s in specs]  # returned in grid order


def test_deterministic_column(tmp_path):
    """runs.csv says which runs are reproducible: False for --delay measured only, read back as booleans;
    deterministic_rows (what golden comparisons may use) leaves the measured run out; a failed row
    keeps its scenario's value."""
    from bench.results import deterministic_rows, failed_row

    sc = Scenario(**SHORT)
    fixed = RunSpec.make("ctc-pid", sc)
    measured = RunSpec.make("ctc-pid", Scenario(**SHORT, delay_source="measured"))
    rows = sweep([fixed, measured], tmp_path / "o", progress=False)
    assert [r["deterministic"] for r in rows] == [True, False]
    back = ResultsFile(tmp_path / "o" / "runs.csv").read()
    assert sorted((r["run_id"], r["deterministic"]) for r in back) == sorted(
        [(fixed.run_id(), True), (measured.run_id(), False)]
    )
    assert all(type(r["deterministic"]) is bool for r in back)
    assert [r["run_id"] for r in deterministic_rows(back)] == [fixed.run_id()]
    assert failed_row(measured, "x")["deterministic"] is False and failed_row(fixed, "x")["deterministic"]


def test_a_bad_boolean_is_an_unparsable_row(tmp_path):
    """A deterministic field that is not True or False makes its row unparsable, with the reason."""
    rows = sweep(_specs()[:1], tmp_path / "o", progress=False)
    path = tmp_path / "o" / "runs.csv"
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    lines.append(lines[1].replace(",True,", ",maybe,"))
    path.write_text("".join(lines))
    good, bad = ResultsFile(path).scan()
    assert [r["run_id"] for r in good] == [rows[0]["run_id"]]
    assert len(bad) == 1 and "deterministic: 'maybe' is not True or False" in bad[0]


def test_resume_reruns_rows_of_unknown_status_or_non_finite_numbers(tmp_path, monkeypatch):
    """--resume keeps only rows it can trust: a status this runner does not give ('great') or an ok row
    whose ISE is NaN is run again, and its row replaced by the real one."""
    import math

    out = tmp_path / "r"
    specs = _specs()[:3]
    first = sweep(specs, out, grid="g", progress=False)
    rf = ResultsFile(out / "runs.csv")
    tampered = [dict(r) for r in rf.read()]
    tampered[0]["status"] = "great"
    tampered[1]["ise"] = math.nan
    rf.start(tampered)
    calls = []
    real = sweep_mod._run_pool  # given the runs to do (they run in worker processes)

    def counted(tasks, *a):
        calls.extend(s.run_id() for s, _ in tasks)
        return real(tasks, *a)

    monkeypatch.setattr(sweep_mod, "_run_pool", counted)
    rows = sweep(specs, out, grid="g", resume=True, progress=False)
    assert sorted(calls) == sorted(r["run_id"] for r in tampered[:2])
    assert _stable(rows) == _stable(first)
