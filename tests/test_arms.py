"""Tests of loading MJCF arms as torque-driven plants: the seven shipped arms, a user's file, refusals."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

from models.arms import DEFAULT_ENTRIES, MENAGERIE_HINT, PAYLOAD_BODY, PAYLOAD_INERTIA, load_arm
from models.errors import ConfigError

MENAGERIE = Path(os.environ.get("MENAGERIE_ROOT") or Path(__file__).resolve().parents[2] / "shared/menagerie")
"""The seven mesh-free Menagerie arms: MENAGERIE_ROOT, else the shared folder beside the checkout."""

needs_menagerie = pytest.mark.skipif(
    importlib.util.find_spec("mujoco_menagerie") is None or not MENAGERIE.is_dir(),
    reason=f"needs the mujoco_menagerie package and a Menagerie copy at {MENAGERIE}: {MENAGERIE_HINT}",
)
needs_pinocchio = pytest.mark.skipif(
    importlib.util.find_spec("pinocchio") is None,
    reason='Pinocchio is not installed (pip install -e ".[arms]")',
)

TINY_ARM = """
<mujoco model="tiny">
  <compiler angle="radian"/>
  <worldbody>
    <body name="link1"{gravcomp}>
      <joint name="j1" axis="0 1 0" range="-2 1" damping="0.5" armature="0.01"/>
      <inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.02" mass="0"/>
      <body name="link2" pos="0.4 0 0">
        <joint name="j2" axis="0 1 0" range="-1 1" frictionloss="0.2"/>
        <inertial pos="0.15 0 0" mass="0.5" diaginertia="0.005 0.005 0.005"/>{extra_body}
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="a1" joint="j1" kp="100" forcerange="-20 20"/>
    <motor name="a2" joint="j2" gear="2" forcerange="-5 5"/>{extra_actuator}
  </actuator>{extra}
</mujoco>
"""
"""A user's two-joint arm: a position servo and a geared motor (joint torque limit 2 x 5 N m)."""


def _write(tmp_path: Path, **parts: str) -> Path:
    fields = {"gravcomp": "", "extra_body": "", "extra_actuator": "", "extra": ""} | parts
    path = tmp_path / "tiny.xml"
    path.write_text(TINY_ARM.format(**fields))
    return path


@pytest.fixture(autouse=True)
def _menagerie_root(monkeypatch):
    monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE))


def _fullM(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


# -- the shipped arms ----------------------------------------------------------------------------
@needs_menagerie
@pytest.mark.parametrize("robot", list(DEFAULT_ENTRIES))
def test_shipped_arm_loads(robot):
    """Each shipped arm loads by name and by name/entry, with joints in qpos order, ranges and home pose."""
    arm = load_arm(f"menagerie:{robot}")
    assert load_arm(f"menagerie:{robot}/{DEFAULT_ENTRIES[robot]}") is arm
    assert arm.key == f"menagerie:{robot}/{DEFAULT_ENTRIES[robot]}" and arm.name == f"menagerie:{robot}"
    original = mujoco.MjModel.from_xml_path(str(MENAGERIE / robot / f"{DEFAULT_ENTRIES[robot]}.xml"))
    assert arm.n == original.njnt == original.nu in (6, 7)
    assert arm.joint_names == tuple(original.joint(j).name for j in range(original.njnt))
    assert len(arm.actuator_names) == arm.n and all(arm.actuator_names)
    assert np.all(arm.u_max > 0.0) and np.all(arm.q_min <= arm.home) and np.all(arm.home <= arm.q_max)
    np.testing.assert_array_equal(arm.home, original.key_qpos[original.key("home").id])
    np.testing.assert_array_equal(arm.fv, original.dof_damping)
    np.testing.assert_array_equal(arm.fc, original.dof_frictionloss)
    assert arm.payload_body == original.body(int(original.jnt_bodyid[-1])).name
    with pytest.raises(ValueError):
        arm.u_max[0] = 1.0


@needs_menagerie
def test_torque_limits_from_forcerange_or_datasheet():
    """Limits come from the servos' forcerange (Panda: 87/12 N m) or the datasheet table (iiwa 14)."""
    panda = load_arm("menagerie:franka_emika_panda")
    np.testing.assert_array_equal(panda.u_max, [87, 87, 87, 87, 12, 12, 12])
    assert set(panda.u_max_source) == {"forcerange"}
    iiwa = load_arm("menagerie:kuka_iiwa_14")
    np.testing.assert_array_equal(iiwa.u_max, [320, 320, 176, 176, 110, 40, 40])
    assert set(iiwa.u_max_source) == {"datasheet"}


@needs_menagerie
@pytest.mark.parametrize("robot", list(DEFAULT_ENTRIES))
def test_every_actuator_is_a_torque_motor(robot):
    """ctrl[i] is the torque on joint i, clamped at +-u_max_i; no servo gain, bias, activation or contacts."""
    arm = load_arm(f"menagerie:{robot}")
    m = arm.plant_model()
    assert m.nu == arm.n and m.na == 0
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for i, name in enumerate(arm.actuator_names):
        assert m.actuator(i).name == name
        np.testing.assert_array_equal(m.actuator_ctrlrange[i], [-arm.u_max[i], arm.u_max[i]])
        np.testing.assert_array_equal(m.actuator_forcerange[i], [-arm.u_max[i], arm.u_max[i]])
        assert m.actuator_ctrllimited[i] and m.actuator_forcelimited[i]
        assert int(m.actuator_biastype[i]) == int(mujoco.mjtBias.mjBIAS_NONE)
    d = mujoco.MjData(m)
    d.qpos[:] = arm.home
    d.qvel[:] = 0.3
    rng = np.random.default_rng(5)
    u = rng.uniform(-1.0, 1.0, arm.n) * arm.u_max
    d.ctrl[:] = u
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, u, rtol=1e-15)
    d.ctrl[:] = 3.0 * arm.u_max * np.sign(u)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, arm.u_max * np.sign(u), rtol=1e-15)
    np.testing.assert_array_equal(m.key_ctrl, 0.0)


