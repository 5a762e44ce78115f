"""Fault injection: a broken QP, Jacobian or plant, an infinite ISE, untracked loops: all in the status.

Nothing that went wrong may be reported ``ok``: a QP that raises, answers NaN, answers out of
its bounds (1e9) or answers -50 times its optimum must send every affected sample down the
fallback chain (``degraded``, with the fallbacks counted); a NaN Jacobian leaves only the hold,
and the arm then does not track (``unstable``); a MuJoCo blow-up and a non-finite ISE are
``failed`` with the reason; the loops of the hostile test pass that did not track are
``unstable``.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import controllers.qp as qp
from bench.cli import build_parser, main, spec_from_args
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from models.plants import MujocoPlant, PlantError
from tests.conftest import as_python

FAULTS = {
    "raise": "injected QP failure",
    "nan": "not finite",
    "out of bounds": "the QP answer violates its",
    "-50 x optimum": "worse than holding u(k-1)",
}
"""Each injected QP fault and the words of the reason it must leave."""


def _broken_solve(original, fault):
    def solve(self, H, g, C, l, u, lb, ub):  # noqa: ANN001, ANN202, E741
        if fault == "raise":
            raise qp.QpSolveError("injected QP failure")
        sol = original(self, H, g, C, l, u, lb, ub)
        if fault == "nan":
            x = np.full_like(sol.x, np.nan)
        elif fault == "out of bounds":
            x = np.full_like(sol.x, 1e9)
        else:
            x = -50.0 * sol.x
        return qp.QpSolution(x, sol.status, sol.iterations, sol.note)

    return solve


def _every_qp_to_the_backend(monkeypatch):  # noqa: ANN001, ANN202
    """Send every QP to the backend: the compiled MPC-NPLn answers QPs whose unconstrained minimiser is
    strictly feasible in its kernel, which a broken backend's fault would never reach."""
    from controllers.mpc.engine import StepEngine

    monkeypatch.setattr(StepEngine, "interior_answers", False)


def _assert_torques_sane(result):
    u_max = result.spec.scenario.robot_obj.u_max
    assert np.all(np.isfinite(result.u)) and np.all(np.abs(result.u) <= u_max + 1e-9)


@pytest.mark.parametrize("fault", FAULTS)
@pytest.mark.parametrize("algo", ["mpc-npln", "mpc-no"])
def test_broken_qp_is_degraded_with_fallbacks_counted(monkeypatch, algo, fault):
    """A proxsuite QP raising, answering NaN, 1e9 or -50x its optimum: degraded, each bad answer counted."""
    monkeypatch.setattr(qp.ProxsuiteDense, "solve", _broken_solve(qp.ProxsuiteDense.solve, fault))
    _every_qp_to_the_backend(monkeypatch)
    result = run(RunSpec.make(algo, Scenario(dist="Cf+Zu"), solver="proxsuite"))
    n = result.metrics["samples"]
    assert result.status == "degraded", (result.status, result.reason)
    assert FAULTS[fault] in result.reason
    # -50 x a zero optimum (the arm at rest on its reference at k = 0) is still the optimum
    assert result.metrics["fallbacks"] >= n - 1
    assert sum(d.degraded for d in result.diagnostics) == result.metrics["fallbacks"]
    assert n == result.spec.scenario.n_samples  # the loop ran to the end
    _assert_torques_sane(result)


def test_a_broken_backend_meets_only_the_qps_with_an_active_limit(monkeypatch):
    """With the interior answers on (the default), the compiled MPC-NPLn still validates and counts every
    QP the broken backend answers: a step reference saturates the torque in some samples only."""
    monkeypatch.setattr(qp.ProxsuiteDense, "solve", _broken_solve(qp.ProxsuiteDense.solve, "nan"))
    result = run(RunSpec.make("mpc-npln", Scenario(ref="step", dist="Cf"), solver="proxsuite"))
    fallbacks, n = result.metrics["fallbacks"], result.metrics["samples"]
    assert result.status == "degraded" and FAULTS["nan"] in result.reason
    assert 0 < fallbacks < n
    assert sum(d.iterations == 0 and not d.degraded for d in result.diagnostics) == n - fallbacks
    _assert_torques_sane(result)


@pytest.mark.parametrize("fault", ["raise", "nan", "out of bounds"])
def test_broken_qpsolvers_backend_is_degraded(monkeypatch, fault):
    """The same through a qpsolvers backend (daqp): its bad answers are caught and counted too."""
    if "daqp" not in qp.installed_solvers():
        pytest.skip("daqp is not installed")
    monkeypatch.setattr(qp.QpsolversBackend, "solve", _broken_solve(qp.QpsolversBackend.solve, fault))
    result = run(RunSpec.make("mpc-npln", Scenario(dist="Cf+Zu"), solver="daqp"))
    assert result.status == "degraded" and FAULTS[fault] in result.reason
    assert result.metrics["fallbacks"] == result.metrics["samples"]
    _assert_torques_sane(result)


