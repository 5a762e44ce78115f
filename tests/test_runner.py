"""Tests of the closed-loop runner: conformance of every controller, timing, delay, failure."""

import numpy as np
import pytest

from bench import runner
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from controllers.base import Diagnostics, StepResult
from controllers.registry import ALGORITHMS

SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2, "t_end": 0.4}


@pytest.mark.parametrize("algo", ALGORITHMS)
@pytest.mark.parametrize(
    "scen",
    [
        {"ref": "cubic", "dist": "Cf"},
        {"ref": "step", "dist": "Cf+Zu", "zu_time": 0.2},
        {"ref": "cubic", "dist": "Cf+P1", "delay": 1, "plant": "euler"},
        {"ref": "cubic", "dist": "payload:1", "Tc": 0.01},
    ],
    ids=["cubic-Cf", "step-Zu", "P1-delay-euler", "payload-Tc10ms"],
)
def test_every_controller_in_every_scenario_kind(algo, scen):
    """Every registered controller closes the loop in every scenario kind with in-limit torques."""
    spec = RunSpec.make(algo, Scenario(**SHORT, **scen))
    res = run(spec)
    assert res.status == "ok", res.reason
    n = spec.scenario.n_samples
    assert res.u.shape == (n, 2) and res.x.shape == (n + 1, 4) and len(res.diagnostics) == n
    assert np.all(np.abs(res.u) <= np.array([200.0, 15.0]) + 1e-9)
    assert np.isfinite(res.metrics["ise"]) and res.metrics["ise"] > 0
    assert res.metrics["ise"] < 0.05


def test_delay_shifts_the_applied_torque():
    """With a delay of d samples the torque acting over [k, k+1) is the one computed at k - d."""
    for d in (1, 2):
        res = run(RunSpec.make("ctc-pid", Scenario(**SHORT, delay=d)))
        np.testing.assert_array_equal(res.u_applied[d:], res.u[:-d])
        assert not res.u_applied[:d].any()


def test_zu_acts_from_its_time():
    """The Zu torque is recorded on joint 2 from zu_time on, and nowhere before."""
    res = run(RunSpec.make("ctc-pid", Scenario(**SHORT, dist="Cf+Zu", zu_time=0.2)))
    k = int(round(0.2 / 0.005))
    assert not res.tau_ext[:k].any()
    np.testing.assert_array_equal(res.tau_ext[k:], np.tile([0.0, 4.0], (len(res.tau_ext) - k, 1)))


def test_runs_are_deterministic():
    """The same spec gives bit-identical trajectories."""
    spec = RunSpec.make("mpc-npln", Scenario(**SHORT, dist="Cf+Zu", zu_time=0.2))
    a, b = run(spec), run(spec)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)


class _Broken:
    name = "broken"
    horizon = 0

    def __init__(self, mode):
        self.mode, self.k = mode, 0

    def reset(self, x0, u_prev=None):
        self.k = 0

    def step(self, x, ref):
        self.k += 1
        if self.k > 10:
            if self.mode == "raise":
                raise RuntimeError("solver exploded")
            return StepResult(np.array([np.nan, 0.0]), Diagnostics())
        return StepResult(np.zeros(2), Diagnostics())


@pytest.mark.parametrize(
    "mode,match", [("raise", "controller error.*solver exploded"), ("nan", "non-finite torque")]
)
def test_failures_end_the_run_with_a_reason(monkeypatch, mode, match):
    """A controller that raises or returns NaN ends the run as failed, with the reason and the data so far."""
    monkeypatch.setattr(runner, "make_controller", lambda *a, **k: _Broken(mode))
    res = run(RunSpec.make("ctc-pid", Scenario(**SHORT)))
    assert res.status == "failed"
    assert pytest.importorskip("re").search(match, res.reason)
    assert np.isnan(res.metrics["ise"]) and res.metrics["samples"] == 10


