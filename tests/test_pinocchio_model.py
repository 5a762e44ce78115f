"""Tests of the Pinocchio model of an MJCF arm against the analytic EDDM model, MuJoCo and differences."""

from __future__ import annotations

import math
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

from models.arms import MENAGERIE_HINT
from models.eddm.analytic import EddmAnalytic
from models.eddm.params import NOMINAL
from models.errors import ConfigError

pytest.importorskip("pinocchio", reason='Pinocchio is not installed (pip install -e ".[arms]")')

from models.pinocchio_model import PinocchioModel  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EDDM_XML = REPO / "models" / "eddm.xml"
MENAGERIE = Path(os.environ.get("MENAGERIE_ROOT") or Path(__file__).resolve().parents[2] / "shared/menagerie")
"""The seven mesh-free Menagerie arms: MENAGERIE_ROOT, else the shared folder beside the checkout."""
ARMS = {
    "franka_emika_panda": "panda_nohand",
    "kuka_iiwa_14": "iiwa14",
    "kinova_gen3": "gen3",
    "ufactory_xarm7": "xarm7_nohand",
    "universal_robots_ur5e": "ur5e",
    "universal_robots_ur10e": "ur10e",
    "ufactory_lite6": "lite6",
}
TC = 0.01  # [s]


def _rel(actual: np.ndarray, expected: np.ndarray) -> float:
    """Largest deviation relative to the largest entry of ``expected``."""
    return float(np.max(np.abs(np.asarray(actual) - expected)) / max(np.max(np.abs(expected)), 1e-300))


def _eddm() -> PinocchioModel:
    return PinocchioModel(EDDM_XML, ("shoulder", "elbow"), (200.0, 15.0), name="eddm")


def _arm_file(robot: str) -> Path:
    path = MENAGERIE / robot / f"{ARMS[robot]}.xml"
    if not path.is_file():
        pytest.skip(f"no Menagerie copy at {MENAGERIE}: {MENAGERIE_HINT}")
    return path


def _arm(robot: str) -> tuple[PinocchioModel, mujoco.MjModel]:
    """Pinocchio and MuJoCo models of one shipped arm, joints in MuJoCo's qpos order."""
    path = _arm_file(robot)
    m = mujoco.MjModel.from_xml_path(str(path))
    names = [m.joint(j).name for j in sorted(range(m.njnt), key=lambda j: m.jnt_qposadr[j])]
    return PinocchioModel(path, names, np.full(m.nu, 100.0), name=robot, gravity=m.opt.gravity), m


def _states(model: PinocchioModel, seed: int, count: int):
    """Random ``(q, qd, u)``: q within the joint ranges (+-pi where unlimited), |qd| <= 2 rad/s, and u
    the torque of a random acceleration |qdd| <= 5 rad/s^2 (so that no wrist sees 1e5 rad/s^2)."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.q_min), model.q_min, -math.pi)
    hi = np.where(np.isfinite(model.q_max), model.q_max, math.pi)
    for _ in range(count):
        q, qd, qdd = rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, model.n), rng.uniform(-5.0, 5.0, model.n)
        yield q, qd, model.mass_matrix(q) @ qdd + model.bias(q, qd) + model.fv * qd


# -- the EDDM arm: Pinocchio from eddm.xml equals the paper's analytic model ---------------------
def test_eddm_friction_and_limits_read_from_mjcf():
    """Viscous friction is the joints' damping (fv1, fv2) and Coulomb friction their frictionloss."""
    model = _eddm()
    assert model.n == 2 and model.joint_names == ("shoulder", "elbow")
    np.testing.assert_array_equal(model.fv, [NOMINAL.fv1, NOMINAL.fv2])
    # eddm.xml puts joint 1's Coulomb asymmetry in a constant bias actuator, which is not read.
    np.testing.assert_array_equal(model.fc_pos, [7.61, NOMINAL.fc2])
    np.testing.assert_array_equal(model.fc_neg, model.fc_pos)
    np.testing.assert_array_equal(model.u_max, [200.0, 15.0])
    assert np.all(np.isinf(model.q_min)) and np.all(np.isinf(model.q_max))


