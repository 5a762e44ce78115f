"""Tests of the two plants: friction, energy, agreement with each other, determinism and errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from models.eddm import analytic as dynamics
from models.eddm.mjcf import DEFAULT_PAYLOAD_DISTANCE, build_model
from models.eddm.params import NOMINAL, P1, with_payload
from models.errors import ConfigError
from models.plants import EulerPlant, MujocoPlant, Plant, make_plant, substeps

_D = mujoco.mjtDisableBit
_KINDS = ("mujoco", "euler")
# (joint index, direction, breakaway torque [N m]) for the nominal arm.
_BREAKAWAY = [(0, +1.0, 7.17), (0, -1.0, 8.05), (1, +1.0, 1.734), (1, -1.0, 1.734)]
_BREAKAWAY_IDS = ["joint1+", "joint1-", "joint2+", "joint2-"]


def _weightless_mujoco() -> MujocoPlant:
    """The nominal MuJoCo plant with gravity switched off, so that only friction resists a torque."""
    plant = MujocoPlant.eddm(NOMINAL)
    plant.model.opt.gravity[:] = 0.0
    return plant


def _friction_torque(plant: MujocoPlant, joint: int) -> float:
    """Total Coulomb torque on a joint [N m]: frictionloss constraint plus joint 1's constant offset."""
    d, m = plant.data, plant.model
    torque = float(d.qfrc_constraint[joint])
    if joint == 0:
        torque += float(d.actuator_force[m.actuator("shoulder_coulomb_offset").id])
    return torque


# -- friction of the MuJoCo plant ------------------------------------------------------------
@pytest.mark.parametrize(("joint", "sign", "breakaway"), _BREAKAWAY, ids=_BREAKAWAY_IDS)
def test_mujoco_breakaway_torque(joint: int, sign: float, breakaway: float) -> None:
    """A torque ramped slowly (10% of breakaway per second) from rest starts motion within 2% of fc."""
    plant = _weightless_mujoco()
    plant.reset((0.0, 0.0), (0.0, 0.0))
    rate = 0.1 * breakaway  # [N m/s]
    for k in range(2000):
        magnitude = 0.9 * breakaway + rate * k * 1e-3
        u = [0.0, 0.0]
        u[joint] = sign * magnitude
        plant.step(u, 10)
        if abs(plant.state[2 + joint]) > 1e-3:  # [rad/s]
            break
    else:
        pytest.fail("the joint never broke away")
    assert sign * plant.state[2 + joint] > 0.0
    assert magnitude == pytest.approx(breakaway, rel=0.02)


@pytest.mark.parametrize(("joint", "sign", "breakaway"), _BREAKAWAY, ids=_BREAKAWAY_IDS)
def test_mujoco_sliding_friction_is_coulomb(joint: int, sign: float, breakaway: float) -> None:
    """While sliding the friction torque opposes the motion and equals the Coulomb value within 1%."""
    plant = _weightless_mujoco()
    plant.reset((0.0, 0.0), (0.0, 0.0))
    u = [0.0, 0.0]
    u[joint] = sign * 1.5 * breakaway
    for _ in range(20):
        plant.step(u, 10)
        assert sign * plant.state[2 + joint] > 0.0
        assert _friction_torque(plant, joint) == pytest.approx(-sign * breakaway, rel=0.01)


@pytest.mark.parametrize(("joint", "sign", "breakaway"), _BREAKAWAY, ids=_BREAKAWAY_IDS)
def test_mujoco_creep_below_breakaway(joint: int, sign: float, breakaway: float) -> None:
    """Held at rest under 90% of the breakaway torque, a joint creeps less than 1e-4 rad in 1 s."""
    plant = _weightless_mujoco()
    plant.reset((0.0, 0.0), (0.0, 0.0))
    u = [0.0, 0.0]
    u[joint] = sign * 0.9 * breakaway
    plant.step(u, 10_000)
    assert np.abs(plant.state[:2]).max() < 1e-4