@needs_menagerie
@pytest.mark.parametrize("robot", list(DEFAULT_ENTRIES))
def test_payload_changes_mass_matrix_consistently(robot):
    """A 1 kg point mass adds m Jp^T Jp (+ its tiny inertia's Jr^T I Jr) to M and 1 kg to the arm."""
    arm = load_arm(f"menagerie:{robot}")
    mass, pos = 1.0, np.array([0.02, -0.03, 0.05])
    bare, loaded = arm.plant_model(), arm.plant_model(payload=(mass, pos))
    assert loaded.body(PAYLOAD_BODY).parentid == loaded.body(arm.payload_body).id
    np.testing.assert_allclose(loaded.body_subtreemass[0], bare.body_subtreemass[0] + mass, rtol=1e-14)
    d0, d1 = mujoco.MjData(bare), mujoco.MjData(loaded)
    rng = np.random.default_rng(6)
    for _ in range(5):
        q = arm.home + rng.uniform(-0.3, 0.3, arm.n)
        for m, d in ((bare, d0), (loaded, d1)):
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
        b = loaded.body(PAYLOAD_BODY).id
        jacp, jacr = np.zeros((3, arm.n)), np.zeros((3, arm.n))
        mujoco.mj_jacBody(loaded, d1, jacp, jacr, b)
        carrier = d1.body(arm.payload_body)
        np.testing.assert_allclose(d1.xpos[b], carrier.xpos + carrier.xmat.reshape(3, 3) @ pos, atol=1e-15)
        expected = _fullM(bare, d0) + mass * jacp.T @ jacp + PAYLOAD_INERTIA * jacr.T @ jacr
        np.testing.assert_allclose(_fullM(loaded, d1), expected, rtol=0, atol=1e-12)


@needs_menagerie
@needs_pinocchio
@pytest.mark.parametrize("robot", list(DEFAULT_ENTRIES))
def test_controller_model_matches_plant(robot):
    """The controller model has the plant's limits and friction, and with the payload the loaded plant's M."""
    arm = load_arm(f"menagerie:{robot}")
    model = arm.controller_model()
    assert model.name == arm.name and model.joint_names == arm.joint_names
    for field in ("u_max", "q_min", "q_max", "fv"):
        np.testing.assert_array_equal(getattr(model, field), getattr(arm, field))
    np.testing.assert_array_equal(model.fc_pos, arm.fc)
    payload = (1.0, (0.02, -0.03, 0.05))
    known, plant = arm.controller_model(payload=payload), arm.plant_model(payload=payload)
    d = mujoco.MjData(plant)
    d.qpos[:] = arm.home
    d.qvel[:] = 0.5
    mujoco.mj_forward(plant, d)
    M = _fullM(plant, d)
    assert np.max(np.abs(known.mass_matrix(arm.home) - M)) <= 1e-10 * np.max(np.abs(M))
    assert np.max(np.abs(model.mass_matrix(arm.home) - M)) > 1e-4


