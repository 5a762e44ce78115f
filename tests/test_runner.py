"""Tests of the closed-loop runner: conformance of every controller, timing, delay, failure."""

import numpy as np
import pytest

from bench import runner
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from controllers.base import Diagnostics, StepResult
from controllers.registry import ALGORITHMS

SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2, "t_end": 0.75}
"""A short run that is still checked: it lasts SETTLE_TIME = 0.5 s after its move ends (0.25 s)."""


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
    other = Scenario(**SHORT, dist="payload:2")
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


# -- ok means checked (issue 17) -------------------------------------------------------------------
HUGE_MOVES = {"levels": ((0.0, 0.0), (100.0, 100.0), (-100.0, -100.0)), "t_changes": (0.1, 0.4)}
"""The issue's run that does not track at all (ISE 7444, max |e| 118 rad): two moves of 100 rad."""


def test_a_run_too_short_to_check_is_unchecked_never_ok():
    """A run ending less than SETTLE_TIME after its last move is 'unchecked' (never ok), naming the
    shortest t_end that is checked; at that t_end the same loop is checked, and found unstable."""
    short = run(RunSpec.make("ctc-pid", Scenario(**HUGE_MOVES, t_end=1.0)))
    assert short.status == "unchecked" and short.metrics["ise"] > 1000
    assert "t_end >= 1.4 s is checked" in short.reason
    assert runner.checked_t_end(short.spec.scenario) == pytest.approx(1.4)
    checked = run(RunSpec.make("ctc-pid", Scenario(**HUGE_MOVES, t_end=1.4)))
    assert checked.status == "unstable" and "after settling" in checked.reason


@pytest.mark.parametrize(
    "algo,options",
    [
        ("ctc-pid", {"delay": 99}),
        ("ctc-pid", {"dist": "payload:1000"}),
        ("mpc-npln", {"du_max": (1e-6, 1e-6)}),
        ("mpc-npln", {"y_max": (0.1, 0.1)}),
        ("mpc-npln", {"lam": (1e308, 1e308)}),
    ],
    ids=["delay 99", "payload 1000 kg", "du_max 1e-6", "y_max 0.1", "lam 1e308"],
)
def test_the_issues_loops_that_do_not_track_are_never_ok(algo, options):
    """Issue 17's cases: unchecked on a 1 s run (changes at 0.1 and 0.4 s), unstable at the default t_end."""
    scen = {k: options.pop(k) for k in ("delay", "dist") if k in options}
    lv = ((0.0, 0.0), (1.0, 1.0), (0.5, 0.5))
    short = run(RunSpec.make(algo, Scenario(levels=lv, t_changes=(0.1, 0.4), t_end=1.0, **scen), **options))
    assert short.status in ("unchecked", "unstable"), short.reason
    full = run(RunSpec.make(algo, Scenario(**scen), **options))
    assert full.status == "unstable", full.reason


def test_a_heavy_mjcf_arm_is_never_ok(tmp_path):
    """Links of 1e9 kg barely move: unchecked on a short run, unstable at the default t_end."""
    pytest.importorskip("pinocchio", reason="an MJCF arm's controller model needs pin (Pinocchio)")
    path = tmp_path / "heavy.xml"
    path.write_text(
        '<mujoco model="heavy"><compiler angle="radian"/><worldbody>'
        '<body name="l1"><joint name="j1" axis="0 0 1" range="-2 1" damping="0.5"/>'
        '<inertial pos="0.2 0 0" mass="1e9" diaginertia="0.01 0.01 0.01"/>'
        '<body name="l2" pos="0.4 0 0"><joint name="j2" axis="0 0 1" range="-1 1"/>'
        '<inertial pos="0.15 0 0" mass="1e9" diaginertia="0.005 0.005 0.005"/></body></body></worldbody>'
        '<actuator><motor name="a1" joint="j1" forcerange="-20 20"/>'
        '<motor name="a2" joint="j2" forcerange="-10 10"/></actuator></mujoco>'
    )
    robot = f"mjcf:{path}"
    short_scenario = Scenario(robot=robot, dist="nominal", t_end=1.0, t_changes=(0.1, 0.4))
    short = run(RunSpec.make("ctc-pid", short_scenario))
    assert short.status == "unchecked", short.reason
    full = run(RunSpec.make("ctc-pid", Scenario(robot=robot, dist="nominal")))
    assert full.status == "unstable", full.reason


