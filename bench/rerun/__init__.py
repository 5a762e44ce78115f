"""Rerun recordings of closed-loop runs of any arm: a recording per run, its layout, sweep files, the viewer.

All Rerun calls of the project live in this package (written against ``rerun-sdk`` 0.41; its
API moves between minor releases, so the dependency is pinned); importing it does not import
rerun. One module per job:

- :mod:`~bench.rerun.sdk`: the one import point of rerun-sdk, application ids, timelines;
- :mod:`~bench.rerun.style`: colours, series names, the colour keys of the titles and the key strip;
- :mod:`~bench.rerun.timing`: the compute-time view's scale (warm-up set apart, log10 when needed);
- :mod:`~bench.rerun.layout`: the layouts of a run recording and of a sweep's overview;
- :mod:`~bench.rerun.recording`: one run as a recording (:func:`log_run`);
- :mod:`~bench.rerun.sweep`: every run of a sweep in one file (:class:`SweepRecorder`);
- :mod:`~bench.rerun.viewer`: the viewer on a file (:func:`view`) and screenshots (:func:`screenshot`).

The arm's kinematic chain comes from its MJCF: :mod:`models.geometry`.

Entity paths of a run recording, for an arm of n joints, j = 1..n (units in the series names)::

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
    timing/plot/compute, warmup, budget          the same as the compute view draws them: steady
                                                 samples, warm-up samples, budget [us or log10 us]
    solver/iterations, fallback                  solver iterations, fallback used (0/1)
    prediction/q{j}/horizon                      MPC: (t, y(k+p|k)) for p = 0..N at each sample k
    prediction/q{j}/reference, measured          the whole q_ref(t) and q(t) in the same plane (static)
    prediction/labels                            the joints' names at the ends of their curves (static)
    key                                          the colour key (markdown, static)

The MPC prediction is drawn as a line strip in a (time [s], q [rad]) plane shown by a 3D view
with y up and the camera facing the plane: scrubbing the time cursor shows the horizon predicted
at that sample over the measured and reference curves (zoom in: N Tc is 0.09 s). A time series
per horizon step cannot show "the prediction made at k" as one curve; a 2D view would draw q
downwards.

Recordings of the EDDM have application id ``eddm-bench``; those of another arm
``eddm-bench-<arm>`` (a blueprint is per application id, and it depends on the number of joints
and on the arm's size).
"""

from bench.rerun.layout import blueprint
from bench.rerun.recording import arm_geometry, log_run, predicted_outputs, send_properties, send_run
from bench.rerun.sdk import APP_ID, STEP, SWEEP_APP_ID, TIME, app_id
from bench.rerun.sweep import SweepRecorder, merge_rrd
from bench.rerun.viewer import ViewerError, screenshot, view

__all__ = [
    "APP_ID",
    "STEP",
    "SWEEP_APP_ID",
    "TIME",
    "SweepRecorder",
    "ViewerError",
    "app_id",
    "arm_geometry",
    "blueprint",
    "log_run",
    "merge_rrd",
    "predicted_outputs",
    "screenshot",
    "send_properties",
    "send_run",
    "view",
]
