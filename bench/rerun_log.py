"""Rerun logging of closed-loop runs of any arm: a recording per run, its blueprint, sweep files, the viewer.

All Rerun calls of the project live here (written against ``rerun-sdk`` 0.41; its API moves
between minor releases, so the dependency is pinned). A run is logged after it has finished, as
whole columns (``send_columns``), on two timelines: ``sim_time`` (duration, seconds) and ``step``
(the sample index k).

Entity paths for an arm of n joints, j = 1..n (units in the series names)::

    arm/                       the arm in 3D (world frame of its MJCF, z up) [m]
        base                   the fixed base (static)
        links                  one line strip per link at each sample: a body's position to its child's
        joints                 the n joint anchors (joint colours) and the tip at each sample
        reference              the links of the reference pose at each sample (faint)
        tip_path, tip_path_ref the whole measured and reference tip paths (static)
        predicted_tip          MPC: the tip path over the horizon, kinematics of y(k+p|k)
    position/q{j}, q{j}_ref                      joint positions and references [rad]
    error/e{j}                                   e = q_ref - q [rad]
    torque/joint{j}/computed, applied            u(k) and the torque acting over the interval [N m]
    torque/joint{j}/u_max, u_min, disturbance    limits (the robot's u_max) and the external torque [N m]
    timing/compute_us, budget_us                 controller time per step and the budget Tc [us]
    solver/iterations, fallback                  solver iterations, fallback used (0/1)
    prediction/q{j}/horizon                      MPC: (t, y(k+p|k)) for p = 0..N at each sample k
    prediction/q{j}/reference, measured          the whole q_ref(t) and q(t) in the same plane (static)

The arm is drawn from the plant's own MJCF (:class:`ArmGeometry`): at each logged q,
``mujoco.mj_kinematics`` gives the positions ``data.xpos`` of the bodies of the kinematic chain
(the world, every body that carries a joint or is an ancestor of one, then the joint-less bodies
that continue the chain one child at a time, e.g. a flange) and, when the last body has a site
away from its origin, the farthest such site as the tip. Each link is the segment from a body to
its child (zero-length ones left out), coloured by the joint that moves it. The EDDM goes through
the same code: its hinge axes are horizontal (-y), so the chain stays in the vertical x-z plane,
and a planar arm (all hinge axes parallel) is viewed along its axes; link 1 has the simulated
set's ``l1 = g p3 / p5`` (P1 included) and link 2 ends at the MJCF's ``tip`` site (0.168 m, not
fixed by the paper's lumped parameters). Any other arm is viewed in 3D from the front right.

The MPC prediction is drawn as a line strip in a (time [s], q [rad]) plane shown by a 3D view
with y up and the camera facing the plane: scrubbing the time cursor shows the horizon predicted
at that sample over the measured and reference curves (zoom in: N Tc is 0.09 s). A time series
per horizon step cannot show "the prediction made at k" as one curve; a 2D view would draw q
downwards.

Recordings of the EDDM have application id ``eddm-bench``; those of another arm
``eddm-bench-<arm>`` (a blueprint is per application id, and it depends on the number of joints
and on the arm's size).
"""

from __future__ import annotations

import functools
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from models.errors import EddmError

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from bench.runner import RunResult
    from bench.scenarios import Scenario

APP_ID = "eddm-bench"
"""Application id of every EDDM run recording (they share the default blueprint)."""
SWEEP_APP_ID = "eddm-bench-sweep"
"""Application id of a sweep file's overview recording (its own blueprint)."""
TIME = "sim_time"
"""Timeline of simulated time (duration) [s]."""
STEP = "step"
"""Timeline of the sample index k (sequence)."""

JOINT_COLORS = (
    (64, 115, 191),
    (217, 153, 51),
    (76, 160, 80),
    (23, 165, 190),
    (140, 86, 75),
    (218, 112, 180),
    (160, 160, 40),
    (95, 95, 150),
)
"""Joint colours, cycled for more joints: joint 1 blue and joint 2 orange are the link materials of
models/eddm.xml; no red or purple (the torque limits and the disturbance)."""
BASE_COLOR = (120, 120, 120)
"""The fixed base and its links."""
TIP_COLOR = (60, 60, 60)
LIMIT_COLOR = (200, 60, 60)
DISTURBANCE_COLOR = (150, 80, 180)
COMPUTE_COLOR = (70, 160, 90)
ITER_COLOR = (110, 110, 120)

LINK_RADIUS = (0.025, 0.017)  # drawn link radius at the base and at the tip, times the arm's reach
PREDICTION_RADIUS = 0.004  # [s or rad] strip radius in the (t, q) plane


def joint_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j`` (from 0), cycling :data:`JOINT_COLORS`."""
    return JOINT_COLORS[j % len(JOINT_COLORS)]


def ref_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j``'s reference: its colour, lighter."""
    return tuple(int(round(c + 0.5 * (255 - c))) for c in joint_color(j))  # type: ignore[return-value]


def applied_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j``'s applied torque: its colour, darker."""
    return tuple(int(round(0.5 * c)) for c in joint_color(j))  # type: ignore[return-value]


def _rerun() -> Any:
    """The rerun module, or an EddmError with the install hint."""
    try:
        import rerun
    except ImportError:  # pragma: no cover - rerun-sdk is a core dependency
        raise EddmError(
            "rerun: rerun-sdk is not installed; pip install -e . (it pins rerun-sdk 0.41)"
        ) from None
    return rerun


