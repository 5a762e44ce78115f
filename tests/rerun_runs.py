"""The runs and recordings of the bench.rerun tests: fixtures, loaded by tests/test_rerun_*.py as a plugin."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bench.rerun import SweepRecorder, log_run
from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from models.robots import load_robot
from tests.conftest import MENAGERIE, arms_skip_reason
from tests.rerun_read import ALGOS, PANDA, PANDA_ALGOS, SHORT


@pytest.fixture(scope="module")
def results() -> dict[str, RunResult]:
    """A short CTC-PID and MPC-NPLa run of the EDDM."""
    return {algo: run(RunSpec.make(algo, SHORT)) for algo in ALGOS}


@pytest.fixture(scope="module")
def files(results: dict[str, RunResult], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each run of ``results`` in its own .rrd, and both in one sweep file ('sweep')."""
    out = tmp_path_factory.mktemp("rrd")
    paths = {}
    for algo, result in results.items():
        paths[algo] = out / f"{algo}.rrd"
        log_run(result, rrd=paths[algo])
    sweep = out / "sweep.rrd"
    rec = SweepRecorder(sweep)
    for result in results.values():
        rec.add(result)
    rec.close()
    paths["sweep"] = sweep
    return paths


@pytest.fixture(scope="module")
def panda(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[RunResult, Path]]:
    """Short CTC-PID and MPC-NPLn runs of the 7-DOF Panda (offline Menagerie copy), each logged to a file."""
    why = arms_skip_reason()
    if why:
        pytest.skip(why)
    out = tmp_path_factory.mktemp("panda")
    runs = {}
    with pytest.MonkeyPatch.context() as mp:
        if not os.environ.get("MENAGERIE_ROOT"):
            mp.setenv("MENAGERIE_ROOT", str(MENAGERIE))
        home = load_robot(PANDA).home
        levels = (tuple(home), tuple(home + 0.05))  # a gentle move: the short run must end unsaturated
        scen = Scenario(robot=PANDA, dist="nominal", t_end=0.62, levels=levels, t_changes=(0.02,), t_move=0.1)  # checked
        for algo in PANDA_ALGOS:
            res = run(RunSpec.make(algo, scen))
            assert res.status == "ok", res.reason
            path = out / f"panda-{algo}.rrd"
            log_run(res, rrd=path)
            runs[algo] = (res, path)
    return runs
