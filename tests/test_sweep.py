"""Tests of sweeps: determinism across worker counts, streaming rows, resume, refusing other grids."""

import json

import pytest

from bench import sweep as sweep_mod
from bench.results import NONDETERMINISTIC, ResultsFile
from bench.runner import RunSpec
from bench.scenarios import Scenario
from bench.sweep import sweep
from models.errors import ConfigError

SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2, "t_end": 0.3}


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
    real = sweep_mod._work
    monkeypatch.setattr(sweep_mod, "_work", lambda s, k: (calls.append(s.label()), real(s, k))[1])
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