# -- energy --------------------------------------------------------------------------------
def test_undamped_frictionless_mujoco_arm_conserves_energy() -> None:
    """Without damping, friction and actuators the MuJoCo arm keeps its energy to 1e-6 (relative) over 1 s.

    This test alone switches the integrator to RK4 (at Tp = 1e-4 s): MuJoCo's semi-implicit Euler
    oscillates by about 3e-4 in relative energy at this step, bounded but above the tolerance.
    """
    model = build_model(NOMINAL)
    model.opt.disableflags |= _D.mjDSBL_DAMPER | _D.mjDSBL_FRICTIONLOSS | _D.mjDSBL_ACTUATION
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rest = data.energy.sum()  # potential energy hanging at rest [J]
    data.qpos[:] = (1.0, 0.5)
    data.qvel[:] = (2.0, -3.0)
    mujoco.mj_forward(model, data)
    energy0 = data.energy.sum() - rest
    worst = 0.0
    for _ in range(20):
        mujoco.mj_step(model, data, nstep=500)
        mujoco.mj_forward(model, data)
        worst = max(worst, abs(data.energy.sum() - rest - energy0) / energy0)
    assert worst < 1e-6
    kinetic = 0.5 * data.qvel @ dynamics.mass_matrix(NOMINAL, data.qpos) @ data.qvel
    assert data.energy[1] == pytest.approx(kinetic, rel=1e-12)


# -- the Euler plant is the paper's (3) -----------------------------------------------------
def test_euler_plant_without_coulomb_equals_the_model_step() -> None:
    """With Coulomb friction zero, one EulerPlant substep is bit-identical to the kernels' Euler model (3) at
    Tp."""
    from models.fast import eddm as fe

    params = P1.replace(fc1_pos=0.0, fc1_neg=0.0, fc2=0.0)
    plant = EulerPlant.eddm(params)
    P = fe.params_array(params)
    rng = np.random.default_rng(3)
    for _ in range(100):
        x = rng.uniform(-2.0, 2.0, 4)
        u = rng.uniform(-10.0, 10.0, 2)
        plant.reset(x[:2], x[2:])
        plant.step(u, 1)
        assert tuple(plant.state) == fe.step(P, 1e-4, *x, *u)


def test_euler_plant_step_follows_full_friction() -> None:
    """One EulerPlant substep is x + Tp [qd; M^-1 (u - C qd - F(qd) - g)] with the asymmetric Coulomb term."""
    plant = EulerPlant.eddm(NOMINAL)
    rng = np.random.default_rng(4)
    for _ in range(100):
        q = rng.uniform(-2.0, 2.0, 2)
        qd = rng.uniform(-2.0, 2.0, 2)
        u = rng.uniform(-10.0, 10.0, 2)
        plant.reset(q, qd)
        plant.step(u, 1)
        qdd = dynamics.forward_dynamics(NOMINAL, q, qd, u, coulomb=True)
        expected = np.concatenate([q + 1e-4 * qd, qd + 1e-4 * qdd])
        np.testing.assert_allclose(plant.state, expected, rtol=0, atol=1e-13)


# -- the two plants agree --------------------------------------------------------------------
def _open_loop(kind: str) -> np.ndarray:
    plant = make_plant(kind, NOMINAL)
    plant.reset((0.3, -0.2), (0.0, 0.0))
    out = []
    for k in range(300):  # 0.3 s, torque refreshed every 1 ms
        t = k * 1e-3
        plant.step((40.0 + 30.0 * math.sin(6.0 * math.pi * t), 4.0 * math.cos(4.0 * math.pi * t)), 10)
        out.append(plant.state)
    return np.array(out)


def test_plants_agree_open_loop() -> None:
    """One open-loop torque profile over 0.3 s gives MuJoCo and Euler joint angles within 1e-3 rad."""
    a = _open_loop("mujoco")
    b = _open_loop("euler")
    assert np.ptp(a[:, :2], axis=0).min() > 0.1  # both joints really move
    assert np.abs(a[:, :2] - b[:, :2]).max() < 1e-3


