"""Tests of bench/rerun/recording.py: recordings read back with rr.chunk.RrdReader equal the run's arrays."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import rerun as rr

from bench.rerun import arm_geometry, log_run, predicted_outputs
from bench.rerun.timing import compute_scale
from bench.runner import RunResult
from models.eddm.params import NOMINAL
from models.robots import PlantSpec
from tests.rerun_read import ALGOS, PANDA_ALGOS, recording, scalars, static, temporal
from tests.test_geometry import EDDM_TIP, eddm_points

pytest_plugins = ("tests.rerun_runs",)  # the fixtures results, files and panda


def _properties(by_path: dict[str, list], name: str) -> dict:
    out = {}
    for chunk in by_path[f"/__properties/{name}"]:
        rb = chunk.to_record_batch()
        for col in rb.schema.names:
            if not col.startswith("rerun."):
                out[col] = rb.column(col).to_pylist()[0]
    return out


@pytest.mark.parametrize("algo", ALGOS)
def test_logged_series_equal_simulated_arrays(algo, results, files):
    """q, references, errors, torques and compute times read back from the file equal the run's arrays."""
    res = results[algo]
    reader = rr.chunk.RrdReader(files[algo])
    (store,) = reader.recordings()
    assert (store.application_id, store.recording_id) == ("eddm-bench", res.spec.run_id())
    by_path = recording(files[algo])
    assert static(by_path["/__properties"], "RecordingInfo:name")[0][0] == res.spec.label()
    n = len(res.u)
    expected = {
        "/position/q1": res.q[:, 0],
        "/position/q2": res.q[:, 1],
        "/position/q1_ref": res.q_ref[:, 0],
        "/position/q2_ref": res.q_ref[:, 1],
        "/error/e1": res.q_ref[:, 0] - res.q[:, 0],
        "/error/e2": res.q_ref[:, 1] - res.q[:, 1],
        "/torque/joint1/computed": res.u[:, 0],
        "/torque/joint2/computed": res.u[:, 1],
        "/torque/joint1/applied": res.u_applied[:, 0],
        "/torque/joint2/applied": res.u_applied[:, 1],
        "/torque/joint2/disturbance": res.tau_ext[:, 1],
        "/timing/compute_us": res.compute_s * 1e6,
    }
    for path, want in expected.items():
        steps, times, values = scalars(by_path[path])
        np.testing.assert_array_equal(steps, np.arange(len(want)), err_msg=path)
        np.testing.assert_array_equal(
            times, np.round(res.t[: len(want)] * 1e9).astype(np.int64), err_msg=path
        )
        np.testing.assert_array_equal(values, want, err_msg=path)
    assert res.tau_ext[:, 1].max() == 4.0  # the Zu step is inside the short run
    _, _, u_max = scalars(by_path["/torque/joint2/u_max"])
    np.testing.assert_array_equal(u_max, [15.0, 15.0])
    _, _, fallback = scalars(by_path["/solver/fallback"])
    assert fallback.shape == (n,) and set(fallback) <= {0.0, 1.0}
    assert static(by_path["/position/q1"], "SeriesLines:names") == [["q1 [rad]"]]


def test_eddm_links_are_the_planar_arm(results, files):
    """The EDDM's links, drawn from MuJoCo's body positions, are base -> joint 2 -> tip in the x-z plane."""
    res = results["ctc-pid"]
    by_path = recording(files["ctc-pid"])
    steps, _, links = temporal(by_path["/arm/links"], "LineStrips3D:strips")
    np.testing.assert_array_equal(steps, np.arange(len(res.t)))
    links = np.array(links)  # (samples, 2 links, 2 points, 3)
    pts = eddm_points(res.q, NOMINAL.l1, EDDM_TIP)
    np.testing.assert_allclose(links[:, 0], pts[:, 0:2], atol=1e-6)
    np.testing.assert_allclose(links[:, 1], pts[:, 1:3], atol=1e-6)
    assert np.all(links[..., 1] == 0.0)
    _, _, joints = temporal(by_path["/arm/joints"], "Points3D:positions")
    np.testing.assert_allclose(np.array(joints), pts, atol=1e-6)  # joint 1, joint 2, tip