def test_eddm_equals_analytic_model():
    """M, C qd + g, the kernels' Euler step (3) and its Jacobians equal EddmAnalytic(NOMINAL)'s to 1e-12
    relative (Pinocchio's model of eddm.xml as a chain, against the EDDM's own kernels)."""
    model, analytic = _eddm(), EddmAnalytic(NOMINAL)
    ours, theirs = _kernel_euler(model), _kernel_euler(analytic)
    rng = np.random.default_rng(1)
    for _ in range(50):
        q, qd, u = rng.uniform(-math.pi, math.pi, 2), rng.uniform(-6.0, 6.0, 2), rng.uniform(-50.0, 50.0, 2)
        x = np.concatenate([q, qd])
        assert _rel(model.mass_matrix(q), analytic.mass_matrix(q)) < 1e-12
        assert _rel(model.bias(q, qd), analytic.bias(q, qd)) < 1e-12
        assert _rel(ours[0](x, u), theirs[0](x, u)) < 1e-12
        for mine, ref in zip(ours[1](x, u), theirs[1](x, u), strict=True):
            assert _rel(mine, ref) < 1e-12
        for mine, ref in zip(
            model.accel_derivatives(q, qd, u), analytic.accel_derivatives(q, qd, u), strict=True
        ):
            assert _rel(mine, ref) < 1e-12


def test_joint_order_follows_joint_names():
    """Naming the joints in another order permutes every output accordingly (joints mapped by name)."""
    model = _eddm()
    swapped = PinocchioModel(EDDM_XML, ("elbow", "shoulder"), (15.0, 200.0))
    np.testing.assert_array_equal(swapped.fv, model.fv[::-1])
    q, qd, u = np.array([0.4, -1.1]), np.array([0.7, 2.0]), np.array([30.0, -4.0])
    np.testing.assert_allclose(swapped.mass_matrix(q[::-1]), model.mass_matrix(q)[::-1, ::-1], rtol=1e-15)
    np.testing.assert_allclose(swapped.bias(q[::-1], qd[::-1]), model.bias(q, qd)[::-1], rtol=1e-15)
    for mine, ref in zip(
        swapped.accel_derivatives(q[::-1], qd[::-1], u[::-1]), model.accel_derivatives(q, qd, u), strict=True
    ):
        np.testing.assert_allclose(
            mine, ref[::-1] if ref.ndim == 1 else ref[::-1, ::-1], rtol=1e-14, atol=1e-14
        )


@pytest.mark.parametrize(
    "joint_names",
    [("shoulder",), ("shoulder", "wrist"), ("shoulder", "shoulder"), ("shoulder", "elbow", "elbow")],
)
def test_bad_joint_names_are_a_config_error(joint_names):
    """Joint names other than every joint of the file once: a one-line ConfigError listing the valid ones."""
    with pytest.raises(ConfigError, match=r"^robot: joint_names .*valid: \['shoulder', 'elbow'\]") as err:
        PinocchioModel(EDDM_XML, joint_names, 1.0)
    assert "\n" not in str(err.value)


def test_missing_file_is_a_config_error(tmp_path):
    """A missing MJCF file is a one-line ConfigError naming robot."""
    with pytest.raises(ConfigError, match=r"^robot: MJCF file .* does not exist$"):
        PinocchioModel(tmp_path / "nope.xml", ("a",), 1.0)