def _pd_ise(kind: str) -> float:
    """ISE (37) of a PD + gravity loop at Tc = 5 ms tracking a step to (0.1, 0.1) rad over 1 s."""
    Tc = 0.005
    n = substeps(Tc)
    kp, kd = (1500.0, 60.0), (100.0, 4.0)  # [N m/rad], [N m s/rad]
    ref = (0.1, 0.1)
    plant = make_plant(kind, NOMINAL)
    plant.reset((0.0, 0.0), (0.0, 0.0))
    ise = 0.0
    for k in range(200):
        x = plant.state
        if k > 0:
            ise += ((ref[0] - x[0]) ** 2 + (ref[1] - x[1]) ** 2) * Tc
        g = dynamics.gravity(NOMINAL, x[:2])
        u = tuple(kp[i] * (ref[i] - x[i]) - kd[i] * x[2 + i] + g[i] for i in range(2))
        plant.step(u, n)
    return ise


def test_plants_agree_closed_loop() -> None:
    """A PD + gravity loop at Tc = 5 ms gives the same ISE on both plants within 5%."""
    assert _pd_ise("mujoco") == pytest.approx(_pd_ise("euler"), rel=0.05)


# -- payload ----------------------------------------------------------------------------------
def test_payload_plant_matches_with_payload() -> None:
    """The MuJoCo payload plant's M(q) and g(q) equal the analytic model of with_payload(...)."""
    payload = (1.0, DEFAULT_PAYLOAD_DISTANCE)
    plant = MujocoPlant.eddm(NOMINAL, payload=payload)
    truth = with_payload(NOMINAL, *payload)
    assert plant.params == truth
    m, d = plant.model, plant.data
    M = np.zeros((2, 2))
    rng = np.random.default_rng(9)
    for q in rng.uniform(-math.pi, math.pi, (100, 2)):
        plant.reset(q, (0.0, 0.0))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, dynamics.mass_matrix(truth, q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.qfrc_bias, dynamics.gravity(truth, q), rtol=0, atol=1e-12)


# -- interface, clipping, determinism ---------------------------------------------------------
@pytest.mark.parametrize("kind", _KINDS)
def test_plant_interface_and_time(kind: str) -> None:
    """Both plants satisfy the Plant protocol and count time as t0 + k Tp exactly."""
    plant = make_plant(kind, NOMINAL)
    assert isinstance(plant, Plant)
    assert plant.dt == 1e-4
    plant.reset((0.1, 0.2), (0.0, 0.0), t=0.5)
    assert plant.time == 0.5
    np.testing.assert_array_equal(plant.state, [0.1, 0.2, 0.0, 0.0])
    for _ in range(7):
        plant.step((0.0, 0.0), 50)
    assert plant.time == 0.5 + 350 * 1e-4
    assert plant.state.shape == (4,)


@pytest.mark.parametrize("kind", _KINDS)
def test_torque_is_clipped_and_tau_ext_is_not(kind: str) -> None:
    """A torque beyond the limits acts as the limit; tau_ext is added unclipped on top of it."""

    def final(u, tau_ext=None):
        plant = make_plant(kind, NOMINAL)
        plant.reset((0.2, -0.3), (0.0, 0.0))
        plant.step(u, 100, tau_ext)
        return plant.state

    np.testing.assert_array_equal(final((500.0, -40.0)), final((200.0, -15.0)))
    np.testing.assert_array_equal(final((0.0, 15.0), (0.0, 0.0)), final((0.0, 15.0)))
    assert not np.array_equal(final((0.0, 15.0), (0.0, 10.0)), final((0.0, 15.0)))
    if kind == "euler":  # explicit Euler: u + tau_ext enter as one sum
        np.testing.assert_array_equal(final((0.0, 15.0), (0.0, 10.0)), final((0.0, 10.0), (0.0, 15.0)))


