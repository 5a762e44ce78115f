"""Tests of the perturbed loop: nominal equals the runner bit for bit; each plant-side effect does its job."""

import math

import mujoco
import numpy as np
import pytest

from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from bench.study.loop import PerturbedPlant, perturbed_run
from bench.study.perturbations import Sample, nominal_sample
from models.eddm.mjcf import build_model, lumped_from_model
from models.eddm.params import NOMINAL
from models.perturb import ArmPerturbation, arm_plant, eddm_plant, moving_bodies, realise

SHORT = {"levels": ((0.0, 0.0), (0.3, 0.4)), "t_changes": (0.05,), "t_move": 0.2, "t_end": 0.4}


def _sample(values: dict, cls: str = "test") -> Sample:
    arrays = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in values.items()}
    return Sample(cls, 0, 1, arrays, {}, 0.0)


def _same(a, b) -> None:
    for name in ("t", "x", "q_ref", "u", "u_applied", "tau_ext"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.status == b.status and a.reason == b.reason
    assert a.metrics["ise"] == b.metrics["ise"]


@pytest.mark.parametrize(
    "algo,scenario",
    [
        ("ctc-pid", Scenario(**SHORT, dist="Cf+Zu", zu_time=0.2)),
        ("mpc-npla", Scenario(**SHORT, delay=1)),
        ("ctc-pid2dof", Scenario(**SHORT, ref="step", plant="euler")),
    ],
)
def test_nominal_sample_equals_the_runner(algo, scenario):
    """With the nominal sample, perturbed_run gives bench.runner.run's result bit for bit."""
    spec = RunSpec.make(algo, scenario)
    _same(perturbed_run(spec, nominal_sample()), run(spec))


def test_unit_factors_rebuild_the_same_eddm_plant():
    """Model and friction factors of 1 give the nominal trajectory exactly (MjSpec path = build_model's)."""
    spec = RunSpec.make("ctc-pid", Scenario(**SHORT))
    ones = {f"model.p{i}": 1.0 for i in range(1, 6)}
    ones.update({"friction.viscous": [1.0, 1.0], "friction.coulomb": [1.0, 1.0]})
    _same(perturbed_run(spec, _sample(ones)), run(spec))


def test_one_sample_delay_equals_the_scenario_delay():
    """An extra input delay of exactly Tc acts as the scenario's one-sample delay (delay-blind controller)."""
    sc = Scenario(**SHORT)
    ours = perturbed_run(RunSpec.make("ctc-pid", sc), _sample({"delay.delay": sc.Tc}))
    theirs = run(RunSpec.make("ctc-pid", Scenario(**SHORT, delay=1)))
    np.testing.assert_array_equal(ours.x, theirs.x)


class _Recorder:
    """A fake plant that records each step call."""

    def __init__(self, n=2, dt=1e-4):
        self.n, self.dt, self.u_max = n, dt, np.array([200.0, 15.0])
        self.calls = []

    def reset(self, q, qd, t=0.0):
        self.calls.clear()

    def step(self, u, n, tau_ext=None):
        self.calls.append((np.array(u, dtype=float), n, None if tau_ext is None else np.array(tau_ext)))

    @property
    def state(self):
        return np.zeros(2 * self.n)

    @property
    def time(self):
        return 0.0


def test_lag_applies_the_mean_of_the_exponential_response():
    """A first-order lag tau: over [0, T] the torque averages 1 - (tau/T)(1 - exp(-T/tau)) of a unit step."""
    tau, Tc = 0.004, 0.005
    rec = _Recorder()
    plant = PerturbedPlant(rec, _sample({"lag.tau": tau}), Tc, 1.0)
    plant.reset([0, 0], [0, 0])
    plant.step(np.array([1.0, 0.0]), 50)
    impulse = sum(u[0] * n for u, n, _ in rec.calls) * rec.dt
    exact = Tc - tau * (1.0 - math.exp(-Tc / tau))
    assert impulse == pytest.approx(exact, rel=1e-12)
    assert max(n for _, n, _ in rec.calls) <= tau / 4 / rec.dt + 1e-9
    assert plant.applied[0] == pytest.approx(exact / Tc, rel=1e-12)


def test_jittered_delay_applies_commands_in_order_and_late():
    """With delay and jitter a command starts delay to delay + jitter later, never before the previous one."""
    rec = _Recorder()
    Tc, d, j = 0.005, 0.002, 0.004
    plant = PerturbedPlant(
        rec,
        Sample("t", 3, 9, {"delay.delay": np.array([d]), "delay.jitter": np.array([j])}, {}, 0.0),
        Tc,
        1.0,
    )
    plant.reset([0, 0], [0, 0])
    for k in range(40):
        plant.step(np.array([float(k + 1), 0.0]), 50)
    t, starts = 0, {}
    for u, n, _ in rec.calls:
        starts.setdefault(int(u[0]), t)
        t += n
    assert list(starts) == sorted(starts)  # in order
    for k, s in starts.items():
        if k:
            lag = s - (k - 1) * 50
            assert 20 <= lag <= 20 + 40 + 50  # delay, plus jitter, plus waiting for an earlier command


def test_pulses_carry_their_impulse():
    """External pulses carry count x amplitude x u_max[joint] x duration of impulse, on random joints."""
    rec = _Recorder()
    values = {"pulses.count": 3.0, "pulses.amplitude": 0.1, "pulses.duration": 0.012}
    plant = PerturbedPlant(rec, _sample(values), 0.005, 0.5)
    plant.reset([0, 0], [0, 0])
    for _ in range(100):
        plant.step(np.zeros(2), 50, None)
    impulse = np.zeros(2)
    for _, n, ext in rec.calls:
        if ext is not None:
            impulse += np.abs(ext) * n * rec.dt
    expected = sum(0.1 * rec.u_max[j] * 0.012 for _, _, j, _ in plant.pulses)
    assert len(plant.pulses) == 3
    assert impulse.sum() == pytest.approx(expected, rel=1e-9)


def test_measurement_noise_is_seeded_and_filtered():
    """Noise is the same for the same sample; the velocity filter shrinks the velocity noise."""
    x = np.zeros(4)
    raw = PerturbedPlant(_Recorder(), _sample({"measurement.qd_sigma": 0.1}), 0.005, 1.0)
    again = PerturbedPlant(_Recorder(), _sample({"measurement.qd_sigma": 0.1}), 0.005, 1.0)
    filt = PerturbedPlant(
        _Recorder(), _sample({"measurement.qd_sigma": 0.1, "measurement.filter_tau": 0.02}), 0.005, 1.0
    )
    a = np.array([raw.measure(x) for _ in range(400)])
    b = np.array([again.measure(x) for _ in range(400)])
    c = np.array([filt.measure(x) for _ in range(400)])
    np.testing.assert_array_equal(a, b)
    assert np.all(a[:, :2] == 0.0)  # no position noise asked for
    assert c[50:, 2:].std() < 0.5 * a[:, 2:].std()


def test_realise_reproduces_sets_the_default_masses_cannot():
    """A scaled lumped set the default link masses cannot realise is realised exactly with other masses."""
    p = NOMINAL.replace(p1=NOMINAL.p1 * 0.7, p3=NOMINAL.p3 * 1.4, p5=NOMINAL.p5 * 0.7)
    phys = realise(p)
    assert phys.m2 != 3.88
    back = lumped_from_model(eddm_plant("mujoco", p).model)
    for k in ("p1", "p2", "p3", "p4", "p5", "fv1", "fv2", "fc1_pos", "fc1_neg", "fc2"):
        assert getattr(back, k) == pytest.approx(getattr(p, k), rel=1e-9), k
    nominal = eddm_plant("mujoco", NOMINAL, payload=(1.0, 0.2)).model
    np.testing.assert_array_equal(nominal.body_mass, build_model(NOMINAL, (1.0, 0.2)).body_mass)


def test_arm_inertials_scale_the_mass_matrix(menagerie):
    """Scaling every moving body's mass and inertia by f scales M(q) minus the rotor armature by f."""
    from models.robots import load_robot

    robot = load_robot("menagerie:universal_robots_ur5e")
    nominal = robot.arm.plant_model()
    nb = len(moving_bodies(nominal))
    same = arm_plant(robot.arm, ArmPerturbation(mass=[1.0] * nb, com=[1.0] * nb, inertia=[1.0] * nb)).model
    scaled = arm_plant(robot.arm, ArmPerturbation(mass=[1.3] * nb, inertia=[1.3] * nb)).model
    q = robot.home + 0.2
    Ms = []
    for m in (nominal, same, scaled):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        M = np.zeros((robot.n, robot.n))
        mujoco.mj_fullM(m, d, M)
        Ms.append(M)
    np.testing.assert_array_equal(Ms[0], Ms[1])
    arm = np.diag(robot.arm.armature)
    np.testing.assert_allclose(Ms[2] - arm, 1.3 * (Ms[0] - arm), rtol=1e-12, atol=1e-12)
