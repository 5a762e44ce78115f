"""One finished run as a Rerun recording: its series, arm, MPC prediction and properties (``log_run``).

A run is logged after it has finished, as whole columns (``send_columns``), on two timelines:
``sim_time`` (duration, seconds) and ``step`` (the sample index k). The entity paths are listed
in :mod:`bench.rerun`; the layout that shows them is :mod:`bench.rerun.layout`.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.rerun import style
from bench.rerun.layout import blueprint
from bench.rerun.sdk import STEP, TIME, app_id, indexes, logged_samples, rerun_module, viewer_executable
from bench.rerun.timing import compute_scale
from models.geometry import ArmGeometry, robot_geometry

if TYPE_CHECKING:
    import rerun as rr

    from bench.runner import RunResult
    from bench.scenarios import Scenario


def arm_geometry(scenario: Scenario) -> ArmGeometry:
    """The drawn chain of a scenario's arm, from its MuJoCo plant (built once per arm and parameter set).

    The MuJoCo model is built even for an Euler plant; a payload and added friction are left
    out (they do not move bodies), the EDDM's lumped set (P1) is kept (it sets l1).
    """
    return robot_geometry(scenario.robot, scenario.plant_spec().lumped)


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
    rr = rerun_module()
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


# -- series -------------------------------------------------------------------------------------
def send_run(rec: rr.RecordingStream, result: RunResult) -> None:
    """Log one finished run into ``rec`` as whole columns, with static styles (no blueprint).

    A failed run is logged up to its last finite state.
    """
    rr = rerun_module()
    sc = result.spec.scenario
    nj = result.n_joints
    n_x, n_u = logged_samples(result)
    t = np.asarray(result.t[:n_x], dtype=float)
    q, q_ref = result.q[:n_x], result.q_ref[:n_x]
    t_u = t[:n_u]
    ix_x, ix_u = indexes(rr, t), indexes(rr, t_u)

    def scalars(path: str, values: Any, index: list[Any]) -> None:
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
    compute_us = result.compute_s[:n_u] * 1e6
    scalars("timing/compute_us", compute_us, ix_u)
    scalars("timing/budget_us", np.full(2, sc.Tc * 1e6), ix_span)
    scalars("solver/iterations", [d.iterations for d in diags], ix_u)
    scalars("solver/fallback", [0.0 if d.fallback is None else 1.0 for d in diags], ix_u)
    for path, st in style.series_styles(result).items():
        rec.log(
            path,
            rr.SeriesLines(
                colors=[st["colors"]],
                names=[st["names"]],
                widths=[st.get("widths", 1.5)],
                interpolation_mode=st.get("interpolation"),
            ),
            static=True,
        )
    _send_timing_plot(rec, rr, compute_us, sc.Tc * 1e6, t_u, ix_span)
    pred = predicted_outputs(result)
    predicts = pred is not None and n_u > 0
    key = style.key_text(nj, prediction=predicts)
    rec.log("key", rr.TextDocument(key, media_type=rr.MediaType.MARKDOWN), static=True)
    geom = arm_geometry(sc)
    pts = _send_arm(rec, rr, geom, q, q_ref, ix_x)
    if predicts:
        _send_prediction(rec, rr, geom, result, pred[:n_u], pts, t, q, q_ref, ix_u)


def _send_timing_plot(
    rec: rr.RecordingStream, rr: Any, compute_us: np.ndarray, budget_us: float, t_u: np.ndarray, ix_span: list
) -> None:
    """``timing/plot/``: the compute times as the view draws them (:mod:`bench.rerun.timing`)."""
    scale = compute_scale(compute_us, budget_us)
    w = scale.warmup
    unit = "log10 us" if scale.log else "us"
    steady = rr.Scalars.columns(scalars=scale.drawn(compute_us[w:]))
    rec.send_columns("timing/plot/compute", indexes=indexes(rr, t_u[w:], start=w), columns=steady)
    rec.log(
        "timing/plot/compute",
        rr.SeriesLines(
            colors=[style.COMPUTE_COLOR],
            names=[f"compute time per step [{unit}]"],
            widths=[1.5],
            aggregation_policy="MinMax",  # a pixel covering many steps shows their spread, spikes kept
        ),
        static=True,
    )
    budget = rr.Scalars.columns(scalars=scale.drawn(np.full(2, budget_us)))
    rec.send_columns("timing/plot/budget", indexes=ix_span, columns=budget)
    rec.log(
        "timing/plot/budget",
        rr.SeriesLines(colors=[style.LIMIT_COLOR], names=[f"budget Tc [{unit}]"], widths=[1.0]),
        static=True,
    )
    if w:
        warm = rr.Scalars.columns(scalars=scale.drawn(compute_us[:w]))
        rec.send_columns("timing/plot/warmup", indexes=indexes(rr, t_u[:w]), columns=warm)
        rec.log(
            "timing/plot/warmup",
            rr.SeriesPoints(
                colors=[style.WARMUP_COLOR],
                names=[f"warm-up steps, not in the scale [{unit}]"],
                markers=["Diamond"],
                marker_sizes=[6.0],
            ),
            static=True,
        )


def _send_prediction(
    rec: rr.RecordingStream,
    rr: Any,
    geom: ArmGeometry,
    result: RunResult,
    pred: np.ndarray,
    pts: np.ndarray,
    t: np.ndarray,
    q: np.ndarray,
    q_ref: np.ndarray,
    ix_u: list[Any],
) -> None:
    """The MPC prediction: at each sample, (t, q) over the horizon from the measured q(k), per joint."""
    sc = result.spec.scenario
    n_u, N, nj = pred.shape
    t_u = t[:n_u]
    rec.log("prediction", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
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
        strips = np.stack(
            [t_h, y, np.full_like(y, style.PREDICTION_DEPTH)], axis=-1
        )  # in front of the curves
        base = f"prediction/q{i + 1}"
        rec.log(
            f"{base}/horizon",
            rr.LineStrips3D.from_fields(colors=[style.PREDICTION_COLOR], radii=[style.PREDICTION_RADIUS]),
            static=True,
        )
        rec.send_columns(f"{base}/horizon", indexes=ix_u, columns=strips_column(strips))
        curve = np.stack([t, q[:, i], np.zeros_like(t)], axis=-1)
        ref_curve = np.stack([t, q_ref[:, i], np.full_like(t, -style.PREDICTION_DEPTH)], axis=-1)  # behind q
        rec.log(
            f"{base}/measured",
            rr.LineStrips3D([curve], colors=[style.joint_color(i)], radii=style.CURVE_RADIUS),
            static=True,
        )
        rec.log(
            f"{base}/reference",
            rr.LineStrips3D([ref_curve], colors=[style.ref_color(i)], radii=2 / 3 * style.CURVE_RADIUS),
            static=True,
        )
    positions, texts, colors = style.prediction_labels(t, q_ref)
    rec.log(
        "prediction/labels",
        rr.Points3D(positions, labels=texts, colors=colors, radii=0.0, show_labels=True),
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
    link_radius = style.LINK_RADIUS
    radii = r * (link_radius[0] + (link_radius[1] - link_radius[0]) * taper)  # [m]
    colors = [style.joint_color(j) if j >= 0 else style.BASE_COLOR for j in geom.segment_joint]
    rec.log(
        "arm/base",
        rr.Points3D([pts[0, geom.base]], radii=1.6 * r * link_radius[0], colors=[style.BASE_COLOR]),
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
            colors=[style.joint_color(j) for j in range(nj)] + [style.TIP_COLOR],
            # a joint on an earlier joint's anchor gets a smaller ball inside that one's (no z-fighting)
            radii=[(0.8 if shared else 1.15) * r * link_radius[0] for shared in geom.shared_anchor]
            + [r * link_radius[1]],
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
        rr.LineStrips3D.from_fields(colors=[(170, 170, 170, 120)], radii=[0.3 * r * link_radius[1]]),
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


def log_run(
    result: RunResult,
    rrd: str | Path | None = None,
    spawn: bool = False,
    recording: rr.RecordingStream | None = None,
    send_blueprint: bool = True,
) -> rr.RecordingStream:
    """Log one run as its own recording; save it to ``rrd`` and/or stream it to a new viewer.

    The recording has application id :func:`bench.rerun.sdk.app_id` (``eddm-bench`` for the
    EDDM), recording id ``result.spec.run_id()`` and the run label as its name; properties 'run',
    'config' (the resolved configuration, also as JSON text) and 'metrics' (ISE and the rest).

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
    rr = rerun_module()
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
        rr.spawn(port=port, connect=False, executable_path=viewer_executable())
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
