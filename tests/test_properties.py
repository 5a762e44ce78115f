"""Random valid runs on the EDDM: no exception, torques within limits, the status their trajectory implies.

Hypothesis draws one of the paper's five algorithms, a reference, a disturbance, a sampling
period (a multiple of Tp = 1e-4 s in [0.002, 0.01] s), a delay of 0-2 samples, Nu 1-3 and a
short run (0.3-0.9 s, a whole number of samples of each period) with one reference change;
:func:`bench.runner.run` must return, every computed torque must be finite and within the
limits, and the status must agree with what was recorded (see :data:`bench.runner.STATUSES`):
in particular a run too short to be checked is never ok.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from bench import runner
from bench.runner import STATUSES, RunSpec, run
from bench.scenarios import Scenario
from controllers.registry import ALGORITHMS

MPC = ("mpc-no", "mpc-npln", "mpc-npla")
TCS = (0.002, 0.0025, 0.004, 0.005, 0.0075, 0.01)  # [s], multiples of Tp = 1e-4 s
TARGETS = ((0.5, 0.5), (1.13, 1.10), (-0.5, 1.0), (0.2, -0.8))  # [rad]
T_CHANGE = 0.05  # [s]


@st.composite
def specs(draw: st.DrawFn) -> RunSpec:
    algo = draw(st.sampled_from(ALGORITHMS))
    ref = draw(st.sampled_from(("cubic", "step")))
    dist = draw(st.sampled_from(("Cf", "Cf+Zu", "Cf+P1", "payload:0.5", "payload:2")))
    Tc = draw(st.sampled_from(TCS))
    t_end = draw(st.sampled_from((0.3, 0.6, 0.9)))  # [s] whole samples of every TCS; 0.9 is checked
    scen = Scenario(
        ref=ref,
        dist=dist,
        Tc=Tc,
        delay=draw(st.integers(0, 2)),
        levels=((0.0, 0.0), draw(st.sampled_from(TARGETS))),
        t_changes=(T_CHANGE,),
        t_move=draw(st.sampled_from((0.05, 0.1, 0.2))),
        t_end=t_end,
        **({"zu_time": draw(st.sampled_from((0.1, 0.25)))} if "Zu" in dist else {}),
    )
    options = {"Nu": draw(st.integers(1, 3))} if algo in MPC else {}
    return RunSpec.make(algo, scen, **options)


def _settles(sc: Scenario) -> bool:
    """Whether the after-settling error criterion of the status applies to this scenario."""
    last_move_end = sc.t_changes[-1] + (sc.t_move if sc.ref == "cubic" else 0.0)
    return sc.t_end - last_move_end >= runner.SETTLE_TIME - 1e-9  # the stated rounding allowance


def _unstable_criteria(result: runner.RunResult) -> list[str]:
    """The stated criteria of 'unstable' that the recorded trajectory meets, recomputed from the arrays."""
    sc = result.spec.scenario
    robot = sc.robot_obj
    window = max(1, int(round(min(runner.SETTLE_WINDOW, 0.1 * sc.t_end) / sc.Tc)))
    out = []
    if _settles(sc) and np.abs(result.q_ref[-window:] - result.q[-window:]).max() > runner.UNSTABLE_ERROR:
        out.append("error after settling")
    if result.metrics["overshoot_pct"] > runner.UNSTABLE_OVERSHOOT_PCT:
        out.append("overshoot")
    margin = runner.RANGE_MARGIN
    if np.any(result.q < robot.q_min - margin) or np.any(result.q > robot.q_max + margin):
        out.append("out of range")
    saturated = (np.abs(result.u[-window:]) >= robot.u_max - 1e-9).any(axis=1)
    if _settles(sc) and saturated.mean() >= runner.SUSTAINED_SATURATION:
        out.append("sustained saturation")
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=specs())
def test_random_valid_runs_are_consistent(spec):
    """No exception escapes run(); torques are finite and within limits; the status matches the trajectory."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run(spec)
    sc = spec.scenario
    m = result.metrics
    assert result.status in STATUSES
    event(f"status {result.status}")
    k = len(result.diagnostics)
    u = result.u[:k]
    assert np.all(np.isfinite(u)), "a computed torque is not finite"
    assert np.all(np.abs(u) <= sc.robot_obj.u_max + 1e-9), "a computed torque exceeds its limit"
    assert np.all(np.isfinite(result.u_applied[:k]))

    failed = result.status == "failed"
    assert failed == (not math.isfinite(m["ise"])), (result.status, m["ise"], result.reason)
    assert (result.status == "ok") == (result.reason == ""), (result.status, result.reason)
    if not failed:
        assert m["samples"] == sc.n_samples == k
        assert np.all(np.isfinite(result.x))
    if result.status == "degraded":
        assert m["fallbacks"] > 0 and any(d.degraded for d in result.diagnostics)
    if not failed:
        broken = _unstable_criteria(result)
        assert (result.status == "unstable") == bool(broken), (result.status, result.reason, broken)
    if result.status == "ok":
        assert m["fallbacks"] == 0 and not any(d.degraded for d in result.diagnostics)
    if not failed and not broken:
        assert (result.status == "unchecked") == (not _settles(sc)), (result.status, result.reason)
    if result.status in ("ok", "degraded"):
        assert _settles(sc), "a run too short to be checked must not be ok"
