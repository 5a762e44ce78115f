"""Rerun logging of closed-loop runs: one recording per run, its blueprint, sweep files, the viewer.

All Rerun calls of the project live here (written against ``rerun-sdk`` 0.41; its API moves
between minor releases, so the dependency is pinned). A run is logged after it has finished, as
whole columns (``send_columns``), on two timelines: ``sim_time`` (duration, seconds) and ``step``
(the sample index k).

Entity paths (units in the series names)::

    arm/                       the arm in the vertical x-z plane (z up) [m]
        link1, link2           one line strip per sample (joint 1 to 2, joint 2 to the tip)
        joints                 joint 2 and the tip at each sample
        reference              the reference pose at each sample (faint)
        tip_path, tip_path_ref the whole measured and reference tip paths (static)
        predicted_tip          MPC: the tip path over the horizon, forward kinematics of y(k+p|k)
    position/q1, q1_ref, q2, q2_ref              joint positions and references [rad]
    error/e1, e2                                 e = q_ref - q [rad]
    torque/joint{1,2}/computed, applied          u(k) and the torque acting over the interval [N m]
    torque/joint{1,2}/u_max, u_min, disturbance  limits and the external torque [N m]
    timing/compute_us, budget_us                 controller time per step and the budget Tc [us]
    solver/iterations, fallback                  solver iterations, fallback used (0/1)
    prediction/q{1,2}/horizon                    MPC: (t, y(k+p|k)) for p = 0..N at each sample k
    prediction/q{1,2}/reference, measured        the whole q_ref(t) and q(t) in the same plane (static)

The MPC prediction is drawn as a line strip in a (time [s], q [rad]) plane shown by a 3D view
with y up and the camera facing the plane: scrubbing the time cursor shows the horizon predicted
at that sample over the measured and reference curves (zoom in: N Tc is 0.09 s). A time series
per horizon step cannot show "the prediction made at k" as one curve; a 2D view would draw q
downwards.

The arm's link 1 has the model's length ``l1 = g p3 / p5`` of the simulated set; link 2 is drawn
with the MJCF's visual length (``models.mjcf.DEFAULT_PAYLOAD_DISTANCE``, 0.168 m), since the
paper's lumped parameters do not fix it.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from models.errors import EddmError
from models.params import NOMINAL

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from bench.runner import RunResult

APP_ID = "eddm-bench"
"""Application id of every run recording (they share the default blueprint)."""
SWEEP_APP_ID = "eddm-bench-sweep"
"""Application id of a sweep file's overview recording (its own blueprint)."""
TIME = "sim_time"
"""Timeline of simulated time (duration) [s]."""
STEP = "step"
"""Timeline of the sample index k (sequence)."""

JOINT_COLORS = ((64, 115, 191), (217, 153, 51))
"""Joint 1 blue, joint 2 orange: the link materials of models/eddm.xml, used everywhere."""
REF_COLORS = ((150, 185, 235), (245, 205, 140))
"""References: the joint colours, lighter."""
APPLIED_COLORS = ((25, 55, 115), (140, 85, 15))
"""Applied torque: the joint colours, darker."""
LIMIT_COLOR = (200, 60, 60)
DISTURBANCE_COLOR = (150, 80, 180)
COMPUTE_COLOR = (70, 160, 90)
ITER_COLOR = (110, 110, 120)

ARM_RADIUS = (0.015, 0.011)  # [m] drawn link radii
PREDICTION_RADIUS = 0.004  # [s or rad] strip radius in the (t, q) plane


def _rerun() -> Any:
    """The rerun module, or an EddmError with the install hint."""
    try:
        import rerun
    except ImportError:  # pragma: no cover - rerun-sdk is a core dependency
        raise EddmError(
            "rerun: rerun-sdk is not installed; pip install -e . (it pins rerun-sdk 0.41)"
        ) from None
    return rerun


# -- geometry -----------------------------------------------------------------------------------
def link2_display_length() -> float:
    """Drawn length of link 2 [m]: the MJCF's visual link-2 length (not fixed by the paper)."""
    from models.mjcf import DEFAULT_PAYLOAD_DISTANCE

    return float(DEFAULT_PAYLOAD_DISTANCE)