@needs_menagerie
def test_extra_coulomb_adds_to_frictionloss():
    """extra_coulomb adds to each joint's frictionloss in the plant (xArm7 has 1 N m of its own)."""
    arm = load_arm("menagerie:ufactory_xarm7")
    extra = np.linspace(0.1, 0.7, arm.n)
    m = arm.plant_model(extra_coulomb=extra)
    np.testing.assert_allclose(m.dof_frictionloss, arm.fc + extra, rtol=1e-15)
    np.testing.assert_array_equal(arm.fc, 1.0)
    with pytest.raises(ConfigError, match=r"^extra_coulomb: must be 7 finite numbers >= 0"):
        arm.plant_model(extra_coulomb=-extra)


# -- a user's file -------------------------------------------------------------------------------
def test_user_mjcf_file(tmp_path):
    """mjcf:PATH loads a user's two-joint arm: limits (gear x forcerange), ranges, midpoint home, motors."""
    arm = load_arm(f"mjcf:{_write(tmp_path)}")
    assert arm.n == 2 and arm.joint_names == ("j1", "j2") and arm.actuator_names == ("a1", "a2")
    np.testing.assert_array_equal(arm.u_max, [20.0, 10.0])
    np.testing.assert_array_equal(arm.q_min, [-2.0, -1.0])
    np.testing.assert_array_equal(arm.home, [-0.5, 0.0])
    np.testing.assert_array_equal(arm.fv, [0.5, 0.0])
    np.testing.assert_array_equal(arm.fc, [0.0, 0.2])
    assert arm.payload_body == "link2"
    m = arm.plant_model()
    np.testing.assert_array_equal(m.actuator_gear[:, 0], [1.0, 1.0])
    d = mujoco.MjData(m)
    d.ctrl[:] = [3.0, -4.0]
    mujoco.mj_forward(m, d)
    np.testing.assert_array_equal(d.qfrc_actuator, [3.0, -4.0])


@needs_pinocchio
def test_user_mjcf_controller_model(tmp_path):
    """The controller model of a user's file equals its plant in M and C qd + g (checked on build too)."""
    arm = load_arm(f"mjcf:{_write(tmp_path)}")
    model = arm.controller_model()
    m = arm.plant_model()
    d = mujoco.MjData(m)
    q, qd = np.array([0.3, -0.6]), np.array([1.0, -2.0])
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(model.mass_matrix(q), _fullM(m, d), rtol=1e-12)
    np.testing.assert_allclose(model.bias(q, qd), d.qfrc_bias, rtol=1e-12)
    np.testing.assert_array_equal(model.armature, [0.01, 0.0])


# -- refusals ------------------------------------------------------------------------------------
REFUSALS = {
    "gravcomp": ({"gravcomp": ' gravcomp="1"'}, r"body 'link1' has gravcomp=1"),
    "equality": ({"extra": '<equality><joint joint1="j1" joint2="j2"/></equality>'}, r"equality constraints"),
    "unactuated joint": (
        {
            "extra_body": '<body name="link3" pos="0.3 0 0"><joint name="j3" axis="0 1 0"/>'
            '<inertial pos="0.1 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/></body>'
        },
        r"joint 'j3' has no actuator; every joint needs exactly one actuator",
    ),
    "two actuators": (
        {"extra_actuator": '<motor name="a3" joint="j2" forcerange="-1 1"/>'},
        r"joint 'j2' has 2 actuators",
    ),
    "ball joint": (
        {
            "extra_body": '<body name="link3" pos="0.3 0 0"><joint name="j3" type="ball"/>'
            '<inertial pos="0.1 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/></body>'
        },
        r"joint 'j3' is a ball joint",
    ),
    "no torque limit": ({"extra_actuator": ""}, None),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_unsupported_files_are_refused(tmp_path, case):
    """Gravcomp, equalities, unactuated, doubly actuated or ball joints, no limit: a one-line ConfigError."""
    parts, pattern = REFUSALS[case]
    if case == "no torque limit":
        path = _write(tmp_path)
        path.write_text(path.read_text().replace(' forcerange="-5 5"', ""))
        pattern = r"no torque limit known for joint 'j2'; give the actuator a forcerange"
    else:
        path = _write(tmp_path, **parts)
    with pytest.raises(ConfigError, match=r"^robot: tiny\.xml: .*" + pattern) as err:
        load_arm(f"mjcf:{path}")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("key", "pattern"),
    [
        ("mjcf:/no/such/arm.xml", r"^robot: MJCF file '/no/such/arm\.xml' does not exist"),
        ("panda", r"^robot: must be 'menagerie:NAME\[/ENTRY\]' or 'mjcf:PATH', got 'panda'$"),
        ("urdf:arm.urdf", r"^robot: must be 'menagerie:NAME\[/ENTRY\]' or 'mjcf:PATH'"),
    ],
)
def test_bad_keys_are_refused(key, pattern):
    """A missing file or an unknown key kind is a one-line ConfigError naming robot and the valid forms."""
    with pytest.raises(ConfigError, match=pattern) as err:
        load_arm(key)
    assert "\n" not in str(err.value)