def app_id(robot_key: str) -> str:
    """Application id of a run recording of ``robot_key``: ``eddm-bench`` for the EDDM, else per arm."""
    if robot_key == "eddm":
        return APP_ID
    from models.robots import load_robot

    name = load_robot(robot_key).name.split(":", 1)[-1]
    return f"{APP_ID}-{re.sub(r'[^A-Za-z0-9_.-]+', '_', name).strip('_') or 'arm'}"


# -- geometry -----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ArmGeometry:
    """The drawn kinematic chain of an arm: which MuJoCo bodies are points and which pairs are links.

    Points are the chain's bodies (``bodies``, parents before children, the world first) and, if
    ``tip_site`` is set, that site of the last body. Built once per model; :meth:`points` reuses
    one MjData (not thread-safe).
    """

    model: Any
    """The compiled ``mujoco.MjModel``."""
    data: Any
    """A ``mujoco.MjData`` of it, written by :meth:`points`."""
    qadr: np.ndarray
    """qpos addresses of the n joints, in the order of q, (n,)."""
    joint_ids: np.ndarray
    """MuJoCo ids of the n joints, (n,)."""
    bodies: tuple[int, ...]
    """Body ids of the chain's points."""
    tip_site: int | None
    """Site id of the tip (the last point), or None."""
    names: tuple[str, ...]
    """Name of each point (body names, then ``site:<name>`` for the tip)."""
    segments: np.ndarray
    """Links as (parent point, child point) indexes, (S, 2)."""
    segment_joint: np.ndarray
    """The joint (from 0) that moves each link, -1 for links of the fixed base, (S,)."""
    base: int
    """Point index of the fixed body that carries the first joint's body."""
    normal: np.ndarray | None
    """Planar arm: the common hinge axis in the world (unit), else None."""
    up: np.ndarray
    """Up in the world: against gravity (unit), (3,)."""
    reach: float
    """Sum of the link lengths [m]."""
    shared_anchor: np.ndarray
    """Whether each joint's anchor is an earlier joint's at every pose (the Panda's joints 1 and 2), (n,)."""

    @property
    def n_points(self) -> int:
        """Number of points per pose."""
        return len(self.bodies) + (self.tip_site is not None)

    @property
    def tip(self) -> int:
        """Point index of the tip (the last point)."""
        return self.n_points - 1

    def points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chain points and joint anchors for each row of joint angles ``q``.

        Parameters
        ----------
        q : joint angles [rad] (or positions [m] of slide joints), (m, n); other qpos entries stay
            at the model's ``qpos0``. Rows with a non-finite entry give NaN.

        Returns
        -------
        points : (m, n_points, 3) world positions [m]: ``data.xpos`` of ``bodies``, then the tip site.
        anchors : (m, n, 3) ``data.xanchor`` of the joints [m].
        """
        return _forward(self.model, self.data, self.qadr, self.joint_ids, self.bodies, self.tip_site, q)

    def tip_points(self, q: np.ndarray) -> np.ndarray:
        """The tip alone for each row of ``q`` (as :meth:`points`, cheaper), (m, 3) [m]."""
        import mujoco

        q = np.asarray(q, dtype=float).reshape(-1, len(self.qadr))
        m, d = self.model, self.data
        out = np.full((len(q), 3), np.nan)
        if self.tip_site is not None:
            src, row = d.site_xpos, self.tip_site
        else:
            src, row = d.xpos, self.bodies[-1]
        where = _qpos_index(self.qadr)
        kinematics, qpos, tip = mujoco.mj_kinematics, d.qpos, src[row]  # a view into MjData
        for i in np.flatnonzero(np.all(np.isfinite(q), axis=1)):
            qpos[where] = q[i]
            kinematics(m, d)
            out[i] = tip
        return out

    def strips(self, pts: np.ndarray) -> np.ndarray:
        """The links of each pose as 2-point strips, (m, S, 2, 3) [m]."""
        return pts[:, self.segments]


def _qpos_index(qadr: np.ndarray) -> Any:
    """A slice for contiguous qpos addresses (faster to assign in the per-sample loop), else the array."""
    lo = int(qadr[0]) if len(qadr) else 0
    return slice(lo, lo + len(qadr)) if np.array_equal(qadr, np.arange(lo, lo + len(qadr))) else qadr


def _forward(
    model: Any,
    data: Any,
    qadr: np.ndarray,
    joint_ids: np.ndarray,
    bodies: tuple[int, ...],
    tip_site: int | None,
    q: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``mj_kinematics`` at each row of ``q``: chain points and joint anchors (:meth:`ArmGeometry.points`)."""
    import mujoco

    q = np.asarray(q, dtype=float).reshape(-1, len(qadr))
    rows = np.flatnonzero(np.all(np.isfinite(q), axis=1))
    xpos_all = np.full((len(q), model.nbody, 3), np.nan)
    anchor_all = np.full((len(q), model.njnt, 3), np.nan)
    site_all = np.full((len(q), model.nsite, 3), np.nan)
    kinematics, qpos, xpos, xanchor, site_xpos = (
        mujoco.mj_kinematics,
        data.qpos,
        data.xpos,
        data.xanchor,
        data.site_xpos,
    )
    where = _qpos_index(qadr)
    for i in rows:  # the hot loop: whole-array copies are cheaper than picking bodies here
        qpos[where] = q[i]
        kinematics(model, data)
        xpos_all[i] = xpos
        anchor_all[i] = xanchor
        site_all[i] = site_xpos
    pts = xpos_all[:, list(bodies)]
    if tip_site is not None:
        pts = np.concatenate([pts, site_all[:, tip_site][:, None]], axis=1)
    return pts, anchor_all[:, joint_ids]