def test_mpc_prediction_is_logged_with_joint_labels(results, files):
    """Each MPC sample carries its horizon y(k+p|k) as a (t, q) strip, joints labelled; CTC logs none."""
    res = results["mpc-npla"]
    by_path = recording(files["mpc-npla"])
    pred = predicted_outputs(res)
    assert pred is not None and pred.shape[1] == 18
    for j in range(res.n_joints):
        steps, _, strips = temporal(by_path[f"/prediction/q{j + 1}/horizon"], "LineStrips3D:strips")
        strips = np.array([s[0] for s in strips])  # (n, N+1, 3)
        assert strips.shape == (len(res.u), 19, 3)
        np.testing.assert_allclose(strips[:, 1:, 1], pred[:, :, j], atol=1e-6)
        np.testing.assert_allclose(strips[:, 0, 1], res.q[:-1, j], atol=1e-6)
        np.testing.assert_allclose(strips[:, :, 0], res.t[:-1, None] + np.arange(19) * 0.005, atol=1e-6)
    labels = static(by_path["/prediction/labels"], "Points3D:labels")
    names = sorted(q.strip() for text in labels[0] for q in text.split(","))
    assert names == ["q1", "q2"]
    assert static(by_path["/prediction/labels"], "Points3D:show_labels") == [[True]]
    ctc = recording(files["ctc-pid"])
    assert not any(p.startswith("/prediction/") for p in ctc)


@pytest.mark.parametrize("algo", ALGOS)
def test_properties_hold_config_and_ise(algo, results, files):
    """Recording properties carry the resolved configuration (as JSON and flattened) and the metrics."""
    res = results[algo]
    by_path = recording(files[algo])
    config = _properties(by_path, "config")
    assert json.loads(config["json"][0]) == json.loads(json.dumps(res.spec.resolved()))
    assert config["algo"] == [algo]
    assert config["scenario.Tc"] == [0.005]
    metrics = _properties(by_path, "metrics")
    assert metrics["ise"] == [res.metrics["ise"]]
    assert metrics["ise_per_joint"] == res.metrics["ise_per_joint"]
    assert json.loads(metrics["json"][0])["samples"] == res.metrics["samples"]
    assert _properties(by_path, "run")["run_id"] == [res.spec.run_id()]


def test_compute_plot_sets_the_warm_up_apart(results, tmp_path):
    """With an 8 ms first step against a 14-150 us signal, timing/plot holds the warm-up step alone as
    markers, the steady steps and the 5 ms budget in log10 us, and timing/compute_us all steps as measured."""
    res = results["ctc-pid"]
    rng = np.random.default_rng(0)
    compute_s = rng.uniform(14e-6, 150e-6, len(res.compute_s))
    compute_s[0] = 8e-3
    spiked = dataclasses.replace(res, compute_s=compute_s)
    path = tmp_path / "spike.rrd"
    log_run(spiked, rrd=path)
    by_path = recording(path)
    _, _, raw = scalars(by_path["/timing/compute_us"])
    np.testing.assert_array_equal(raw, compute_s * 1e6)
    w_steps, _, warm = scalars(by_path["/timing/plot/warmup"])
    np.testing.assert_array_equal(w_steps, [0])
    np.testing.assert_allclose(warm, [np.log10(8000.0)])
    c_steps, _, steady = scalars(by_path["/timing/plot/compute"])
    np.testing.assert_array_equal(c_steps, np.arange(1, len(compute_s)))
    np.testing.assert_allclose(steady, np.log10(compute_s[1:] * 1e6))
    _, _, budget = scalars(by_path["/timing/plot/budget"])
    np.testing.assert_allclose(budget, np.log10([5000.0, 5000.0]))
    assert static(by_path["/timing/plot/warmup"], "SeriesPoints:markers") == [[2]]  # Diamond
    assert compute_scale(compute_s * 1e6, 5000.0).warmup == 1


def test_failed_run_is_logged_up_to_its_last_finite_state(results, tmp_path):
    """A run cut short by divergence is written with the samples it has, not dropped."""
    res = results["ctc-pid"]
    k = 20  # diverged at sample k: x(k) absurd but finite, nothing after it
    x = res.x.copy()
    x[k + 1 :] = np.nan
    x[k, 2] = 1e9
    cut = RunResult(
        spec=res.spec,
        t=res.t,
        x=x,
        q_ref=res.q_ref,
        u=res.u,
        u_applied=res.u_applied,
        tau_ext=res.tau_ext,
        compute_s=res.compute_s,
        diagnostics=res.diagnostics[:k],
        status="failed",
        reason="diverged (test)",
        metrics={**res.metrics, "ise": float("nan")},
    )
    path = tmp_path / "failed.rrd"
    log_run(cut, rrd=path)
    by_path = recording(path)
    _, _, q1 = scalars(by_path["/position/q1"])
    np.testing.assert_array_equal(q1, res.q[: k + 1, 0])
    _, _, u1 = scalars(by_path["/torque/joint1/computed"])
    np.testing.assert_array_equal(u1, res.u[:k, 0])
    assert _properties(by_path, "run")["status"] == ["failed"]