@needs_menagerie
@pytest.mark.parametrize(
    ("key", "pattern"),
    [
        (
            "menagerie:franka_panda",
            r"^robot: unknown menagerie robot 'franka_panda' .*checked arms: franka_emika_panda",
        ),
        (
            "menagerie:franka_emika_panda/nope",
            r"^robot: menagerie robot 'franka_emika_panda' has no entry 'nope'; valid: ",
        ),
        ("menagerie:franka_emika_panda/panda", r"^robot: menagerie:franka_emika_panda/panda has no file"),
    ],
)
def test_bad_menagerie_names_are_refused(key, pattern):
    """An unknown robot or entry, or an entry missing from MENAGERIE_ROOT, is a one-line ConfigError."""
    with pytest.raises(ConfigError, match=pattern) as err:
        load_arm(key)
    assert "\n" not in str(err.value)


def test_bad_payload_is_refused(tmp_path):
    """A payload that is not (mass > 0, 3 finite numbers) is a ConfigError naming payload."""
    arm = load_arm(f"mjcf:{_write(tmp_path)}")
    for bad in ((0.0, (0, 0, 0)), (1.0, (0, 0)), (1.0, (0, 0, np.nan)), "heavy"):
        with pytest.raises(ConfigError, match=r"^payload: "):
            arm.plant_model(payload=bad)


@pytest.mark.skipif(importlib.util.find_spec("mujoco_menagerie") is None, reason="needs mujoco_menagerie")
def test_an_arm_that_cannot_be_fetched_says_how_to_work_offline(tmp_path, monkeypatch):
    """A Menagerie arm missing from MENAGERIE_ROOT is a one-line ConfigError saying how to set it."""
    from models.arms import clear_cache

    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    clear_cache()
    with pytest.raises(ConfigError, match="export MENAGERIE_ROOT=") as err:
        load_arm("menagerie:franka_emika_panda")
    assert "\n" not in str(err.value)
    assert MENAGERIE_HINT in str(err.value)


# -- the README's arm examples and the shipped arm grids ----------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def _readme_arm_runs() -> list[str]:
    """The `python -m bench run` lines of the README's "Any rigid arm" command block."""
    section = (ROOT / "README.md").read_text().split("## Any rigid arm", 1)[1].split("\n## ", 1)[0]
    block = section.split("```bash", 1)[1].split("```", 1)[0]
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.startswith("python -m bench run ")]


@needs_menagerie
@needs_pinocchio
@pytest.mark.parametrize("command", _readme_arm_runs())
def test_readme_arm_examples_are_ok(command, capsys, monkeypatch):
    """Every `bench run` example of the README's "Any rigid arm" section exits 0 with status ok (as the README says)."""
    import json
    import shlex

    from bench.cli import main

    monkeypatch.chdir(ROOT)  # the examples' relative paths (mjcf:models/...)
    argv = shlex.split(command)[3:]
    assert main([*argv, "--json"] if "--json" not in argv else argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "ok", doc["reason"]


GRID_CUTS = {
    "arms.toml": ("ctc-pid", "ctc-pid2dof"),
    "arms_1ms.toml": ("mpc-npln", "mpc-npla", "ctc-pid2dof"),
}
"""The cut of each shipped arm grid that the test suite runs: at 5 ms the CTC rows of all seven arms (42 of 105 runs,
the controllers whose defaults were not ok before, about 10 s), at 1 ms the Gen3's MPC-NPLn, MPC-NPLa and
CTC-PID2dof rows (9 of 105, the rows that failed or were unstable before). The full grids: README, "Any rigid arm"."""


@needs_menagerie
@needs_pinocchio
@pytest.mark.parametrize("grid", list(GRID_CUTS))
def test_shipped_arm_grids_are_ok_with_margin(grid):
    """Each run of the cut of a shipped arm grid is ok, and no unstable criterion is within a factor 2 of its bound, so
    that a change of rounding (another CPU, BLAS kernel or numba target) cannot flip it."""
    from bench.grid import load_grid
    from bench.margins import CRITERIA, status_margins
    from bench.runner import run

    _, specs = load_grid(ROOT / "grids" / grid)
    algos = GRID_CUTS[grid]
    cut = [s for s in specs if s.algo in algos and (grid == "arms.toml" or "kinova_gen3" in s.scenario.robot)]
    assert len(cut) == (42 if grid == "arms.toml" else 9)
    for spec in cut:
        result = run(spec)
        assert result.status == "ok", (spec.label(), result.reason)
        margins = status_margins(result)
        assert all(margins[c] <= 0.5 for c in CRITERIA), (spec.label(), margins)