@pytest.mark.parametrize("kind", _KINDS)
def test_plants_are_deterministic(kind: str) -> None:
    """Same inputs give bit-identical states: on two fresh plants, and on one plant after reset."""

    def run(plant):
        plant.reset((0.0, 0.0), (0.0, 0.0))
        out = []
        for k in range(100):
            plant.step((30.0 * math.sin(0.1 * k), 3.0 * math.cos(0.1 * k)), 50, (0.0, 4.0 if k > 50 else 0.0))
            out.append(plant.state)
        return np.array(out)

    first = make_plant(kind, P1)
    a = run(first)
    np.testing.assert_array_equal(a, run(make_plant(kind, P1)))
    np.testing.assert_array_equal(a, run(first))


# -- errors -----------------------------------------------------------------------------------
def test_substeps() -> None:
    """substeps returns Tc / Tp for integer multiples and rejects other periods, naming Tc."""
    assert substeps(0.005) == 50
    assert substeps(0.001, 1e-4) == 10
    assert substeps(0.0001) == 1
    assert substeps(0.003, 1e-3) == 3
    for Tc in (0.00015, 0.00005, 0.0):
        with pytest.raises(ConfigError, match=r"^Tc: must be"):
            substeps(Tc)
    with pytest.raises(ConfigError, match=r"^Tc: must be an integer multiple of Tp = 0.0001 s, got 0.00015"):
        substeps(0.00015)
    with pytest.raises(ConfigError, match=r"^Tp:"):
        substeps(0.005, -1e-4)