# -- every shipped arm: Pinocchio equals MuJoCo, derivatives equal finite differences ------------
@pytest.mark.parametrize("robot", list(ARMS))
def test_arm_equals_mujoco(robot):
    """M(q) (armature included) and C qd + g equal MuJoCo's mj_fullM and qfrc_bias to 1e-10 relative."""
    model, m = _arm(robot)
    data = mujoco.MjData(m)
    M = np.zeros((m.nv, m.nv))
    np.testing.assert_array_equal(model.fv, m.dof_damping)
    np.testing.assert_array_equal(model.fc_pos, m.dof_frictionloss)
    np.testing.assert_array_equal(model.armature, m.dof_armature)
    for q, qd, _ in _states(model, seed=2, count=20):
        data.qpos[:] = q
        data.qvel[:] = qd
        mujoco.mj_forward(m, data)
        mujoco.mj_fullM(m, data, M)
        mass = model.mass_matrix(q)
        assert _rel(mass, M) < 1e-10
        assert np.array_equal(mass, mass.T)
        assert _rel(model.bias(q, qd), data.qfrc_bias) < 1e-10


def _fd(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference Jacobian of ``fun`` at ``x``."""
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2.0 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("robot", [*ARMS, "eddm"])
def test_accel_derivatives_equal_finite_differences(robot):
    """da/dq, da/dqd and M^-1 = da/du of the viscous-only model equal central differences (1e-6 relative)."""
    model = _eddm() if robot == "eddm" else _arm(robot)[0]
    for q, qd, u in _states(model, seed=3, count=3):
        a, da_dq, da_dqd, Minv = model.accel_derivatives(q, qd, u)
        assert _rel(a, model.forward_dynamics(q, qd, u, coulomb=False)) < 1e-12
        assert _rel(a, np.linalg.solve(model.mass_matrix(q), u - model.bias(q, qd) - model.fv * qd)) < 1e-10
        assert np.array_equal(Minv, Minv.T)
        assert _rel(da_dq, _fd(lambda z, qd=qd, u=u: model.forward_dynamics(z, qd, u), q)) < 1e-6
        assert _rel(da_dqd, _fd(lambda z, q=q, u=u: model.forward_dynamics(q, z, u), qd)) < 1e-6
        assert _rel(Minv, _fd(lambda z, q=q, qd=qd: model.forward_dynamics(q, qd, z), u)) < 1e-6


def _kernel_euler(model):
    """The kernels' Euler model (3) of ``model`` at TC (models.fast.model): f(x, u) and (A, B)(x, u)."""
    from models.fast import model as km

    P, n = model.kernel_constants(), model.n

    def f(x, u):
        out = np.empty(2 * n)
        km.f_into(P, n, TC, np.asarray(x, dtype=float), np.asarray(u, dtype=float), out)
        return out

    def jac(x, u):
        A, B = np.empty((2 * n, 2 * n)), np.empty((2 * n, n))
        km.jacobians_into(P, n, TC, np.asarray(x, dtype=float), np.asarray(u, dtype=float), A, B)
        return A, B

    return f, jac


@pytest.mark.parametrize("robot", [*ARMS, "eddm"])
def test_discrete_jacobians_equal_finite_differences(robot):
    """A = df/dx and B = df/du of the kernels' Euler model (3) equal central differences of f (1e-6
    relative), on every arm and Pinocchio's EDDM."""
    model = _eddm() if robot == "eddm" else _arm(robot)[0]
    f, jac = _kernel_euler(model)
    for q, qd, u in _states(model, seed=4, count=3):
        x = np.concatenate([q, qd])
        A, B = jac(x, u)
        assert _rel(A, _fd(lambda z, u=u: f(z, u), x)) < 1e-6
        assert _rel(B, _fd(lambda z, x=x: f(x, z), u)) < 1e-6


def test_fast_path_equals_reference_path():
    """The one-copy fast path equals the symmetrising path (upper triangle mirrored) bit for bit."""
    model, _ = _arm("franka_emika_panda")
    assert model._fast
    q, qd, u = next(_states(model, seed=5, count=1))
    fast = (model.mass_matrix(q), *model.accel_derivatives(q, qd, u))
    model._fast = model._full_M = model._full_Minv = False
    slow = (model.mass_matrix(q), *model.accel_derivatives(q, qd, u))
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)