def test_run_id_depends_on_resolved_config_only():
    """Options equal to the defaults give the same run id; a real change gives another."""
    sc = Scenario()
    assert RunSpec.make("mpc-npln", sc, Nu=2).run_id() == RunSpec.make("mpc-npln", sc, Nu=2, N=18).run_id()
    assert RunSpec.make("mpc-npln", sc, Nu=2).run_id() != RunSpec.make("mpc-npln", sc, Nu=3).run_id()


def test_a_registered_controller_runs_like_the_papers(monkeypatch):
    """A user's controller registered by name runs through the same loop and metrics."""
    import dataclasses

    from controllers import registry

    @dataclasses.dataclass(frozen=True)
    class PdConfig:
        kp: float = 400.0
        """Proportional gain [N m/rad]."""

    class Pd:
        name = "my-pd"
        horizon = 0

        def __init__(self, config, Tc, params):
            self.kp = config.kp

        def reset(self, x0, u_prev=None):
            pass

        def step(self, x, ref):
            u = self.kp * (ref.q[0] - x[:2]) - 40.0 * x[2:] * np.array([1.0, 0.1])
            return StepResult(np.clip(u, -np.array([200.0, 15.0]), [200.0, 15.0]), Diagnostics())

    registry.register("my-pd", Pd, PdConfig, replace=True)
    monkeypatch.setattr(registry, "_ENTRIES", dict(registry._ENTRIES))
    assert "my-pd" in registry.algorithms()
    res = run(RunSpec.make("my-pd", Scenario(**SHORT), kp=300.0))
    assert res.status == "ok" and np.isfinite(res.metrics["ise"])
    assert res.spec.resolved()["controller"] == {"kp": 300.0}
    with pytest.raises(runner.ConfigError, match="paper's algorithms"):
        registry.register("ctc-pid", Pd, PdConfig)
    registry.unregister("my-pd")


def test_plant_hook_runs_the_given_plant():
    """run(spec, plant=...) simulates that plant: the robot's own plant gives the plain run bit for bit, a
    plant of another arm (a payload the scenario does not name) gives other states."""
    sc = Scenario(**SHORT, dist="Cf+Zu", zu_time=0.2)
    spec = RunSpec.make("mpc-npla", sc)
    plain = run(spec)
    same = run(spec, plant=sc.robot_obj.make_plant(sc.plant_spec()))
    for name in ("x", "u", "u_applied", "tau_ext"):
        np.testing.assert_array_equal(getattr(same, name), getattr(plain, name), err_msg=name)
    other = Scenario(**SHORT, dist="payload:2", zu_time=0.2)
    loaded = run(spec, plant=other.robot_obj.make_plant(other.plant_spec()))
    assert not np.array_equal(loaded.x, plain.x)
    assert loaded.spec == spec and loaded.metrics["ise"] != plain.metrics["ise"]


def test_measure_and_acted_hooks():
    """measure(x) is what the controller gets (the true x is recorded); acted() is what u_applied and
    tau_ext record, once per interval."""
    spec = RunSpec.make("ctc-pid", Scenario(**SHORT))
    plain = run(spec)
    bias = np.array([0.01, -0.02, 0.0, 0.0])
    seen, calls = [], []

    def measure(x):
        seen.append(x.copy())
        return x + bias

    def acted():
        calls.append(len(calls))
        return np.full(2, float(len(calls))), np.full(2, -1.0)

    res = run(spec, measure=measure, acted=acted)
    n = spec.scenario.n_samples
    assert len(seen) == len(calls) == n
    np.testing.assert_array_equal(np.array(seen), res.x[:n])  # measure saw the true states
    assert not np.array_equal(res.x, plain.x)  # the controller acted on the biased measurement
    np.testing.assert_array_equal(res.u_applied[:, 0], np.arange(1, n + 1))
    np.testing.assert_array_equal(res.tau_ext, -1.0)
