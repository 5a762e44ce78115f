"""Tests of models/geometry.py: the drawn chain is the planar EDDM's kinematics and MuJoCo's xpos."""

from __future__ import annotations

import mujoco
import numpy as np

from models.eddm.params import NOMINAL, P1
from models.geometry import geometry_of, robot_geometry
from models.robots import PlantSpec, load_robot

EDDM_TIP = 0.168  # [m] joint 2 to the MJCF's "tip" site of link 2 (models/eddm.xml)


def eddm_points(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Base, joint 2 and tip of the planar EDDM (q = 0 hangs down -z, positive towards +x), (n, 3, 3)."""
    a1, a12 = q[:, 0], q[:, 0] + q[:, 1]
    pts = np.zeros((len(q), 3, 3))
    pts[:, 1, 0], pts[:, 1, 2] = l1 * np.sin(a1), -l1 * np.cos(a1)
    pts[:, 2, 0] = pts[:, 1, 0] + l2 * np.sin(a12)
    pts[:, 2, 2] = pts[:, 1, 2] - l2 * np.cos(a12)
    return pts


def test_eddm_geometry_is_planar_and_follows_the_lumped_set():
    """The EDDM chain is link1 -> link2 -> tip site, planar about -y, with P1's own l1 under P1."""
    geom = robot_geometry("eddm")
    assert geom.names == ("world", "link1", "link2", "site:tip")
    np.testing.assert_array_equal(geom.segments, [[1, 2], [2, 3]])
    np.testing.assert_array_equal(geom.segment_joint, [0, 1])
    np.testing.assert_allclose(geom.normal, [0.0, -1.0, 0.0])
    np.testing.assert_allclose(geom.up, [0.0, 0.0, 1.0])
    q = np.array([[0.0, 0.0], [np.pi / 2, 0.0], [0.3, -1.2], [np.nan, 0.0]])
    for lumped, params in ((None, NOMINAL), (P1, P1)):
        pts, anchors = robot_geometry("eddm", lumped).points(q)
        want = eddm_points(q[:3], params.l1, EDDM_TIP)
        np.testing.assert_allclose(pts[:3, 1:], want, atol=1e-12)
        np.testing.assert_allclose(anchors[:3], pts[:3, 1:3], atol=1e-12)
        assert np.isnan(pts[3]).all()
        np.testing.assert_allclose(robot_geometry("eddm", lumped).tip_points(q)[:3], want[:, 2], atol=1e-12)
    assert P1.l1 != NOMINAL.l1


def test_panda_chain_is_mujocos_bodies(menagerie):
    """The Panda's chain ends at its joint-less flange, is not planar, and its points are MuJoCo's xpos."""
    robot = load_robot("menagerie:franka_emika_panda")
    plant = robot.make_plant(PlantSpec(kind="mujoco"))
    geom = geometry_of(plant.model, plant.joint_names)
    assert geom.normal is None and geom.tip_site is None
    assert geom.names[-1] == "attachment" and len(geom.shared_anchor) == 7
    model = plant.model
    data = mujoco.MjData(model)
    q = robot.home[None] + np.linspace(-0.3, 0.3, 7)[None]
    data.qpos[geom.qadr] = q[0]
    mujoco.mj_kinematics(model, data)
    pts, anchors = geom.points(q)
    np.testing.assert_allclose(pts[0], data.xpos[list(geom.bodies)], atol=1e-12)
    np.testing.assert_allclose(anchors[0], data.xanchor[geom.joint_ids], atol=1e-12)
