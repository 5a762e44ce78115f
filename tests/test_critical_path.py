"""The Fig. 2 critical paths of bench perf and run --json are consistent with the measured phases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main
from bench.perf.controllers import critical_path
from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from controllers.base import Diagnostics

SHORT = {
    "t_end": 0.4,
    "t_changes": (0.15,),
    "levels": ((0.0, 0.0), (1.13, 1.10)),
    "dist": "Cf+Zu",
    "zu_time": 0.3,
}


def _synthetic(phases: list[tuple[float, float, float]], algo: str = "mpc-npla", **options) -> RunResult:
    """A RunResult whose diagnostics carry the given (free, lin, opt) phases [us], total = their sum + 1
    us."""
    spec = RunSpec.make(algo, Scenario(**SHORT), **options)
    diags = [Diagnostics(t_free_us=f, t_lin_us=l, t_opt_us=o) for f, l, o in phases]
    total = np.array([f + l + o + 1.0 for f, l, o in phases]) * 1e-6
    z = np.zeros((len(phases), 2))
    return RunResult(
        spec, np.zeros(len(phases) + 1), np.zeros((len(phases) + 1, 4)), z, z, z, z, total, diags
    )


def test_structures_follow_their_definitions():
    """serial = free + lin + opt, parallel = max(free, lin) + opt, supervisory = free + opt (+ mean lin
    amortised)."""
    phases = [(10.0, 30.0, 5.0), (12.0, 0.0, 6.0), (11.0, 0.0, 5.0), (10.0, 32.0, 7.0)]
    cp = critical_path(_synthetic(phases, nrlin=3))
    f, l, o = (np.array(c) for c in zip(*phases, strict=True))
    assert cp["serial"]["median"] == pytest.approx(np.median(f + l + o))
    assert cp["parallel"]["median"] == pytest.approx(np.median(np.maximum(f, l) + o))
    assert cp["supervisory"]["median"] == pytest.approx(np.median(f + o))
    assert cp["supervisory_amortised"]["median"] == pytest.approx(np.median(f + o + l.mean()))
    assert cp["supervisory_lin"]["median"] == pytest.approx(31.0)  # samples 0 and 3
    assert cp["nrlin"] == 3 and cp["supervisory_deadline_us"] == pytest.approx(3 * 5000.0)
    assert cp["total"]["median"] == pytest.approx(np.median(f + l + o + 1.0))


@pytest.mark.parametrize(
    ("algo", "options"),
    [("mpc-npla", {}), ("mpc-npla", {"nrlin": 10}), ("mpc-npln", {}), ("mpc-no", {}), ("ctc-pid", {})],
)
def test_measured_paths_are_ordered(algo, options):
    """On a measured run: parallel <= serial, supervisory <= serial (strictly on the refresh samples when
    N_rlin > 1)."""
    res = run(RunSpec.make(algo, Scenario(**SHORT), **options))
    cp = critical_path(res)
    for stat in ("median", "p99"):
        assert cp["parallel"][stat] <= cp["serial"][stat] + 1e-9
        assert cp["supervisory"][stat] <= cp["serial"][stat] + 1e-9
        assert cp["parallel"][stat] >= 0.0
    ph = np.array([(d.t_free_us, d.t_lin_us, d.t_opt_us) for d in res.diagnostics])
    assert np.all(np.maximum(ph[:, 0], ph[:, 1]) + ph[:, 2] <= ph.sum(axis=1) + 1e-9)
    nrlin = options.get("nrlin", 1)
    if (
        nrlin > 1
    ):  # the linearisation runs at k = 0, N_rlin, ...: there the supervisory path is strictly shorter
        refresh = np.arange(len(ph)) % nrlin == 0
        assert np.all(ph[refresh, 0] + ph[refresh, 2] < ph[refresh].sum(axis=1))
        assert ph[refresh, 1].min() > 10.0 * np.median(ph[~refresh, 1])
        assert cp["supervisory_lin"]["median"] == pytest.approx(np.median(ph[refresh, 1]))
    assert cp["serial"]["median"] <= cp["total"]["median"] + 1e-9


def test_run_json_reports_the_critical_paths(capsys):
    """`bench run --json` carries critical_path_us with serial, parallel and supervisory medians and p99."""
    assert (
        main(
            [
                "run",
                "--algo",
                "mpc-npla",
                "--nrlin",
                "5",
                "--t-end",
                "1.15",
                "--changes",
                "0.15",
                "--levels",
                "0,0;1.13,1.10",
                "--json",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    cp = doc["critical_path_us"]
    for key in ("serial", "parallel", "supervisory"):
        assert set(cp[key]) == {"median", "p99"} and cp[key]["median"] > 0.0
    assert cp["nrlin"] == 5 and doc["deterministic"] is True