def test_bad_plant_arguments_raise() -> None:
    """Unknown kinds, bad Tp, bad substep counts and non-finite torques raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=r"^plant: unknown kind 'rk4'; valid: mujoco, euler"):
        make_plant("rk4", NOMINAL)
    for kind in _KINDS:
        with pytest.raises(ConfigError, match=r"^Tp:"):
            make_plant(kind, NOMINAL, Tp=0.0)
        plant = make_plant(kind, NOMINAL)
        with pytest.raises(ConfigError, match=r"^n_substeps:"):
            plant.step((0.0, 0.0), 0)
        with pytest.raises(ConfigError, match=r"^u:"):
            plant.step((math.nan, 0.0), 1)
        with pytest.raises(ConfigError, match=r"^tau_ext:"):
            plant.step((0.0, 0.0), 1, (0.0, math.inf))
    with pytest.raises(ConfigError, match=r"^p1: not realisable"):
        MujocoPlant.eddm(NOMINAL.replace(p1=1.0))


# -- speed paths: no island discovery, slices for consecutive addresses ---------------------------
def _stick_slip_states(plant, n: int) -> np.ndarray:
    """States after n intervals of a torque that sticks, breaks away, reverses and pulls through
    friction, with an external torque in the second half (exercises every friction constraint)."""
    plant.reset(np.full(plant.n, 0.1), np.zeros(plant.n))
    rng = np.random.default_rng(7)
    out = []
    for k in range(n):
        u = plant.u_max * rng.uniform(-0.6, 0.6, plant.n) * (0.05 if k % 40 < 10 else 1.0)
        tau = None if k < n // 2 else 0.02 * plant.u_max
        plant.step(u, 50, tau)
        out.append(plant.state)
    return np.array(out)


def _with_islands(plant: MujocoPlant) -> MujocoPlant:
    plant.model.opt.disableflags &= ~int(_D.mjDSBL_ISLAND)
    return plant


def test_one_tree_skips_island_discovery_bit_for_bit() -> None:
    """The EDDM (one kinematic tree) is simulated without island discovery, and gives exactly the states
    of the same plant with it."""
    plant = MujocoPlant.eddm(P1)
    assert plant.model.ntree == 1 and plant.model.opt.disableflags & int(_D.mjDSBL_ISLAND)
    np.testing.assert_array_equal(
        _stick_slip_states(plant, 300), _stick_slip_states(_with_islands(MujocoPlant.eddm(P1)), 300)
    )


def test_an_arm_skips_island_discovery_bit_for_bit(menagerie) -> None:
    """So does a seven-joint Menagerie arm with the Coulomb friction added to its plant."""
    from bench.scenarios import Scenario

    sc = Scenario(robot="menagerie:franka_emika_panda", dist="Cf")
    robot = sc.robot_obj
    plant = robot.make_plant(sc.plant_spec())
    assert plant.model.opt.disableflags & int(_D.mjDSBL_ISLAND)
    again = _with_islands(robot.make_plant(sc.plant_spec()))
    np.testing.assert_array_equal(_stick_slip_states(plant, 60), _stick_slip_states(again, 60))


def test_joints_in_any_order_are_reached_by_address() -> None:
    """Joints and motors given in reverse order (addresses not consecutive) read and drive the same arm."""
    model = build_model(NOMINAL)
    ahead = MujocoPlant.eddm(NOMINAL)
    behind = MujocoPlant(model, ("elbow", "shoulder"), ("elbow_motor", "shoulder_motor"), NOMINAL.u_max[::-1])
    ahead.reset((0.3, -0.2), (0.1, 0.0))
    behind.reset((-0.2, 0.3), (0.0, 0.1))
    for k in range(20):
        u = np.array([40.0 * math.sin(k), 5.0 * math.cos(k)])
        ahead.step(u, 50, (0.0, 1.0))
        behind.step(u[::-1], 50, (1.0, 0.0))
        np.testing.assert_array_equal(behind.state, ahead.state[[1, 0, 3, 2]])


def test_all_finite_is_numpys_answer() -> None:
    """all_finite agrees with np.isfinite(...).all() on finite, NaN, +-inf and empty arrays."""
    from models.plants import all_finite

    cases = ([1.0, -2.0], [1.0, math.nan], [math.inf, 0.0], [0.0, -math.inf], [], [[1.0], [-math.inf]])
    for a in cases:
        arr = np.array(a, dtype=float)
        assert all_finite(arr) == bool(np.isfinite(arr).all()), a


def test_an_external_torque_stops_acting_when_it_is_withdrawn() -> None:
    """After a step with tau_ext, a step without it (None) acts as one with zero external torque."""
    def states(off):  # noqa: ANN001, ANN202
        plant = MujocoPlant.eddm()
        plant.reset(np.zeros(2), np.zeros(2))
        out = []
        for k in range(40):
            tau = (3.0, -1.0) if 10 <= k < 20 else off
            plant.step((5.0, 1.0), 50, tau)
            out.append(plant.state)
        assert not plant.data.qfrc_applied.any() or off is not None
        return np.array(out)

    np.testing.assert_array_equal(states(None), states((0.0, 0.0)))


def test_mujocos_profiler_clock_reads_zero_and_changes_no_state() -> None:
    """A MujocoPlant installs the null profiler clock (once, process-wide) unless another clock is set;
    the states equal those simulated with a real clock, bit for bit."""
    pytest.importorskip("numba")
    from models.plants import quiet_profiler

    MujocoPlant.eddm()
    null = mujoco.get_mjcb_time()
    assert null is not None and quiet_profiler()
    fast = _stick_slip_states(MujocoPlant.eddm(P1), 200)
    timer = int(mujoco.mjtTimer.mjTIMER_STEP)
    plant = MujocoPlant.eddm(P1)
    assert plant.data.timer[timer].duration == 0.0
    import time

    mujoco.set_mjcb_time(time.perf_counter)  # a user's own clock: left alone
    try:
        assert not quiet_profiler()
        timed = MujocoPlant.eddm(P1)
        assert mujoco.get_mjcb_time() is time.perf_counter
        states = _stick_slip_states(timed, 200)
        assert timed.data.timer[timer].duration > 0.0
    finally:
        mujoco.set_mjcb_time(null)
    np.testing.assert_array_equal(fast, states)
