"""The layouts declared in code: a run recording's views (arm, prediction, time series), a sweep's overview.

A run's window: left, the arm (framed on the run's poses), the MPC prediction plane and the
colour key; right, joint positions, tracking errors, one torque pane per joint, compute time and
solver iterations. No time-series view shows Rerun's legend (it covers the curves): titles and
the key strip carry it (:mod:`bench.rerun.style`). The compute-time view is scaled on the steady
samples and the budget, in log10 when the budget is far above the signal (:mod:`bench.rerun.timing`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.rerun import style
from bench.rerun.sdk import TIME, arm_label, blueprint_module, logged_samples, rerun_module
from bench.rerun.timing import ComputeScale, compute_scale
from models.geometry import ArmGeometry, robot_geometry

if TYPE_CHECKING:
    import rerun.blueprint as rrb

    from bench.runner import RunResult

KEY_FRACTION = 0.09
"""Height of the key strip in the left column (three or four lines of text in a 1000-pixel window)."""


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


def _prediction_view(rr: Any, rrb: Any, t_end: float, q_ref: np.ndarray) -> Any:
    """The (time, q) plane of ``prediction/``, seen face on with y up, framed on the references and labels."""
    finite = q_ref[np.all(np.isfinite(q_ref), axis=1)]
    q_lo, q_hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 3.0)
    t_hi = 1.06 * t_end  # the joints' labels sit right of the curves' ends
    t_mid, q_mid = 0.5 * t_hi, 0.5 * (q_lo + q_hi)
    span = max(t_hi, q_hi - q_lo, 0.5)
    return rrb.Spatial3DView(
        origin="/prediction",
        name="MPC prediction y(k+p|k) (white) over q and q_ref: x = time [s], y = q [rad]",
        eye_controls=rrb.EyeControls3D(
            position=(t_mid, q_mid, 1.2 * span), look_target=(t_mid, q_mid, 0.0), eye_up=(0, 1, 0)
        ),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.1, plane=rr.components.Plane3D.XY),
    )


def run_compute_scale(result: RunResult) -> ComputeScale:
    """The compute-time view's scale of a run: its logged compute times [us] against the budget Tc."""
    _, n_u = logged_samples(result)
    return compute_scale(np.asarray(result.compute_s[:n_u]) * 1e6, result.spec.scenario.Tc * 1e6)


def blueprint(result: RunResult | None = None, prediction: bool = True) -> rrb.Blueprint:
    """The layout of a run recording: arm, MPC prediction and key left, time series right.

    ``result`` gives the number of joints and frames the arm and the prediction views on the
    run (without it: the EDDM's default scenario); ``prediction=False`` leaves the MPC view out.
    """
    rr = rerun_module()
    rrb = blueprint_module()
    from bench.scenarios import Scenario

    if result is not None:
        sc = result.spec.scenario
        t_end = float(result.t[-1])
        q_ref, q = result.q_ref, result.q
        scale = run_compute_scale(result)
    else:
        sc = Scenario()
        t_end = sc.t_end
        q_ref = sc.reference(np.arange(0.0, t_end + 1e-9, sc.Tc))[0]
        q = q_ref
        scale = compute_scale(np.zeros(0), sc.Tc * 1e6)
    robot = sc.robot_obj
    n = robot.n

    geom = robot_geometry(sc.robot, sc.plant_spec().lumped)
    stride = max(1, len(q) // 100)  # the view's frame from about 200 poses
    pts = np.concatenate([geom.points(q[::stride])[0], geom.points(q_ref[::stride])[0]])
    left: list[Any] = [_arm_view(rr, rrb, geom, pts, arm_label(sc.robot))]
    shares = [3.0]
    if prediction:
        left.append(_prediction_view(rr, rrb, t_end, q_ref))
        shares.append(2.0)
    left.append(rrb.TextDocumentView(origin="/key", name="key", titlebar=False))
    shares.append(KEY_FRACTION / (1 - KEY_FRACTION) * sum(shares))

    no_legend = rrb.PlotLegend(visible=False)

    def series(origin: str, name: str, **kw: Any) -> Any:
        return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=no_legend, **kw)

    torque_views = [
        series(f"/torque/joint{j}", f"{style.joint_title(j, robot.joint_names[j - 1])} torque [N m]")
        for j in range(1, n + 1)
    ]
    torques = (
        rrb.Horizontal(*torque_views) if n <= 3 else rrb.Grid(*torque_views, grid_columns=math.ceil(n / 2))
    )
    right = rrb.Vertical(
        series("/position", f"joint positions q [rad]: {style.joint_key('q', n)}; references lighter"),
        series("/error", f"tracking errors e = q_ref - q [rad]: {style.joint_key('e', n)}"),
        torques,
        rrb.Horizontal(
            series(
                "/timing/plot",
                scale.title(),
                axis_y=rrb.ScalarAxis(range=scale.range, zoom_lock=False),
            ),
            series("/solver", "iterations, fallbacks"),
            column_shares=[5, 2],
        ),
        row_shares=[3, 2, 4, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),  # the views get the whole window; the panels open with a click
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIME, state="collapsed"),
    )


def overview_blueprint(n_joints: int = 2) -> rrb.Blueprint:
    """A sweep overview's layout: q, e and u of every run, one column per joint, and the runs table.

    No legend (one line per run would cover the plots): hover a curve for its run's label.
    """
    rrb = blueprint_module()
    no_legend = rrb.PlotLegend(visible=False)

    def view(name: str, title: str) -> Any:
        return rrb.TimeSeriesView(origin=f"/overlay/{name}", name=title, plot_legend=no_legend)

    joints = range(1, n_joints + 1)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(
                *[view(f"q{j}", f"q{j}, all runs [rad]") for j in joints],
                *[view(f"e{j}", f"e{j} = q{j}_ref - q{j}, all runs [rad]") for j in joints],
                *[view(f"u{j}", f"u{j} computed, all runs [N m]") for j in joints],
                grid_columns=n_joints,
            ),
            rrb.TextDocumentView(origin="/summary", name="runs and ISE (hover a curve for its run)"),
            row_shares=[4, 1],
        ),
        rrb.TimePanel(timeline=TIME),
    )