def geometry_of(model: Any, joint_names: Iterable[str]) -> ArmGeometry:
    """The drawn chain of the joints ``joint_names`` of a compiled MjModel (see :class:`ArmGeometry`)."""
    import mujoco

    joints = [model.joint(name) for name in joint_names]
    joint_ids = np.array([j.id for j in joints], dtype=int)
    qadr = np.array([int(j.qposadr[0]) for j in joints], dtype=int)
    parent = np.asarray(model.body_parentid, dtype=int)
    jbody = [int(b) for b in model.jnt_bodyid[joint_ids]]
    chain = {0}
    for b in jbody:
        while b != 0 and b not in chain:
            chain.add(b)
            b = int(parent[b])
    last = max(jbody)
    while True:  # joint-less bodies that continue the chain (a flange, an attachment frame)
        children = [c for c in range(1, model.nbody) if parent[c] == last]
        if len(children) != 1:
            break
        last = children[0]
        chain.add(last)
    bodies = tuple(sorted(chain))
    index = {b: i for i, b in enumerate(bodies)}
    sites = [s for s in range(model.nsite) if model.site_bodyid[s] == last]
    dist = [float(np.linalg.norm(model.site_pos[s])) for s in sites]
    tip_site = sites[int(np.argmax(dist))] if sites and max(dist) > 1e-6 else None
    names = tuple(model.body(b).name or f"body{b}" for b in bodies)
    if tip_site is not None:
        names += (f"site:{model.site(tip_site).name or tip_site}",)

    moved_by = {b: j for j, b in enumerate(jbody)}  # the last joint of a body wins

    def link_joint(b: int) -> int:
        while b not in moved_by and b != 0:
            b = int(parent[b])
        return moved_by.get(b, -1)

    segs = [(index[int(parent[b])], index[b], link_joint(int(parent[b]))) for b in bodies[1:]]
    if tip_site is not None:
        segs.append((index[last], len(bodies), link_joint(last)))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    q0 = np.asarray(model.qpos0)[qadr]
    probes = np.vstack([q0, q0 + rng.uniform(-1.0, 1.0, (3, len(qadr)))])  # link lengths may depend on q
    pts, anchors = _forward(model, data, qadr, joint_ids, bodies, tip_site, probes)
    seg = np.array([(a, b) for a, b, _ in segs], dtype=int).reshape(-1, 2)
    lengths = np.linalg.norm(pts[:, seg[:, 1]] - pts[:, seg[:, 0]], axis=-1).max(axis=0)
    keep = lengths > 1e-9
    gaps = np.linalg.norm(anchors[:, :, None] - anchors[:, None, :], axis=-1).max(axis=0)  # (n, n) [m]
    shared = np.array([bool(np.any(gaps[i, :i] < 1e-9)) for i in range(len(qadr))], dtype=bool)
    _forward(model, data, qadr, joint_ids, bodies, tip_site, q0[None])  # the rest pose, for the axes
    axes = np.array(data.xaxis[joint_ids])
    normal = None
    hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
    if all(int(model.jnt_type[j]) == hinge for j in joint_ids):
        a0 = axes[0] / np.linalg.norm(axes[0])
        parallel = all(np.linalg.norm(np.cross(a0, a / np.linalg.norm(a))) < 1e-9 for a in axes)
        spread = np.ptp(pts[0] @ a0)
        if parallel and spread < 1e-9:
            normal = a0
    g = np.asarray(model.opt.gravity, dtype=float)
    up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, 1.0])
    first = min(jbody)
    return ArmGeometry(
        model=model,
        data=data,
        qadr=qadr,
        joint_ids=joint_ids,
        bodies=bodies,
        tip_site=tip_site,
        names=names,
        segments=seg[keep],
        segment_joint=np.array([j for (_, _, j), k in zip(segs, keep, strict=True) if k], dtype=int),
        base=index[int(parent[first])],
        normal=normal,
        up=up,
        reach=float(lengths[keep].sum()),
        shared_anchor=shared,
    )


@functools.lru_cache(maxsize=16)
def _geometry(robot_key: str, lumped: Any) -> ArmGeometry:
    from models.robots import PlantSpec, load_robot

    robot = load_robot(robot_key)
    plant = robot.make_plant(PlantSpec(kind="mujoco", lumped=lumped))
    return geometry_of(plant.model, plant.joint_names)


def arm_geometry(scenario: Scenario) -> ArmGeometry:
    """The drawn chain of a scenario's arm, from its MuJoCo plant (built once per arm and parameter set).

    The MuJoCo model is built even for an Euler plant; a payload and added friction are left
    out (they do not move bodies), the EDDM's lumped set (P1) is kept (it sets l1).
    """
    return _geometry(scenario.robot, scenario.plant_spec().lumped)


def predicted_outputs(result: RunResult) -> np.ndarray | None:
    """The MPC predictions y(k+p|k), p = 1..N, of every logged sample [rad], (n_samples, N, n), or None.

    Samples whose diagnostics carry no prediction (e.g. a fallback) are NaN.
    """
    nj = result.n_joints
    preds = [d.predicted for d in result.diagnostics]
    shapes = {np.shape(p) for p in preds if p is not None}
    if not shapes:
        return None
    N = max(s[0] for s in shapes)
    out = np.full((len(preds), N, nj), np.nan)
    for k, p in enumerate(preds):
        if p is not None:
            p = np.asarray(p, dtype=float).reshape(-1, nj)
            out[k, : len(p)] = p
    return out


