"""Tests of bench/rerun_log.py: recordings read back with rr.chunk.RrdReader equal the simulated arrays."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun as rr

from bench import rerun_log
from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from models.eddm.params import NOMINAL, P1
from models.errors import EddmError
from models.robots import PlantSpec, load_robot

SHORT = Scenario(
    levels=((0.0, 0.0), (0.3, 0.4)), t_changes=(0.05,), t_move=0.2, t_end=0.3, dist="Cf+Zu", zu_time=0.2
)
ALGOS = ("ctc-pid", "mpc-npla")
MENAGERIE = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
PANDA = "menagerie:franka_emika_panda"
PANDA_ALGOS = ("ctc-pid", "mpc-npln")
EDDM_TIP = 0.168  # [m] joint 2 to the MJCF's "tip" site of link 2 (models/eddm.xml)


@pytest.fixture(scope="module")
def results() -> dict[str, RunResult]:
    return {algo: run(RunSpec.make(algo, SHORT)) for algo in ALGOS}


@pytest.fixture(scope="module")
def files(results: dict[str, RunResult], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("rrd")
    paths = {}
    for algo, result in results.items():
        paths[algo] = out / f"{algo}.rrd"
        rerun_log.log_run(result, rrd=paths[algo])
    sweep = out / "sweep.rrd"
    rec = rerun_log.SweepRecorder(sweep)
    for result in results.values():
        rec.add(result)
    rec.close()
    paths["sweep"] = sweep
    return paths


@pytest.fixture(scope="module")
def panda(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[RunResult, Path]]:
    """Short CTC-PID and MPC-NPLn runs of the 7-DOF Panda (local Menagerie copy), each logged to a file."""
    if not (MENAGERIE / "franka_emika_panda").is_dir():
        pytest.skip(f"no MuJoCo Menagerie copy at {MENAGERIE}")
    pytest.importorskip("pinocchio", reason="an MJCF arm's controller model needs pin (Pinocchio)")
    out = tmp_path_factory.mktemp("panda")
    runs = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MENAGERIE_ROOT", str(MENAGERIE))
        home = load_robot(PANDA).home
        levels = (tuple(home), tuple(home + 0.05))  # a gentle move: the short run must end unsaturated
        scen = Scenario(
            robot=PANDA, dist="nominal", t_end=0.62, levels=levels, t_changes=(0.02,), t_move=0.1
        )  # checked
        for algo in PANDA_ALGOS:
            res = run(RunSpec.make(algo, scen))
            assert res.status == "ok", res.reason
            path = out / f"panda-{algo}.rrd"
            rerun_log.log_run(res, rrd=path)
            runs[algo] = (res, path)
    return runs


def _chunks(reader, store) -> dict[str, list]:
    by_path: dict[str, list] = {}
    for chunk in reader.stream(store=store):
        by_path.setdefault(chunk.entity_path, []).append(chunk)
    return by_path


def _temporal(chunks: list, component: str) -> tuple[np.ndarray, np.ndarray, list]:
    """(step, sim_time [ns], values) of one component over all temporal chunks, sorted by step."""
    steps, times, values = [], [], []
    for chunk in chunks:
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        steps += rb.column("step").to_pylist()
        times += rb.column("sim_time").cast("int64").to_pylist()
        values += rb.column(component).to_pylist()
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(times)[order], [values[i] for i in order]


def _scalars(chunks: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    steps, times, values = _temporal(chunks, "Scalars:scalars")
    return steps, times, np.array([v[0] for v in values])


def _static(chunks: list, component: str) -> list:
    out = []
    for chunk in chunks:
        rb = chunk.to_record_batch()
        if chunk.is_static and component in rb.schema.names:
            out += rb.column(component).to_pylist()
    return out


def _properties(by_path: dict[str, list], name: str) -> dict:
    out = {}
    for chunk in by_path[f"/__properties/{name}"]:
        rb = chunk.to_record_batch()
        for col in rb.schema.names:
            if not col.startswith("rerun."):
                out[col] = rb.column(col).to_pylist()[0]
    return out


def _recording_name(by_path: dict[str, list]) -> str:
    return _static(by_path["/__properties"], "RecordingInfo:name")[0][0]


@pytest.mark.parametrize("algo", ALGOS)
def test_logged_series_equal_simulated_arrays(algo, results, files):
    """q, references, errors and torques read back from the file equal the run's arrays exactly."""
    res = results[algo]
    reader = rr.chunk.RrdReader(files[algo])
    (store,) = reader.recordings()
    assert (store.application_id, store.recording_id) == ("eddm-bench", res.spec.run_id())
    by_path = _chunks(reader, store)
    assert _recording_name(by_path) == res.spec.label()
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
        steps, times, values = _scalars(by_path[path])
        np.testing.assert_array_equal(steps, np.arange(len(want)), err_msg=path)
        np.testing.assert_array_equal(
            times, np.round(res.t[: len(want)] * 1e9).astype(np.int64), err_msg=path
        )
        np.testing.assert_array_equal(values, want, err_msg=path)
    assert res.tau_ext[:, 1].max() == 4.0  # the Zu step is inside the short run
    _, _, u_max = _scalars(by_path["/torque/joint2/u_max"])
    np.testing.assert_array_equal(u_max, [15.0, 15.0])
    _, _, fallback = _scalars(by_path["/solver/fallback"])
    assert fallback.shape == (n,) and set(fallback) <= {0.0, 1.0}
    styles = _static(by_path["/position/q1"], "SeriesLines:names")
    assert styles == [["q1 [rad]"]]