def test_degraded_run_exits_0_and_says_so(monkeypatch, capsys):
    """`bench run` of a degraded run exits 0 and reports the status and the fallback count."""
    monkeypatch.setattr(qp.ProxsuiteDense, "solve", _broken_solve(qp.ProxsuiteDense.solve, "raise"))
    _every_qp_to_the_backend(monkeypatch)
    assert main(["run", "--algo", "mpc-npln", "--solver", "proxsuite", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "degraded" and doc["fallbacks"] == 500 and "injected" in doc["reason"]


def _python_mpc_kernels(monkeypatch):  # noqa: ANN001, ANN202
    """The MPC's kernels from their Python source, so that a kernel they call can be replaced."""
    from controllers.mpc import optimisers, prediction, sample

    as_python(monkeypatch, sample, optimisers, prediction)


@pytest.mark.parametrize("algo", ["mpc-npln", "mpc-npla"])
def test_nan_jacobian_leaves_only_the_hold_and_is_unstable(monkeypatch, algo):
    """NaN Jacobians: every optimiser fails, every torque is a hold of u(k-1), the arm does not track."""
    _python_mpc_kernels(monkeypatch)

    def nan_jacobians(P, n, T, x, u, A, B):  # noqa: ANN001, ANN202
        A[:] = np.nan
        B[:] = np.nan

    monkeypatch.setattr("controllers.mpc.prediction.jacobians_into", nan_jacobians)
    qp = {"solver": "proxsuite"} if algo != "mpc-npla" else {}  # MPC-NPLa takes no QP solver
    result = run(RunSpec.make(algo, Scenario(dist="Cf+Zu"), **qp))
    n = result.metrics["samples"]
    assert result.status == "unstable", (result.status, result.reason)
    assert "after settling" in result.reason
    assert result.metrics["fallbacks"] == n and all(d.status == "hold" for d in result.diagnostics)
    _assert_torques_sane(result)


def test_nan_sensitivities_send_mpc_no_down_the_chain(monkeypatch):
    """MPC-NO with NaN prediction sensitivities: its QP data are not finite, MPC-NPLn answers; degraded."""
    _python_mpc_kernels(monkeypatch)
    from controllers.mpc import prediction

    original = prediction.outputs_sens

    def nan_sens(P, T, F, I, z, Y, J):  # noqa: ANN001, ANN202
        original(P, T, F, I, z, Y, J)
        J[:] = np.nan

    monkeypatch.setattr("controllers.mpc.optimisers.outputs_sens", nan_sens)
    result = run(RunSpec.make("mpc-no", Scenario(dist="Cf+Zu")))
    assert result.status == "degraded" and "mpc-npln: mpc-no failed" in result.reason
    assert result.metrics["fallbacks"] == result.metrics["samples"]


def test_mujoco_warning_raises_plant_error_and_writes_no_log(tmp_path, monkeypatch):
    """A huge external torque makes MuJoCo warn (bad QACC) and reset: PlantError, and no MUJOCO_LOG.TXT."""
    monkeypatch.chdir(tmp_path)
    plant = MujocoPlant.eddm()
    with pytest.raises(PlantError, match="mjWARN_BADQACC"):
        plant.step([0.0, 0.0], 50, [0.0, 1e12])
    assert list(tmp_path.iterdir()) == []


def test_mujoco_blow_up_fails_the_run_with_the_reason(tmp_path, monkeypatch):
    """A run whose plant blows up mid-way is failed with MuJoCo's reason, ISE NaN, the simulated part kept."""
    monkeypatch.chdir(tmp_path)

    def huge(self, t):  # noqa: ANN001, ANN202 - beyond the scenario's 1e6 N m cap, on purpose
        return np.array([0.0, 1e12]) if t >= 0.5 - 1e-9 else np.zeros(2)

    monkeypatch.setattr(Scenario, "external_torque", huge)
    result = run(RunSpec.make("mpc-npln", Scenario(dist="Cf+Zu")))
    assert result.status == "failed"
    assert (
        "plant error at t = 0.5000 s" in result.reason and "MuJoCo reported mjWARN_BADQACC" in result.reason
    )
    assert np.isnan(result.metrics["ise"])
    assert result.metrics["samples"] == 101 and np.all(np.isfinite(result.x[:101]))
    assert list(tmp_path.iterdir()) == []


def test_infinite_ise_is_failed_not_ok():
    """Levels of 1e300 rad give an infinite ISE: the run is failed with that reason (the CLI exits 1)."""
    args = build_parser().parse_args(["run", "--algo", "ctc-pid", "--levels", "0,0;1e300,1;1,1"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the overflow of e^2 is the point
        result = run(spec_from_args(args))
    assert result.status == "failed" and "ISE is not finite" in result.reason
    assert not np.isfinite(result.metrics["ise"])


UNSTABLE = [
    ["--algo", "ctc-pid", "--tc", "0.1"],
    ["--algo", "ctc-pid", "--dist", "payload:20"],
    ["--algo", "mpc-npln", "--dist", "payload:20"],
    ["--algo", "mpc-npln", "--tc", "0.02", "--delay", "3"],
]
"""Loops of the hostile test pass that reported ok although they did not track."""


@pytest.mark.parametrize("args", UNSTABLE, ids=[" ".join(a) for a in UNSTABLE])
def test_loops_that_do_not_track_are_unstable(args):
    """Each of these loops ends far from its reference (or overshoots, or saturates): unstable, not ok."""
    result = run(spec_from_args(build_parser().parse_args(["run", *args])))
    assert result.status == "unstable", (result.status, result.reason, result.metrics["ise"])
    assert "after settling" in result.reason
    e = np.abs(result.q_ref[-1] - result.q[-1])
    assert e.max() > 0.1


def test_unstable_run_exits_1(capsys):
    """`bench run` of an unstable loop exits 1 and prints the status with its reason."""
    assert main(["run", "--algo", "ctc-pid", "--tc", "0.1"]) == 1
    assert "status   unstable: |e|" in capsys.readouterr().out