# -- properties ---------------------------------------------------------------------------------
def _property_values(doc: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten a JSON-able dict to AnyValues fields: scalars, strings and flat numeric lists.

    Nested keys are joined with '.', lists of lists or of dicts become JSON text, None is left
    out (the full document is also sent as JSON text under 'json').
    """
    out: dict[str, Any] = {}
    for key, value in doc.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_property_values(value, name + "."))
        elif value is None:
            continue
        elif isinstance(value, (list, tuple)):
            if value and all(isinstance(v, bool) for v in value):
                out[name] = [bool(v) for v in value]
            elif value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                out[name] = [float(v) for v in value]
            elif value and all(isinstance(v, str) for v in value):
                out[name] = list(value)
            else:
                out[name] = json.dumps(value, default=float)
        elif isinstance(value, (bool, int, float, str)):
            out[name] = value
        elif isinstance(value, np.generic):
            out[name] = value.item()
        else:
            out[name] = str(value)
    return out


def _json(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, default=float)


@functools.cache
def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for dist in ("eddm-bench", "rerun-sdk", "mujoco", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def send_properties(rec: rr.RecordingStream, result: RunResult) -> None:
    """Recording name (the run label) and properties 'run', 'config' and 'metrics'."""
    rr = _rerun()
    spec = result.spec
    config = spec.resolved()
    rec.send_recording_name(spec.label())
    run_doc = {
        "run_id": spec.run_id(),
        "label": spec.label(),
        "status": result.status,
        "reason": result.reason,
        "wall_s": float(result.wall_s),
        "versions": dict(_versions()),
    }
    rec.send_property("run", rr.AnyValues(**_property_values(run_doc)))
    rec.send_property("config", rr.AnyValues(**_property_values(config), json=_json(config)))
    rec.send_property("metrics", rr.AnyValues(**_property_values(result.metrics), json=_json(result.metrics)))


# -- styling and blueprint ----------------------------------------------------------------------
def _joint_title(j: int, name: str) -> str:
    """'joint 2 (elbow)' for joint j (from 1), without a name that only repeats the number."""
    plain = re.sub(r"[^a-z0-9]", "", name.lower())
    return f"joint {j}" if plain in (f"joint{j}", f"j{j}", "") else f"joint {j} ({name})"


def _series_styles(result: RunResult) -> dict[str, dict[str, Any]]:
    """Static SeriesLines fields of every time-series entity."""
    step_after = "StepAfter"  # torques and flags hold over the sampling interval
    budget_us = result.spec.scenario.Tc * 1e6
    u_limits = result.spec.scenario.robot_obj.u_max
    styles: dict[str, dict[str, Any]] = {
        "timing/compute_us": {"colors": COMPUTE_COLOR, "names": "controller compute time [us]"},
        "timing/budget_us": {"colors": LIMIT_COLOR, "names": f"budget Tc = {budget_us:g} us", "widths": 1.0},
        "solver/iterations": {
            "colors": ITER_COLOR,
            "names": "solver iterations",
            "interpolation": step_after,
        },
        "solver/fallback": {
            "colors": LIMIT_COLOR,
            "names": "fallback used (0/1)",
            "interpolation": step_after,
        },
    }
    for i in range(result.n_joints):
        j = i + 1
        c, rc, ac = joint_color(i), ref_color(i), applied_color(i)
        u_max = float(u_limits[i])
        styles |= {
            f"position/q{j}": {"colors": c, "names": f"q{j} [rad]", "widths": 2.0},
            f"position/q{j}_ref": {"colors": rc, "names": f"q{j} reference [rad]", "widths": 1.5},
            f"error/e{j}": {"colors": c, "names": f"e{j} = q{j}_ref - q{j} [rad]"},
            f"torque/joint{j}/computed": {
                "colors": c,
                "names": f"u{j} computed [N m]",
                "widths": 2.0,
                "interpolation": step_after,
            },
            f"torque/joint{j}/applied": {
                "colors": ac,
                "names": f"u{j} applied [N m]",
                "widths": 1.0,
                "interpolation": step_after,
            },
            f"torque/joint{j}/u_max": {
                "colors": LIMIT_COLOR,
                "names": f"+u{j}_max = {u_max:g} N m",
                "widths": 1.0,
            },
            f"torque/joint{j}/u_min": {
                "colors": LIMIT_COLOR,
                "names": f"-u{j}_max = {-u_max:g} N m",
                "widths": 1.0,
            },
            f"torque/joint{j}/disturbance": {
                "colors": DISTURBANCE_COLOR,
                "names": f"tau_ext{j} disturbance [N m]",
                "widths": 1.0,  # thinner than u, which it would hide where both are zero
                "interpolation": step_after,
            },
        }
    return styles


def _plane_name(normal: np.ndarray, up: np.ndarray) -> str:
    """'the vertical x-z plane' for a normal along y with z up; 'its plane' for an oblique one."""
    axes = [k for k in range(3) if abs(normal[k]) < 1e-9]
    plane = f"the {'xyz'[axes[0]]}-{'xyz'[axes[1]]} plane" if len(axes) == 2 else "its plane"
    vertical = abs(float(normal @ up)) < 1e-9
    return plane.replace("the ", "the vertical ") if vertical and plane.startswith("the ") else plane


def _arm_view(rr: Any, rrb: Any, geom: ArmGeometry, pts: np.ndarray, label: str) -> Any:
    """The 3D view of ``arm/``, framed on the points ``pts`` (…, 3) of the run's poses.

    A planar arm is seen along its hinge axis (the EDDM from -y, +x to the right, z up), any
    other from the front right, a little above; the grid is the plane of motion or the floor.
    """
    finite = pts.reshape(-1, 3)
    finite = finite[np.all(np.isfinite(finite), axis=1)]
    if not len(finite):
        finite = np.zeros((1, 3))
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(float(np.linalg.norm(finite - centre, axis=1).max()), 0.1)  # [m]
    up = geom.up
    if geom.normal is not None:
        direction = geom.normal
        grid = rr.components.Plane3D(geom.normal)
        name = f"arm in {_plane_name(geom.normal, up)} [m]"
        distance = 3.0 * radius
    else:
        e1 = np.array([1.0, 0.0, 0.0]) - up[0] * up
        e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-6 else np.array([0.0, 1.0, 0.0])
        e2 = np.cross(up, e1)
        direction = 0.8 * e1 - 1.0 * e2 + 0.55 * up
        direction = direction / np.linalg.norm(direction)
        grid = rr.components.Plane3D(up)
        name = f"{label} in 3D [m]"
        distance = 3.0 * radius
    spacing = 0.1 if geom.reach < 3.0 else 0.5  # [m]
    return rrb.Spatial3DView(
        origin="/arm",
        name=name,
        eye_controls=rrb.EyeControls3D(
            position=tuple(float(v) for v in centre + distance * direction),
            look_target=tuple(float(v) for v in centre),
            eye_up=tuple(float(v) for v in up),
        ),
        line_grid=rrb.LineGrid3D(visible=True, spacing=spacing, plane=grid),
    )


def _arm_label(robot_key: str) -> str:
    """The arm's short name for titles ('eddm', 'franka_emika_panda')."""
    from models.robots import load_robot

    return load_robot(robot_key).name.split(":", 1)[-1]


def blueprint(result: RunResult | None = None, prediction: bool = True) -> rrb.Blueprint:
    """The layout of a run recording: arm and MPC prediction left, time series right.

    ``result`` gives the number of joints and frames the arm and the prediction views on the
    run (without it: the EDDM's default scenario); ``prediction=False`` leaves the MPC view out.
    """
    rr = _rerun()
    import rerun.blueprint as rrb

    from bench.scenarios import Scenario

    if result is not None:
        sc = result.spec.scenario
        t_end = float(result.t[-1])
        q_ref = result.q_ref
        q = result.q
    else:
        sc = Scenario()
        t_end = sc.t_end
        q_ref = sc.reference(np.arange(0.0, t_end + 1e-9, sc.Tc))[0]
        q = q_ref
    robot = sc.robot_obj
    n = robot.n
    finite = q_ref[np.all(np.isfinite(q_ref), axis=1)]
    q_lo, q_hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 3.0)
    t_mid, q_mid = 0.5 * t_end, 0.5 * (q_lo + q_hi)
    span = max(t_end, q_hi - q_lo, 0.5)

    geom = arm_geometry(sc)
    stride = max(1, len(q) // 100)  # the view's frame from about 200 poses
    pts = np.concatenate([geom.points(q[::stride])[0], geom.points(q_ref[::stride])[0]])
    left: list[Any] = [_arm_view(rr, rrb, geom, pts, _arm_label(sc.robot))]
    if prediction:
        left.append(
            rrb.Spatial3DView(
                origin="/prediction",
                name="MPC prediction y(k+p|k): x = time [s], y = q [rad]",
                eye_controls=rrb.EyeControls3D(
                    position=(t_mid, q_mid, 1.3 * span), look_target=(t_mid, q_mid, 0.0), eye_up=(0, 1, 0)
                ),
                line_grid=rrb.LineGrid3D(visible=True, spacing=0.1, plane=rr.components.Plane3D.XY),
            )
        )
    # Up to three joints each plot has its legend; with more, legends would cover the small plots:
    # the colours are the joints' (as on the arm) and a series' name shows on hover.
    legend = None if n <= 3 else rrb.PlotLegend(visible=False)
    torque_views = [
        rrb.TimeSeriesView(
            origin=f"/torque/joint{j}",
            name=f"{_joint_title(j, robot.joint_names[j - 1])} torque [N m]",
            plot_legend=legend,
        )
        for j in range(1, n + 1)
    ]
    torques = (
        rrb.Horizontal(*torque_views) if n <= 3 else rrb.Grid(*torque_views, grid_columns=math.ceil(n / 2))
    )
    right = rrb.Vertical(
        rrb.TimeSeriesView(
            origin="/position",
            name="joint positions q and references [rad]" + ("" if n <= 3 else ", references lighter"),
            plot_legend=legend,
        ),
        rrb.TimeSeriesView(origin="/error", name="tracking errors e = q_ref - q [rad]", plot_legend=legend),
        torques,
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="/timing", name="compute time per step vs budget Tc [us]"),
            rrb.TimeSeriesView(origin="/solver", name="solver iterations and fallbacks"),
        ),
        row_shares=[3, 2, 4, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 2][: len(left)]), right, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),  # the views get the whole window; the panels open with a click
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIME, state="collapsed"),
    )