def test_a_degraded_short_run_is_unchecked_with_its_fallbacks(monkeypatch):
    """An unchecked run's reason also counts its fallbacks, as a degraded run's would."""
    spec = RunSpec.make("ctc-pid", Scenario(levels=((0.0, 0.0), (0.3, 0.4)), t_changes=(0.05,), t_end=0.3))
    result = run(spec)
    result.diagnostics[3] = Diagnostics(status="hold", fallback="hold u(k-1)", degraded=True)
    status, reason = runner.classify(result)
    assert status == "unchecked" and "1 of 60 torques from a fallback" in reason


# -- the memory estimate (issue 17) ----------------------------------------------------------------
def test_memory_estimate_grows_with_the_horizons_and_refuses_above_the_cap(monkeypatch):
    """The estimate grows with N, Nu and the samples; above the cap validate() refuses in well under a
    second, and EDDM_MAX_MEMORY_GB raises the cap."""
    import time

    sc = Scenario()
    small = runner.estimate_memory(RunSpec.make("mpc-npln", sc))
    assert runner.BASE_MEMORY < small < runner.BASE_MEMORY + 10e6
    assert runner.estimate_memory(RunSpec.make("mpc-npln", sc, N=400, Nu=400)) > small + 50e6
    assert runner.estimate_memory(RunSpec.make("ctc-pid", Scenario(Tc=1e-4, t_end=600.0))) > 3e9
    huge = RunSpec.make("mpc-no", sc, N=5000, Nu=5000)
    monkeypatch.delenv(runner.MEMORY_CAP_ENV, raising=False)
    t0 = time.perf_counter()
    with pytest.raises(
        runner.ConfigError, match=r"memory: the run would need about 3\d\.\d GB .* cap of 4 GB"
    ):
        runner.validate(huge)
    assert time.perf_counter() - t0 < 1.0
    monkeypatch.setenv(runner.MEMORY_CAP_ENV, "100")
    runner.validate(huge)
    monkeypatch.setenv(runner.MEMORY_CAP_ENV, "lots")
    with pytest.raises(runner.ConfigError, match="EDDM_MAX_MEMORY_GB: must be a number"):
        runner.validate(RunSpec.make("ctc-pid", sc))


@pytest.mark.parametrize("algo,N,Nu", [("mpc-npln", 300, 300), ("mpc-no", 400, 50), ("mpc-npla", 600, 20)])
def test_memory_estimate_is_an_upper_bound_of_the_measured_growth(algo, N, Nu):
    """The controller's part of the estimate is at least the growth of the peak resident memory
    (ru_maxrss) of a process that, after a small warm-up controller, builds this one and takes two steps."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import resource
        import numpy as np
        from bench.runner import RunSpec
        from bench.scenarios import Scenario
        from controllers.base import Reference
        from controllers.registry import make_controller
        import models.plants  # noqa: F401 - what a run imports

        def steps(N, Nu):
            sc = Scenario(t_end=0.01, t_changes=(0.001,), levels=((0, 0), (1, 1)))
            spec = RunSpec.make({algo!r}, sc, N=N, Nu=Nu)
            c = make_controller(spec.algo, 0.005, spec.controller_options(), spec.context().robot)
            q = np.zeros((N + 1, 2))
            c.reset(np.zeros(4), np.zeros(2))
            for _ in range(2):
                c.step(np.zeros(4), Reference(q + 0.1, q, q))

        steps(4, 2)
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        steps({N}, {Nu})
        print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) * 1024)
    """)
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=True
    )
    growth = float(out.stdout.split()[-1])
    spec = RunSpec.make(algo, Scenario(t_end=0.01, t_changes=(0.001,), levels=((0, 0), (1, 1))), N=N, Nu=Nu)
    cfg = runner.make_config(algo, spec.controller_options())
    assert cfg.memory_bytes(2) >= growth, (cfg.memory_bytes(2) / 1e6, growth / 1e6)
