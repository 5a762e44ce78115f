"""Tests of the MJCF arm and the lumped <-> physical mapping against the analytic model (33)-(36)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from models.eddm import analytic as dynamics
from models.eddm.mjcf import (
    DEFAULT_PAYLOAD_DISTANCE,
    MODEL_PATH,
    PhysicalParams,
    build_model,
    fit_payload_distance,
    lumped_from_model,
    physical_from_lumped,
)
from models.eddm.params import GRAVITY, NOMINAL, P1, LumpedParams, with_payload
from models.errors import ConfigError, EddmError

_D = mujoco.mjtDisableBit
_LUMPED = ("p1", "p2", "p3", "p4", "p5")
_ALL = (*_LUMPED, "fv1", "fv2", "fc1_pos", "fc1_neg", "fc2")
_PAYLOAD = (1.0, DEFAULT_PAYLOAD_DISTANCE)

CASES = {
    "nominal": (NOMINAL, None, NOMINAL),
    "P1": (P1, None, P1),
    "payload": (NOMINAL, _PAYLOAD, with_payload(NOMINAL, *_PAYLOAD)),
}


def _random_states(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-math.pi, math.pi, (n, 2)), rng.uniform(-6.0, 6.0, (n, 2))


@pytest.mark.parametrize("case", sorted(CASES))
def test_mass_matrix_and_bias_equal_analytic(case: str) -> None:
    """At 1000 seeded random states MuJoCo's M(q) and C(q, qd) qd + g(q) equal (33)-(36) to 1e-9."""
    params, payload, truth = CASES[case]
    model = build_model(params, payload)
    model.opt.disableflags |= _D.mjDSBL_DAMPER | _D.mjDSBL_FRICTIONLOSS | _D.mjDSBL_ACTUATION
    data = mujoco.MjData(model)
    M = np.zeros((2, 2))
    qs, qds = _random_states(seed=1234, n=1000)
    err_M = err_bias = 0.0
    for q, qd in zip(qs, qds, strict=True):
        data.qpos[:] = q
        data.qvel[:] = qd
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, M)
        err_M = max(err_M, np.abs(M - dynamics.mass_matrix(truth, q)).max())
        err_bias = max(err_bias, np.abs(data.qfrc_bias - dynamics.bias(truth, q, qd)).max())
        assert not data.qfrc_passive.any() and not data.qfrc_constraint.any()
    assert err_M < 1e-9
    assert err_bias < 1e-9


def test_passive_force_is_viscous_friction() -> None:
    """MuJoCo's passive force is the viscous part of (35), -Fv qd."""
    model = build_model(P1)
    data = mujoco.MjData(model)
    qs, qds = _random_states(seed=7, n=50)
    for q, qd in zip(qs, qds, strict=True):
        data.qpos[:] = q
        data.qvel[:] = qd
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qfrc_passive, -np.array(P1.fv) * qd, rtol=0, atol=1e-12)


@pytest.mark.parametrize("params", [NOMINAL, P1], ids=["nominal", "P1"])
def test_analytic_mdot_minus_2c_is_skew(params: LumpedParams) -> None:
    """dM/dt - 2C of (33)-(34) is skew-symmetric, with dM/dt by central differences along qd."""
    h = 1e-6
    qs, qds = _random_states(seed=5, n=200)
    for q, qd in zip(qs, qds, strict=True):
        M_dot = (dynamics.mass_matrix(params, q + h * qd) - dynamics.mass_matrix(params, q - h * qd)) / (
            2 * h
        )
        N = M_dot - 2.0 * dynamics.coriolis_matrix(params, q, qd)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7)