# -- logging ------------------------------------------------------------------------------------
def _indexes(rr: Any, t: np.ndarray) -> list[Any]:
    k = np.arange(len(t), dtype=np.int64)
    return [rr.TimeColumn(TIME, duration=np.asarray(t, dtype=float)), rr.TimeColumn(STEP, sequence=k)]


def _logged_samples(result: RunResult) -> tuple[int, int]:
    """(states, torques) to log: states until the first non-finite one, torques of those samples."""
    finite = np.all(np.isfinite(result.x), axis=1)
    n_x = int(np.argmin(finite)) if not finite.all() else len(finite)
    n_u = min(len(result.diagnostics), max(n_x - 1, 0), len(result.u))
    return n_x, n_u


def send_run(rec: rr.RecordingStream, result: RunResult) -> None:
    """Log one finished run into ``rec`` as whole columns, with static styles (no blueprint).

    A failed run is logged up to its last finite state.
    """
    rr = _rerun()
    sc = result.spec.scenario
    nj = result.n_joints
    n_x, n_u = _logged_samples(result)
    t = np.asarray(result.t[:n_x], dtype=float)
    q, q_ref = result.q[:n_x], result.q_ref[:n_x]
    t_u = t[:n_u]
    ix_x, ix_u = _indexes(rr, t), _indexes(rr, t_u)

    def scalars(path: str, values: np.ndarray, index: list[Any]) -> None:
        rec.send_columns(
            path, indexes=index, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
        )

    t_span = np.array([0.0, float(result.t[-1])])
    ix_span = [rr.TimeColumn(TIME, duration=t_span), rr.TimeColumn(STEP, sequence=[0, len(result.t) - 1])]
    diags = result.diagnostics[:n_u]
    u_limits = sc.robot_obj.u_max
    for i in range(nj):
        j = i + 1
        scalars(f"position/q{j}", q[:, i], ix_x)
        scalars(f"position/q{j}_ref", q_ref[:, i], ix_x)
        scalars(f"error/e{j}", q_ref[:, i] - q[:, i], ix_x)
        scalars(f"torque/joint{j}/computed", result.u[:n_u, i], ix_u)
        scalars(f"torque/joint{j}/applied", result.u_applied[:n_u, i], ix_u)
        scalars(f"torque/joint{j}/disturbance", result.tau_ext[:n_u, i], ix_u)
        u_max = float(u_limits[i])
        scalars(f"torque/joint{j}/u_max", np.full(2, u_max), ix_span)
        scalars(f"torque/joint{j}/u_min", np.full(2, -u_max), ix_span)
    scalars("timing/compute_us", result.compute_s[:n_u] * 1e6, ix_u)
    scalars("timing/budget_us", np.full(2, sc.Tc * 1e6), ix_span)
    scalars("solver/iterations", [d.iterations for d in diags], ix_u)
    scalars("solver/fallback", [0.0 if d.fallback is None else 1.0 for d in diags], ix_u)
    for path, style in _series_styles(result).items():
        rec.log(
            path,
            rr.SeriesLines(
                colors=[style["colors"]],
                names=[style["names"]],
                widths=[style.get("widths", 1.5)],
                interpolation_mode=style.get("interpolation"),
            ),
            static=True,
        )
    geom = arm_geometry(sc)
    pts = _send_arm(rec, rr, geom, q, q_ref, ix_x)

    # The MPC prediction: at each sample, (t, q) over the horizon from the measured q(k).
    pred = predicted_outputs(result)
    if pred is None or n_u == 0:
        return
    pred = pred[:n_u]
    rec.log("prediction", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    N = pred.shape[1]
    t_h = t_u[:, None] + np.arange(N + 1)[None, :] * sc.Tc  # (n_u, N+1) [s]
    has = np.all(np.isfinite(pred), axis=(1, 2))  # samples without a prediction get no strip
    lengths = has.astype(np.int64)

    def strips_column(strips: np.ndarray) -> Any:
        return rr.LineStrips3D.columns(strips=strips[has]).partition(lengths=lengths)

    tip = np.full((n_u, N, 3), np.nan)
    tip[has] = geom.tip_points(pred[has].reshape(-1, nj)).reshape(-1, N, 3)
    rec.log(
        "arm/predicted_tip", rr.LineStrips3D.from_fields(colors=[(40, 170, 80)], radii=[0.004]), static=True
    )
    rec.send_columns(
        "arm/predicted_tip",
        indexes=ix_u,
        columns=strips_column(np.concatenate([pts[:n_u, geom.tip][:, None], tip], axis=1)),
    )
    for i in range(nj):
        y = np.concatenate([q[:n_u, i : i + 1], pred[:, :, i]], axis=1)  # (n_u, N+1)
        strips = np.stack([t_h, y, np.zeros_like(y)], axis=-1)
        base = f"prediction/q{i + 1}"
        rec.log(
            f"{base}/horizon",
            rr.LineStrips3D.from_fields(colors=[joint_color(i)], radii=[PREDICTION_RADIUS]),
            static=True,
        )
        rec.send_columns(f"{base}/horizon", indexes=ix_u, columns=strips_column(strips))
        curve = np.stack([t, q[:, i], np.zeros_like(t)], axis=-1)
        ref_curve = np.stack([t, q_ref[:, i], np.zeros_like(t)], axis=-1)
        rec.log(
            f"{base}/measured",
            rr.LineStrips3D([curve], colors=[applied_color(i)], radii=0.0015),
            static=True,
        )
        rec.log(
            f"{base}/reference",
            rr.LineStrips3D([ref_curve], colors=[ref_color(i)], radii=0.0015),
            static=True,
        )


def _send_arm(
    rec: rr.RecordingStream, rr: Any, geom: ArmGeometry, q: np.ndarray, q_ref: np.ndarray, ix: list[Any]
) -> np.ndarray:
    """The arm's links, joints, reference pose and tip paths at every sample; returns the points (m, P, 3)."""
    m = len(q)
    pts, anchors = geom.points(q)
    ref_pts = geom.points(q_ref)[0]
    S = len(geom.segments)
    if abs(float(geom.up[2]) - 1.0) < 1e-9:
        rec.log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    r = geom.reach
    taper = np.linspace(0.0, 1.0, S) if S > 1 else np.zeros(S)
    radii = r * (LINK_RADIUS[0] + (LINK_RADIUS[1] - LINK_RADIUS[0]) * taper)  # [m]
    colors = [joint_color(j) if j >= 0 else BASE_COLOR for j in geom.segment_joint]
    rec.log(
        "arm/base",
        rr.Points3D([pts[0, geom.base]], radii=1.6 * r * LINK_RADIUS[0], colors=[BASE_COLOR]),
        static=True,
    )
    per_sample = np.full(m, S, dtype=np.int64)
    rec.log("arm/links", rr.LineStrips3D.from_fields(colors=colors, radii=radii), static=True)
    rec.send_columns(
        "arm/links",
        indexes=ix,
        columns=rr.LineStrips3D.columns(strips=geom.strips(pts).reshape(-1, 2, 3)).partition(
            lengths=per_sample
        ),
    )
    nj = anchors.shape[1]
    joint_pts = np.concatenate([anchors, pts[:, geom.tip][:, None]], axis=1)  # (m, n+1, 3)
    rec.log(
        "arm/joints",
        rr.Points3D.from_fields(
            colors=[joint_color(j) for j in range(nj)] + [TIP_COLOR],
            # a joint on an earlier joint's anchor gets a smaller ball inside that one's (no z-fighting)
            radii=[(0.8 if shared else 1.15) * r * LINK_RADIUS[0] for shared in geom.shared_anchor]
            + [r * LINK_RADIUS[1]],
        ),
        static=True,
    )
    rec.send_columns(
        "arm/joints",
        indexes=ix,
        columns=rr.Points3D.columns(positions=joint_pts.reshape(-1, 3)).partition(lengths=np.full(m, nj + 1)),
    )
    rec.log(
        "arm/reference",
        rr.LineStrips3D.from_fields(colors=[(170, 170, 170, 120)], radii=[0.3 * r * LINK_RADIUS[1]]),
        static=True,
    )
    rec.send_columns(
        "arm/reference",
        indexes=ix,
        columns=rr.LineStrips3D.columns(strips=geom.strips(ref_pts).reshape(-1, 2, 3)).partition(
            lengths=per_sample
        ),
    )
    rec.log(
        "arm/tip_path", rr.LineStrips3D([pts[:, geom.tip]], colors=[(90, 90, 90)], radii=0.002), static=True
    )
    rec.log(
        "arm/tip_path_ref",
        rr.LineStrips3D([ref_pts[:, geom.tip]], colors=[(170, 170, 170)], radii=0.002),
        static=True,
    )
    return pts


def _viewer_executable() -> str | None:
    """The `rerun` script of this interpreter's environment (PATH may not contain it)."""
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.is_file() else None


def log_run(
    result: RunResult,
    rrd: str | Path | None = None,
    spawn: bool = False,
    recording: rr.RecordingStream | None = None,
    send_blueprint: bool = True,
) -> rr.RecordingStream:
    """Log one run as its own recording; save it to ``rrd`` and/or stream it to a new viewer.

    The recording has application id :func:`app_id` (``eddm-bench`` for the EDDM), recording id
    ``result.spec.run_id()`` and
    the run label as its name; properties 'run', 'config' (the resolved configuration, also as
    JSON text) and 'metrics' (ISE and the rest).

    Parameters
    ----------
    result : a finished run (a failed one is logged up to its last finite state).
    rrd : write the recording to this .rrd file (parent folders are created).
    spawn : start a Rerun viewer and stream the recording to it.
    recording : log into this stream instead of a new one (its sinks are kept unless ``rrd`` or
        ``spawn`` is given; it is flushed but not disconnected).
    send_blueprint : include the default blueprint (off for the second and later runs of an arm in a file).

    Returns
    -------
    The recording stream (already flushed; disconnected if this function created it).
    """
    rr = _rerun()
    own = recording is None
    rec = (
        recording
        if recording is not None
        else rr.RecordingStream(app_id(result.spec.scenario.robot), recording_id=result.spec.run_id())
    )
    bp = blueprint(result, prediction=predicted_outputs(result) is not None) if send_blueprint else None
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
    if spawn:
        port = 9876
        rr.spawn(port=port, connect=False, executable_path=_viewer_executable())
        sinks = [rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy")]
        if rrd is not None:
            sinks.append(rr.FileSink(str(rrd)))
        rec.set_sinks(*sinks, default_blueprint=bp)
    elif rrd is not None:
        rec.save(str(rrd), default_blueprint=bp)
    elif bp is not None and not own:
        rec.send_blueprint(bp, make_active=False, make_default=True)
    send_properties(rec, result)
    send_run(rec, result)
    rec.flush()
    if own:
        rec.disconnect()
    return rec


# -- sweeps -------------------------------------------------------------------------------------
def _cli() -> list[str]:
    """The Rerun CLI of this environment's rerun-sdk (``python -m rerun_cli``: no SDK import)."""
    return [sys.executable, "-m", "rerun_cli"]


def merge_rrd(parts: Iterable[str | Path], out: str | Path) -> Path:
    """Merge .rrd files into one file holding all their recordings and blueprints.

    rerun-sdk 0.41 writes one store per stream and ends each file with a footer (a manifest of
    its chunks), so plain concatenation makes a file that the footer-based readers
    (``rr.chunk.RrdReader``, ``rerun rrd verify``) reject, and files written without footers
    cannot be concatenated either; ``rerun rrd merge`` (the CLI shipped with the SDK) writes one
    valid file with every store.
    """
    parts = [str(p) for p in parts]
    out = Path(out)
    tmp = out.with_name(out.name + ".merging")
    cmd = [*_cli(), "rrd", "merge", "--output", str(tmp), *parts]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
        raise EddmError(f"rrd: merging {len(parts)} recordings into {out} failed (rerun rrd merge): {tail}")
    tmp.replace(out)
    return out


class SweepRecorder:
    """Collects every run of a sweep into ONE .rrd file, one recording per run.

    Each added run is written as its own recording (recording id = run id, name = the run label)
    to a part file in a hidden folder beside ``path``; :meth:`close` merges the parts into
    ``path`` (see :func:`merge_rrd`) and removes the folder. The file also holds an overview
    recording (application ``eddm-bench-sweep``) where q, e and u of every run are series on
    ``overlay/<quantity>/<run id>`` (quantity q{j}, e{j}, u{j} for every joint j), named by the
    label, so runs can be overlaid in one plot; the per-run recordings are flipped between in the
    viewer's recording list. Each arm's first run carries that arm's default blueprint.

    Use as ``rec = SweepRecorder(path); rec.add(result) ...; rec.close()`` or as a context manager.
    """

    def __init__(self, path: str | Path, overview: bool = True) -> None:
        rr = _rerun()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._parts_dir = Path(
            tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".parts", dir=self.path.parent)
        )
        self._parts: list[Path] = []
        self._rows: list[tuple[str, str, str, float]] = []
        self._closed = False
        self._overview: Any = None
        if overview:
            rec = rr.RecordingStream(SWEEP_APP_ID, recording_id=f"sweep-{uuid.uuid4().hex[:12]}")
            rec.save(str(self._parts_dir / "overview.rrd"))  # its blueprint at close, for the most joints
            self._overview = rec
        self._apps: set[str] = set()
        self._n_joints = 0

    @property
    def runs(self) -> int:
        """How many runs have been added."""
        return len(self._parts)

    def add(self, result: RunResult) -> None:
        """Write one finished run as its own recording (and into the overview)."""
        if self._closed:
            raise EddmError(f"rrd: SweepRecorder for {self.path} is closed; make a new one")
        part = self._parts_dir / f"{len(self._parts):05d}-{result.spec.run_id()}.rrd"
        app = app_id(result.spec.scenario.robot)
        log_run(result, rrd=part, send_blueprint=app not in self._apps)
        self._apps.add(app)
        self._n_joints = max(self._n_joints, result.n_joints)
        self._parts.append(part)
        spec = result.spec
        self._rows.append(
            (spec.label(), spec.run_id(), result.status, float(result.metrics.get("ise", math.nan)))
        )
        if self._overview is not None:
            _send_overlay(self._overview, result)

    def close(self) -> Path:
        """Merge everything into ``path`` and remove the part files; returns ``path``."""
        if self._closed:
            return self.path
        self._closed = True
        parts = list(self._parts)
        if self._overview is not None:
            rr = _rerun()
            rec = self._overview
            rec.send_blueprint(_overview_blueprint(self._n_joints or 2), make_active=True, make_default=True)
            rec.send_recording_name(f"sweep overview ({len(self._parts)} runs)")
            lines = ["| run | status | ISE | run id |", "|---|---|---|---|"]
            lines += [
                f"| {label.replace('|', '/')} | {status} | {ise:.6g} | {rid} |"
                for label, rid, status, ise in self._rows
            ]
            rec.log(
                "summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True
            )
            rec.flush()
            rec.disconnect()
            parts.insert(0, self._parts_dir / "overview.rrd")
        try:
            if parts:
                merge_rrd(parts, self.path)
        finally:
            shutil.rmtree(self._parts_dir, ignore_errors=True)
        return self.path

    def __enter__(self) -> SweepRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _send_overlay(rec: rr.RecordingStream, result: RunResult) -> None:
    """q, e and u of one run on ``overlay/<quantity>/<run id>``, named by its label."""
    rr = _rerun()
    rid, label = result.spec.run_id(), result.spec.label()
    n_x, n_u = _logged_samples(result)
    q, q_ref = result.q[:n_x], result.q_ref[:n_x]
    series = {}
    for i in range(result.n_joints):
        j = i + 1
        series[f"q{j}"] = (q[:, i], n_x, "Linear")
        series[f"e{j}"] = (q_ref[:, i] - q[:, i], n_x, "Linear")
        series[f"u{j}"] = (result.u[:n_u, i], n_u, "StepAfter")
    for name, (values, n, interp) in series.items():
        path = f"overlay/{name}/{rid}"
        rec.log(path, rr.SeriesLines(names=[label], interpolation_mode=interp), static=True)
        rec.send_columns(path, indexes=_indexes(rr, result.t[:n]), columns=rr.Scalars.columns(scalars=values))


def _overview_blueprint(n_joints: int = 2) -> rrb.Blueprint:
    """The overview's layout: q, e and u of every run, one column per joint, and the summary."""
    import rerun.blueprint as rrb

    def view(name: str, title: str) -> Any:
        return rrb.TimeSeriesView(origin=f"/overlay/{name}", name=title)

    joints = range(1, n_joints + 1)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(
                *[view(f"q{j}", f"q{j}, all runs [rad]") for j in joints],
                *[view(f"e{j}", f"e{j} = q{j}_ref - q{j}, all runs [rad]") for j in joints],
                *[view(f"u{j}", f"u{j} computed, all runs [N m]") for j in joints],
                grid_columns=n_joints,
            ),
            rrb.TextDocumentView(origin="/summary", name="runs and ISE"),
            row_shares=[4, 1],
        ),
        rrb.TimePanel(timeline=TIME),
    )


# -- viewer -------------------------------------------------------------------------------------
def view(path: str | Path) -> int:
    """Open the Rerun viewer (of this environment's rerun-sdk) on an .rrd file; its exit code."""
    p = Path(path)
    if not p.is_file():
        raise EddmError(
            f"view: no Rerun file at {p}; write one with `python -m bench run --algo ctc-pid --rrd {p.name}`"
        )
    return subprocess.call([*_cli(), str(p)])