def test_harness_imports_without_rerun_or_matplotlib():
    """Importing the logging package, the figures, runner and CLI loads neither rerun nor matplotlib."""
    code = (
        "import sys, bench.rerun, bench.figures, bench.runner, bench.cli, models.geometry; "
        "bad = [m for m in ('rerun', 'matplotlib') if m in sys.modules]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.parametrize("algo", PANDA_ALGOS)
def test_seven_joint_arm_logs_every_joint(algo, panda):
    """A 7-DOF Panda run logs q, q_ref, e, u, u_applied, tau_ext and its own u_max for all 7 joints."""
    res, path = panda[algo]
    assert res.n_joints == 7
    reader = rr.chunk.RrdReader(path)
    (store,) = reader.recordings()
    assert store.application_id == "eddm-bench-franka_emika_panda"
    by_path = recording(path)
    u_max = res.spec.scenario.robot_obj.u_max
    for i in range(7):
        j = i + 1
        for entity, want in (
            (f"/position/q{j}", res.q[:, i]),
            (f"/position/q{j}_ref", res.q_ref[:, i]),
            (f"/error/e{j}", res.q_ref[:, i] - res.q[:, i]),
            (f"/torque/joint{j}/computed", res.u[:, i]),
            (f"/torque/joint{j}/applied", res.u_applied[:, i]),
            (f"/torque/joint{j}/disturbance", res.tau_ext[:, i]),
        ):
            steps, _, values = scalars(by_path[entity])
            np.testing.assert_array_equal(steps, np.arange(len(want)), err_msg=entity)
            np.testing.assert_array_equal(values, want, err_msg=entity)
        _, _, limit = scalars(by_path[f"/torque/joint{j}/u_max"])
        np.testing.assert_array_equal(limit, [u_max[i], u_max[i]])
        assert static(by_path[f"/position/q{j}"], "SeriesLines:names") == [[f"q{j} [rad]"]]
    assert "/position/q8" not in by_path
    if algo.startswith("mpc"):
        N = predicted_outputs(res).shape[1]
        for j in range(1, 8):
            _, _, strips = temporal(by_path[f"/prediction/q{j}/horizon"], "LineStrips3D:strips")
            strips = np.array([s[0] for s in strips])
            assert strips.shape == (len(res.u), N + 1, 3)
            np.testing.assert_allclose(strips[:, 0, 1], res.q[:-1, j - 1], atol=1e-6)
        labels = static(by_path["/prediction/labels"], "Points3D:labels")[0]
        named = sorted(int(q.strip()[1:]) for text in labels for q in text.split(","))
        assert named == list(range(1, 8))  # every joint once, coinciding curves sharing one label


def test_seven_joint_arm_points_are_mujoco_body_positions(panda):
    """The Panda's links join MuJoCo's body positions (parent -> child) at the logged q; joints: xanchor."""
    res, path = panda["ctc-pid"]
    robot = res.spec.scenario.robot_obj
    plant = robot.make_plant(PlantSpec(kind="mujoco"))  # an MjModel of its own, not the logger's
    model = plant.model
    data = mujoco.MjData(model)
    jids = [model.joint(name).id for name in robot.joint_names]
    qadr = [int(model.jnt_qposadr[j]) for j in jids]
    parent = model.body_parentid
    chain = set()
    for b in model.jnt_bodyid[jids]:
        while b:
            chain.add(int(b))
            b = parent[b]
    chain.add(model.body("attachment").id)  # the joint-less flange body after link7
    by_path = recording(path)
    steps, _, links = temporal(by_path["/arm/links"], "LineStrips3D:strips")
    _, _, joints = temporal(by_path["/arm/joints"], "Points3D:positions")
    np.testing.assert_array_equal(steps, np.arange(len(res.t)))
    for k in (0, len(res.t) // 3, len(res.t) - 1):
        data.qpos[qadr] = res.q[k]
        mujoco.mj_kinematics(model, data)
        want = [
            (data.xpos[parent[b]].copy(), data.xpos[b].copy())
            for b in sorted(chain)
            if np.linalg.norm(data.xpos[b] - data.xpos[parent[b]]) > 1e-9
        ]
        assert len(want) == 6  # link0-1, 2-3, 3-4, 4-5, 6-7, 7-attachment (the others are zero length)
        np.testing.assert_allclose(np.array(links[k]), np.array(want), atol=1e-6, err_msg=f"sample {k}")
        tip = data.xpos[model.body("attachment").id]
        np.testing.assert_allclose(np.array(joints[k]), np.vstack([data.xanchor[jids], tip]), atol=1e-6)
    geom = arm_geometry(res.spec.scenario)
    assert geom.normal is None and geom.tip_site is None