def test_power_identity_on_mujoco_bias() -> None:
    """qd^T (dM/dt - 2C) qd = 0 holds for MuJoCo's C qd (from qfrc_bias minus gravity)."""
    model = build_model(NOMINAL)
    model.opt.disableflags |= _D.mjDSBL_DAMPER | _D.mjDSBL_FRICTIONLOSS
    data = mujoco.MjData(model)
    M_plus, M_minus = np.zeros((2, 2)), np.zeros((2, 2))
    h = 1e-6
    qs, qds = _random_states(seed=11, n=100)
    for q, qd in zip(qs, qds, strict=True):
        for qq, dst in ((q + h * qd, M_plus), (q - h * qd, M_minus)):
            data.qpos[:] = qq
            mujoco.mj_forward(model, data)
            mujoco.mj_fullM(model, data, dst)
        M_dot = (M_plus - M_minus) / (2 * h)
        data.qpos[:] = q
        data.qvel[:] = qd
        mujoco.mj_forward(model, data)
        c_qd = data.qfrc_bias - dynamics.gravity(NOMINAL, q)
        assert abs(qd @ M_dot @ qd - 2.0 * qd @ c_qd) < 1e-6 * (1.0 + qd @ qd) ** 1.5


@pytest.mark.parametrize("case", sorted(CASES))
def test_lumped_from_model_round_trips(case: str) -> None:
    """lumped_from_model(build_model(p, payload)) returns p (or with_payload(p, ...)) to 1e-12."""
    params, payload, truth = CASES[case]
    back = lumped_from_model(build_model(params, payload))
    for field in _ALL:
        assert getattr(back, field) == pytest.approx(getattr(truth, field), rel=1e-12, abs=1e-14), field
    assert back.u_max == truth.u_max


def test_physical_round_trip() -> None:
    """physical_from_lumped followed by PhysicalParams.lumped recovers p1..p5 to 1e-14."""
    for params in (NOMINAL, P1, with_payload(NOMINAL, 2.0, 0.3)):
        back = physical_from_lumped(params).lumped(params)
        for field in _LUMPED:
            assert getattr(back, field) == pytest.approx(getattr(params, field), rel=1e-14)


def test_documented_physical_values() -> None:
    """Nominal uses m2 = 3.88 kg and P1 m2 = 4.88 kg, with the documented lengths and inertias."""
    nominal = physical_from_lumped(NOMINAL)
    assert (nominal.m1, nominal.m2) == (23.9, 3.88)
    assert nominal.l1 == pytest.approx(0.45153, abs=1e-5)
    assert nominal.lc1 == pytest.approx(0.090760, abs=1e-6)
    assert nominal.lc2 == pytest.approx(0.047947, abs=1e-6)
    assert nominal.I1 == pytest.approx(1.26208, abs=1e-5)
    assert nominal.I2 == pytest.approx(0.093080, abs=1e-6)
    p1 = physical_from_lumped(P1)
    assert p1.m2 == 4.88
    assert p1.l1 == pytest.approx(GRAVITY * P1.p3 / P1.p5)
    assert physical_from_lumped(P1, m2=3.88).m2 == 3.88


def test_xml_file_holds_the_nominal_values() -> None:
    """The shipped eddm.xml compiles to exactly the arrays that build_model(NOMINAL) writes."""
    from_file = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    built = build_model(NOMINAL)
    for name in ("body_mass", "body_inertia", "body_ipos", "body_pos", "dof_damping", "dof_frictionloss"):
        np.testing.assert_array_equal(getattr(from_file, name), getattr(built, name), err_msg=name)
    np.testing.assert_allclose(from_file.actuator_biasprm, built.actuator_biasprm, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(from_file.actuator_ctrlrange, built.actuator_ctrlrange)


def test_xml_is_tidy() -> None:
    """Every body, joint, geom, site and actuator is named; timestep 1e-4 s, Euler, contacts off, g = 9.81."""
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    for kind, count in (
        (mujoco.mjtObj.mjOBJ_BODY, model.nbody),
        (mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, model.ngeom),
        (mujoco.mjtObj.mjOBJ_SITE, model.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
    ):
        for i in range(1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0, count):
            assert mujoco.mj_id2name(model, kind, i), (kind, i)
    assert model.opt.timestep == 1e-4
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.disableflags & _D.mjDSBL_CONTACT
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -GRAVITY])
    assert (model.geom_contype == 0).all() and (model.geom_conaffinity == 0).all()
    np.testing.assert_array_equal(model.actuator("shoulder_motor").ctrlrange, [-200.0, 200.0])
    np.testing.assert_array_equal(model.actuator("elbow_motor").ctrlrange, [-15.0, 15.0])