def arm_points(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Base, joint 2 and tip positions in the x-z plane for joint angles q.

    q = (0, 0) hangs straight down (-z); a positive angle swings towards +x (models/eddm.xml).

    Parameters
    ----------
    q : joint angles [rad], (n, 2).
    l1, l2 : drawn link lengths [m].

    Returns
    -------
    (n, 3, 3) points [m]: base, joint 2, tip; each (x, y = 0, z).
    """
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    a1, a12 = q[:, 0], q[:, 0] + q[:, 1]
    pts = np.zeros((len(q), 3, 3))
    pts[:, 1, 0], pts[:, 1, 2] = l1 * np.sin(a1), -l1 * np.cos(a1)
    pts[:, 2, 0] = pts[:, 1, 0] + l2 * np.sin(a12)
    pts[:, 2, 2] = pts[:, 1, 2] - l2 * np.cos(a12)
    return pts


def predicted_outputs(result: RunResult) -> np.ndarray | None:
    """The MPC predictions y(k+p|k), p = 1..N, of every logged sample [rad], (n, N, 2), or None.

    Samples whose diagnostics carry no prediction (e.g. a fallback) are NaN.
    """
    preds = [d.predicted for d in result.diagnostics]
    shapes = {np.shape(p) for p in preds if p is not None}
    if not shapes:
        return None
    N = max(s[0] for s in shapes)
    out = np.full((len(preds), N, 2), np.nan)
    for k, p in enumerate(preds):
        if p is not None:
            p = np.asarray(p, dtype=float).reshape(-1, 2)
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
def _series_styles(result: RunResult) -> dict[str, dict[str, Any]]:
    """Static SeriesLines fields of every time-series entity."""
    step_after = "StepAfter"  # torques and flags hold over the sampling interval
    budget_us = result.spec.scenario.Tc * 1e6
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
    for j in (1, 2):
        c, rc, ac = JOINT_COLORS[j - 1], REF_COLORS[j - 1], APPLIED_COLORS[j - 1]
        u_max = NOMINAL.u_max[j - 1]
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
                "interpolation": step_after,
            },
        }
    return styles


def blueprint(result: RunResult | None = None, prediction: bool = True) -> rrb.Blueprint:
    """The layout of a run recording: arm and MPC prediction left, time series right.

    ``result`` frames the prediction view on the run's time span and references (a default
    2.5 s, 0..3 rad frame without it); ``prediction=False`` leaves the MPC view out.
    """
    rr = _rerun()
    import rerun.blueprint as rrb

    t_end, q_lo, q_hi = 2.5, 0.0, 3.0
    if result is not None:
        t_end = float(result.t[-1])
        finite = result.q_ref[np.all(np.isfinite(result.q_ref), axis=1)]
        if len(finite):
            q_lo, q_hi = float(finite.min()), float(finite.max())
    t_mid, q_mid = 0.5 * t_end, 0.5 * (q_lo + q_hi)
    span = max(t_end, q_hi - q_lo, 0.5)

    arm_view = rrb.Spatial3DView(
        origin="/arm",
        name="arm in the vertical x-z plane [m]",
        eye_controls=rrb.EyeControls3D(
            position=(0.0, -2.2, -0.1), look_target=(0.0, 0.0, -0.1), eye_up=(0, 0, 1)
        ),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.1, plane=rr.components.Plane3D.ZX),
    )
    left: list[Any] = [arm_view]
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
    right = rrb.Vertical(
        rrb.TimeSeriesView(origin="/position", name="joint positions q and references [rad]"),
        rrb.TimeSeriesView(origin="/error", name="tracking errors e = q_ref - q [rad]"),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="/torque/joint1", name="joint 1 torque [N m]"),
            rrb.TimeSeriesView(origin="/torque/joint2", name="joint 2 torque [N m]"),
        ),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="/timing", name="compute time per step vs budget Tc [us]"),
            rrb.TimeSeriesView(origin="/solver", name="solver iterations and fallbacks"),
        ),
        row_shares=[3, 2, 3, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 2][: len(left)]), right, column_shares=[2, 3]),
        rrb.TimePanel(timeline=TIME),
        collapse_panels=False,
    )


# -- logging ------------------------------------------------------------------------------------
def _indexes(rr: Any, t: np.ndarray) -> list[Any]:
    k = np.arange(len(t), dtype=np.int64)
    return [rr.TimeColumn(TIME, duration=np.asarray(t, dtype=float)), rr.TimeColumn(STEP, sequence=k)]


def send_run(rec: rr.RecordingStream, result: RunResult) -> None:
    """Log one finished run into ``rec`` as whole columns, with static styles (no blueprint).

    A failed run is logged up to its last finite state.
    """
    rr = _rerun()
    sc = result.spec.scenario
    finite = np.all(np.isfinite(result.x), axis=1)
    n_x = int(np.argmin(finite)) if not finite.all() else len(finite)  # states until the first non-finite
    n_u = min(len(result.diagnostics), max(n_x - 1, 0), len(result.u))  # samples with a torque
    t = np.asarray(result.t[:n_x], dtype=float)
    q, q_ref = result.x[:n_x, :2], result.q_ref[:n_x]
    t_u = t[:n_u]
    ix_x, ix_u = _indexes(rr, t), _indexes(rr, t_u)

    def scalars(path: str, values: np.ndarray, index: list[Any]) -> None:
        rec.send_columns(
            path, indexes=index, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
        )

    t_span = np.array([0.0, float(result.t[-1])])
    ix_span = [rr.TimeColumn(TIME, duration=t_span), rr.TimeColumn(STEP, sequence=[0, len(result.t) - 1])]
    diags = result.diagnostics[:n_u]
    for j in (1, 2):
        i = j - 1
        scalars(f"position/q{j}", q[:, i], ix_x)
        scalars(f"position/q{j}_ref", q_ref[:, i], ix_x)
        scalars(f"error/e{j}", q_ref[:, i] - q[:, i], ix_x)
        scalars(f"torque/joint{j}/computed", result.u[:n_u, i], ix_u)
        scalars(f"torque/joint{j}/applied", result.u_applied[:n_u, i], ix_u)
        scalars(f"torque/joint{j}/disturbance", result.tau_ext[:n_u, i], ix_u)
        u_max = NOMINAL.u_max[i]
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

    # The arm in the x-z plane.
    l1, l2 = sc.plant_params.l1, link2_display_length()
    pts, ref_pts = arm_points(q, l1, l2), arm_points(q_ref, l1, l2)
    rec.log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("arm/base", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.025, colors=[JOINT_COLORS[0]]), static=True)
    for j, path in ((0, "arm/link1"), (1, "arm/link2")):
        rec.log(
            path, rr.LineStrips3D.from_fields(colors=[JOINT_COLORS[j]], radii=[ARM_RADIUS[j]]), static=True
        )
        rec.send_columns(path, indexes=ix_x, columns=rr.LineStrips3D.columns(strips=pts[:, j : j + 2]))
    rec.log(
        "arm/joints",
        rr.Points3D.from_fields(colors=[JOINT_COLORS[1], (60, 60, 60)], radii=[0.02, 0.012]),
        static=True,
    )
    rec.send_columns(
        "arm/joints",
        indexes=ix_x,
        columns=rr.Points3D.columns(positions=pts[:, 1:].reshape(-1, 3)).partition(lengths=np.full(n_x, 2)),
    )
    rec.log(
        "arm/reference",
        rr.LineStrips3D.from_fields(colors=[(170, 170, 170, 120)], radii=[0.005]),
        static=True,
    )
    rec.send_columns("arm/reference", indexes=ix_x, columns=rr.LineStrips3D.columns(strips=ref_pts))
    rec.log("arm/tip_path", rr.LineStrips3D([pts[:, 2]], colors=[(90, 90, 90)], radii=0.002), static=True)
    rec.log(
        "arm/tip_path_ref",
        rr.LineStrips3D([ref_pts[:, 2]], colors=[(170, 170, 170)], radii=0.002),
        static=True,
    )

    # The MPC prediction: at each sample, (t, q) over the horizon from the measured q(k).
    pred = predicted_outputs(result)
    if pred is None or n_u == 0:
        return
    pred = pred[:n_u]
    rec.log("prediction", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    N = pred.shape[1]
    t_h = t_u[:, None] + np.arange(N + 1)[None, :] * sc.Tc  # (n_u, N+1) [s]
    tip = arm_points(pred.reshape(-1, 2), l1, l2)[:, 2].reshape(n_u, N, 3)
    rec.log(
        "arm/predicted_tip", rr.LineStrips3D.from_fields(colors=[(40, 170, 80)], radii=[0.004]), static=True
    )
    has = np.all(np.isfinite(pred), axis=(1, 2))  # samples without a prediction get no strip
    lengths = has.astype(np.int64)

    def strips_column(strips: np.ndarray) -> Any:
        return rr.LineStrips3D.columns(strips=strips[has]).partition(lengths=lengths)

    rec.send_columns(
        "arm/predicted_tip",
        indexes=ix_u,
        columns=strips_column(np.concatenate([pts[:n_u, 2:3], tip], axis=1)),
    )
    for j in (1, 2):
        i = j - 1
        y = np.concatenate([q[:n_u, i : i + 1], pred[:, :, i]], axis=1)  # (n_u, N+1)
        strips = np.stack([t_h, y, np.zeros_like(y)], axis=-1)
        base = f"prediction/q{j}"
        rec.log(
            f"{base}/horizon",
            rr.LineStrips3D.from_fields(colors=[JOINT_COLORS[i]], radii=[PREDICTION_RADIUS]),
            static=True,
        )
        rec.send_columns(f"{base}/horizon", indexes=ix_u, columns=strips_column(strips))
        curve = np.stack([t, q[:, i], np.zeros_like(t)], axis=-1)
        ref_curve = np.stack([t, q_ref[:, i], np.zeros_like(t)], axis=-1)
        rec.log(
            f"{base}/measured",
            rr.LineStrips3D([curve], colors=[APPLIED_COLORS[i]], radii=0.0015),
            static=True,
        )
        rec.log(
            f"{base}/reference",
            rr.LineStrips3D([ref_curve], colors=[REF_COLORS[i]], radii=0.0015),
            static=True,
        )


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

    The recording has application id ``eddm-bench``, recording id ``result.spec.run_id()`` and
    the run label as its name; properties 'run', 'config' (the resolved configuration, also as
    JSON text) and 'metrics' (ISE and the rest).

    Parameters
    ----------
    result : a finished run (a failed one is logged up to its last finite state).
    rrd : write the recording to this .rrd file (parent folders are created).
    spawn : start a Rerun viewer and stream the recording to it.
    recording : log into this stream instead of a new one (its sinks are kept unless ``rrd`` or
        ``spawn`` is given; it is flushed but not disconnected).
    send_blueprint : include the default blueprint (off for the second and later runs of a file).

    Returns
    -------
    The recording stream (already flushed; disconnected if this function created it).
    """
    rr = _rerun()
    own = recording is None
    rec = (
        recording if recording is not None else rr.RecordingStream(APP_ID, recording_id=result.spec.run_id())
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
    ``overlay/<quantity>/<run id>``, named by the label, so runs can be overlaid in one plot;
    the per-run recordings are flipped between in the viewer's recording list.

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
            rec.save(str(self._parts_dir / "overview.rrd"), default_blueprint=_overview_blueprint())
            self._overview = rec

    @property
    def runs(self) -> int:
        """How many runs have been added."""
        return len(self._parts)

    def add(self, result: RunResult) -> None:
        """Write one finished run as its own recording (and into the overview)."""
        if self._closed:
            raise EddmError(f"rrd: SweepRecorder for {self.path} is closed; make a new one")
        part = self._parts_dir / f"{len(self._parts):05d}-{result.spec.run_id()}.rrd"
        log_run(result, rrd=part, send_blueprint=not self._parts)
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
    finite = np.all(np.isfinite(result.x), axis=1)
    n_x = int(np.argmin(finite)) if not finite.all() else len(finite)
    n_u = min(len(result.diagnostics), max(n_x - 1, 0), len(result.u))
    q, q_ref = result.x[:n_x, :2], result.q_ref[:n_x]
    series = {}
    for j in (1, 2):
        series[f"q{j}"] = (q[:, j - 1], n_x, "Linear")
        series[f"e{j}"] = (q_ref[:, j - 1] - q[:, j - 1], n_x, "Linear")
        series[f"u{j}"] = (result.u[:n_u, j - 1], n_u, "StepAfter")
    for name, (values, n, interp) in series.items():
        path = f"overlay/{name}/{rid}"
        rec.log(path, rr.SeriesLines(names=[label], interpolation_mode=interp), static=True)
        rec.send_columns(path, indexes=_indexes(rr, result.t[:n]), columns=rr.Scalars.columns(scalars=values))


def _overview_blueprint() -> rrb.Blueprint:
    import rerun.blueprint as rrb

    def view(name: str, title: str) -> Any:
        return rrb.TimeSeriesView(origin=f"/overlay/{name}", name=title)

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(
                view("q1", "q1, all runs [rad]"),
                view("q2", "q2, all runs [rad]"),
                view("e1", "e1 = q1_ref - q1, all runs [rad]"),
                view("e2", "e2 = q2_ref - q2, all runs [rad]"),
                view("u1", "u1 computed, all runs [N m]"),
                view("u2", "u2 computed, all runs [N m]"),
                grid_columns=2,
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