def _eddm_points(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Base, joint 2 and tip of the planar EDDM (q = 0 hangs down -z, positive towards +x), (n, 3, 3)."""
    a1, a12 = q[:, 0], q[:, 0] + q[:, 1]
    pts = np.zeros((len(q), 3, 3))
    pts[:, 1, 0], pts[:, 1, 2] = l1 * np.sin(a1), -l1 * np.cos(a1)
    pts[:, 2, 0] = pts[:, 1, 0] + l2 * np.sin(a12)
    pts[:, 2, 2] = pts[:, 1, 2] - l2 * np.cos(a12)
    return pts


def test_eddm_links_are_the_planar_arm(results, files):
    """The EDDM's links, drawn from MuJoCo's body positions, are base -> joint 2 -> tip in the x-z plane."""
    res = results["ctc-pid"]
    reader = rr.chunk.RrdReader(files["ctc-pid"])
    by_path = _chunks(reader, reader.recordings()[0])
    steps, _, links = _temporal(by_path["/arm/links"], "LineStrips3D:strips")
    np.testing.assert_array_equal(steps, np.arange(len(res.t)))
    links = np.array(links)  # (samples, 2 links, 2 points, 3)
    pts = _eddm_points(res.q, NOMINAL.l1, EDDM_TIP)
    np.testing.assert_allclose(links[:, 0], pts[:, 0:2], atol=1e-6)
    np.testing.assert_allclose(links[:, 1], pts[:, 1:3], atol=1e-6)
    assert np.all(links[..., 1] == 0.0)
    _, _, joints = _temporal(by_path["/arm/joints"], "Points3D:positions")
    np.testing.assert_allclose(np.array(joints), pts, atol=1e-6)  # joint 1, joint 2, tip


def test_eddm_geometry_is_planar_and_follows_the_lumped_set():
    """The EDDM chain is link1 -> link2 -> tip site, planar about -y, with P1's own l1 under P1."""
    geom = rerun_log.arm_geometry(SHORT)
    assert geom.names == ("world", "link1", "link2", "site:tip")
    np.testing.assert_array_equal(geom.segments, [[1, 2], [2, 3]])
    np.testing.assert_array_equal(geom.segment_joint, [0, 1])
    np.testing.assert_allclose(geom.normal, [0.0, -1.0, 0.0])
    np.testing.assert_allclose(geom.up, [0.0, 0.0, 1.0])
    q = np.array([[0.0, 0.0], [np.pi / 2, 0.0], [0.3, -1.2], [np.nan, 0.0]])
    for scen, params in ((SHORT, NOMINAL), (Scenario(dist="Cf+P1"), P1)):
        pts, anchors = rerun_log.arm_geometry(scen).points(q)
        want = _eddm_points(q[:3], params.l1, EDDM_TIP)
        np.testing.assert_allclose(pts[:3, 1:], want, atol=1e-12)
        np.testing.assert_allclose(anchors[:3], pts[:3, 1:3], atol=1e-12)
        assert np.isnan(pts[3]).all()
    assert P1.l1 != NOMINAL.l1


def test_mpc_prediction_is_logged(results, files):
    """Each MPC sample carries its horizon y(k+p|k) as a (t, q) strip; CTC runs log none."""
    res = results["mpc-npla"]
    reader = rr.chunk.RrdReader(files["mpc-npla"])
    by_path = _chunks(reader, reader.recordings()[0])
    pred = rerun_log.predicted_outputs(res)
    assert pred is not None and pred.shape[1] == 18
    for j in range(res.n_joints):
        steps, _, strips = _temporal(by_path[f"/prediction/q{j + 1}/horizon"], "LineStrips3D:strips")
        strips = np.array([s[0] for s in strips])  # (n, N+1, 3)
        assert strips.shape == (len(res.u), 19, 3)
        np.testing.assert_allclose(strips[:, 1:, 1], pred[:, :, j], atol=1e-6)
        np.testing.assert_allclose(strips[:, 0, 1], res.q[:-1, j], atol=1e-6)
        np.testing.assert_allclose(strips[:, :, 0], res.t[:-1, None] + np.arange(19) * 0.005, atol=1e-6)
    ctc = rr.chunk.RrdReader(files["ctc-pid"])
    assert not any(p.startswith("/prediction/") for p in _chunks(ctc, ctc.recordings()[0]))


@pytest.mark.parametrize("algo", ALGOS)
def test_properties_hold_config_and_ise(algo, results, files):
    """Recording properties carry the resolved configuration (as JSON and flattened) and the metrics."""
    res = results[algo]
    reader = rr.chunk.RrdReader(files[algo])
    by_path = _chunks(reader, reader.recordings()[0])
    config = _properties(by_path, "config")
    assert json.loads(config["json"][0]) == json.loads(json.dumps(res.spec.resolved()))
    assert config["algo"] == [algo]
    assert config["scenario.Tc"] == [0.005]
    metrics = _properties(by_path, "metrics")
    assert metrics["ise"] == [res.metrics["ise"]]
    assert metrics["ise_per_joint"] == res.metrics["ise_per_joint"]
    assert json.loads(metrics["json"][0])["samples"] == res.metrics["samples"]
    assert _properties(by_path, "run")["run_id"] == [res.spec.run_id()]


def test_blueprint_is_in_the_file(files):
    """The file holds the default blueprint with the arm, positions, errors, torques and timing views."""
    reader = rr.chunk.RrdReader(files["mpc-npla"])
    (bp,) = reader.blueprints()
    assert bp.application_id == "eddm-bench"
    names = []
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names += [v[0] for v in rb.column("ViewBlueprint:display_name").to_pylist() if v]
    for want in (
        "arm in the vertical x-z plane [m]",
        "joint positions q and references [rad]",
        "tracking errors e = q_ref - q [rad]",
        "joint 1 (shoulder) torque [N m]",
        "joint 2 (elbow) torque [N m]",
        "compute time per step vs budget Tc [us]",
        "MPC prediction y(k+p|k): x = time [s], y = q [rad]",
    ):
        assert want in names


def test_sweep_file_has_one_recording_per_run(results, files):
    """A sweep file holds each run as its own recording (id = run id, name = label) plus an overview."""
    reader = rr.chunk.RrdReader(files["sweep"])
    runs = [s for s in reader.recordings() if s.application_id == "eddm-bench"]
    overview = [s for s in reader.recordings() if s.application_id == "eddm-bench-sweep"]
    assert sorted(s.recording_id for s in runs) == sorted(r.spec.run_id() for r in results.values())
    assert len(overview) == 1
    by_id = {r.spec.run_id(): r for r in results.values()}
    names = set()
    for store in runs:
        res = by_id[store.recording_id]
        by_path = _chunks(reader, store)
        names.add(_recording_name(by_path))
        _, _, q2 = _scalars(by_path["/position/q2"])
        np.testing.assert_array_equal(q2, res.q[:, 1])
    assert names == {r.spec.label() for r in results.values()}
    ov = _chunks(reader, overview[0])
    for res in results.values():
        _, _, e2 = _scalars(ov[f"/overlay/e2/{res.spec.run_id()}"])
        np.testing.assert_array_equal(e2, res.q_ref[:, 1] - res.q[:, 1])
        assert _static(ov[f"/overlay/e2/{res.spec.run_id()}"], "SeriesLines:names") == [[res.spec.label()]]
    assert {b.application_id for b in reader.blueprints()} == {"eddm-bench", "eddm-bench-sweep"}
    assert [p.name for p in files["sweep"].parent.iterdir() if p.name.endswith(".parts")] == []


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
    rerun_log.log_run(cut, rrd=path)
    reader = rr.chunk.RrdReader(path)
    by_path = _chunks(reader, reader.recordings()[0])
    _, _, q1 = _scalars(by_path["/position/q1"])
    np.testing.assert_array_equal(q1, res.q[: k + 1, 0])
    _, _, u1 = _scalars(by_path["/torque/joint1/computed"])
    np.testing.assert_array_equal(u1, res.u[:k, 0])
    assert _properties(by_path, "run")["status"] == ["failed"]


def test_view_of_a_missing_file_is_a_clear_error(tmp_path):
    """Opening the viewer on a file that does not exist raises EddmError naming the file."""
    with pytest.raises(EddmError, match="no Rerun file"):
        rerun_log.view(tmp_path / "nothing.rrd")


def test_harness_imports_without_rerun_or_matplotlib():
    """Importing the logging and figure modules loads neither rerun nor matplotlib."""
    code = (
        "import sys, bench.rerun_log, bench.figures, bench.runner, bench.cli; "
        "bad = [m for m in ('rerun', 'matplotlib') if m in sys.modules]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def _blueprint_view_names(reader) -> list[str]:
    (bp,) = reader.blueprints()
    names = []
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names += [v[0] for v in rb.column("ViewBlueprint:display_name").to_pylist() if v]
    return names


@pytest.mark.parametrize("algo", PANDA_ALGOS)
def test_seven_joint_arm_logs_every_joint(algo, panda):
    """A 7-DOF Panda run logs q, q_ref, e, u, u_applied, tau_ext and its own u_max for all 7 joints."""
    res, path = panda[algo]
    assert res.n_joints == 7
    reader = rr.chunk.RrdReader(path)
    (store,) = reader.recordings()
    assert store.application_id == "eddm-bench-franka_emika_panda"
    by_path = _chunks(reader, store)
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
            steps, _, values = _scalars(by_path[entity])
            np.testing.assert_array_equal(steps, np.arange(len(want)), err_msg=entity)
            np.testing.assert_array_equal(values, want, err_msg=entity)
        _, _, limit = _scalars(by_path[f"/torque/joint{j}/u_max"])
        np.testing.assert_array_equal(limit, [u_max[i], u_max[i]])
        assert _static(by_path[f"/position/q{j}"], "SeriesLines:names") == [[f"q{j} [rad]"]]
    assert "/position/q8" not in by_path
    names = _blueprint_view_names(reader)
    assert "franka_emika_panda in 3D [m]" in names
    assert sorted(n for n in names if n.endswith("torque [N m]")) == [
        f"joint {j} torque [N m]" for j in range(1, 8)
    ]
    if algo.startswith("mpc"):
        N = rerun_log.predicted_outputs(res).shape[1]
        for j in range(1, 8):
            _, _, strips = _temporal(by_path[f"/prediction/q{j}/horizon"], "LineStrips3D:strips")
            strips = np.array([s[0] for s in strips])
            assert strips.shape == (len(res.u), N + 1, 3)
            np.testing.assert_allclose(strips[:, 0, 1], res.q[:-1, j - 1], atol=1e-6)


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
    reader = rr.chunk.RrdReader(path)
    by_path = _chunks(reader, reader.recordings()[0])
    steps, _, links = _temporal(by_path["/arm/links"], "LineStrips3D:strips")
    _, _, joints = _temporal(by_path["/arm/joints"], "Points3D:positions")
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
    geom = rerun_log.arm_geometry(res.spec.scenario)
    assert geom.normal is None and geom.tip_site is None


def test_sweep_of_two_arms_has_a_blueprint_per_arm(results, panda, tmp_path):
    """A sweep of the EDDM and the Panda writes each arm's blueprint once and overlays all 7 Panda joints."""
    eddm, (arm, _) = results["ctc-pid"], panda["ctc-pid"]
    path = tmp_path / "two.rrd"
    with rerun_log.SweepRecorder(path) as rec:
        rec.add(eddm)
        rec.add(arm)
    reader = rr.chunk.RrdReader(path)
    apps = sorted(b.application_id for b in reader.blueprints())
    assert apps == ["eddm-bench", "eddm-bench-franka_emika_panda", "eddm-bench-sweep"]
    (overview,) = [s for s in reader.recordings() if s.application_id == "eddm-bench-sweep"]
    ov = _chunks(reader, overview)
    _, _, u7 = _scalars(ov[f"/overlay/u7/{arm.spec.run_id()}"])
    np.testing.assert_array_equal(u7, arm.u[:, 6])
    assert f"/overlay/q3/{eddm.spec.run_id()}" not in ov