def test_parameters_reach_the_model() -> None:
    """Friction, Coulomb asymmetry and torque limits of the lumped set are written to the model."""
    params = NOMINAL.replace(fv1=1.5, fv2=0.2, fc1_pos=9.0, fc1_neg=6.0, fc2=0.5, u_max=(100.0, 10.0))
    model = build_model(params)
    assert model.joint("shoulder").frictionloss[0] == 7.5
    assert model.actuator("shoulder_coulomb_offset").biasprm[0] == -1.5
    np.testing.assert_array_equal(model.actuator("elbow_motor").ctrlrange, [-10.0, 10.0])
    assert lumped_from_model(model).fc1_pos == pytest.approx(9.0)


def test_payload_is_a_point_mass_body() -> None:
    """A payload adds one body of the given mass at the given distance below joint 2."""
    model = build_model(NOMINAL, payload=(1.5, 0.2))
    body = model.body("payload")
    assert body.mass[0] == 1.5
    np.testing.assert_array_equal(body.pos, [0.0, 0.0, -0.2])
    assert model.body(body.parentid[0]).name == "link2"
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "payload") == model.nbody - 1


def test_default_payload_distance_is_the_fit() -> None:
    """DEFAULT_PAYLOAD_DISTANCE is the least-squares fit to P1, a minimum of the relative-error cost."""
    r, rms = fit_payload_distance()
    assert DEFAULT_PAYLOAD_DISTANCE == pytest.approx(r, abs=1e-12)
    assert 0.16 < r < 0.18
    assert rms == pytest.approx(0.0489, abs=1e-3)

    def cost(d: float) -> float:
        w = with_payload(NOMINAL, 1.0, d)
        return sum((getattr(w, k) / getattr(P1, k) - 1.0) ** 2 for k in _LUMPED)

    assert cost(r) < min(cost(r - 1e-4), cost(r + 1e-4))


def test_unrealisable_sets_raise() -> None:
    """Sets that need a negative inertia, or bad masses, raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=r"^p2: not realisable"):
        physical_from_lumped(NOMINAL.replace(p2=0.005))
    with pytest.raises(ConfigError, match=r"^p1: not realisable"):
        physical_from_lumped(NOMINAL.replace(p1=1.0))
    with pytest.raises(ConfigError, match=r"^m1:"):
        physical_from_lumped(NOMINAL, m1=0.0)
    with pytest.raises(ConfigError, match=r"^m2:"):
        physical_from_lumped(NOMINAL, m2=-1.0)
    with pytest.raises(ConfigError, match=r"^I1:"):
        PhysicalParams(m1=1.0, m2=1.0, l1=0.4, lc1=0.1, lc2=0.1, I1=-1.0, I2=0.1)
    with pytest.raises(ConfigError, match=r"^p1: not realisable"):
        build_model(NOMINAL.replace(p1=1.0))


def test_bad_payload_raises() -> None:
    """A payload with a non-positive distance or a wrong shape raises ConfigError naming it."""
    with pytest.raises(ConfigError, match=r"^payload distance:"):
        build_model(NOMINAL, payload=(1.0, -0.1))
    with pytest.raises(ConfigError, match=r"^payload mass:"):
        build_model(NOMINAL, payload=(-1.0, 0.1))
    with pytest.raises(ConfigError, match=r"^payload:"):
        build_model(NOMINAL, payload=(1.0,))  # type: ignore[arg-type]


def test_missing_model_file_raises(tmp_path) -> None:
    """A missing MJCF file raises EddmError naming model_path, not a MuJoCo error."""
    with pytest.raises(EddmError, match=r"^model_path: MJCF file not found"):
        build_model(NOMINAL, model_path=tmp_path / "missing.xml")


def test_lumped_params_type() -> None:
    """lumped_from_model returns plain floats in a valid LumpedParams."""
    back = lumped_from_model(build_model())
    assert isinstance(back, LumpedParams)
    assert all(type(getattr(back, k)) is float for k in _ALL)
