"""The closed-loop runner: sample-and-hold loop, delay, disturbances, recording and metrics."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import heapq
import json
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from bench import metrics
from bench.scenarios import Scenario
from controllers.base import Diagnostics, Reference
from controllers.registry import Context, find_name, make_config, make_controller, resolve_options
from models.errors import ConfigError  # noqa: F401 - re-exported for callers of the runner

if TYPE_CHECKING:
    from models.plants import Plant

MAX_VELOCITY = 200.0  # [rad/s] a state beyond this is taken as divergence

STATUSES = ("ok", "degraded", "unchecked", "unstable", "failed")
"""Run status classes, from best to worst:

- ``ok``: the run completed, every torque came from the controller's own law or first optimiser,
  and every tracking criterion below was checked and holds;
- ``degraded``: as ok, but some torques came from a fallback or a hold (counted in the reason);
- ``unchecked``: the run completed and no criterion of ``unstable`` fails, but the run ends less
  than ``SETTLE_TIME`` s after its last reference move, so the settling and saturation criteria
  could not be checked; the reason names the shortest ``t_end`` that would be checked
  (:func:`checked_t_end`). Never ok: a loop that does not track would pass unseen;
- ``unstable``: the run completed but the loop did not track: after settling (the last
  ``SETTLE_WINDOW`` s, when the last move ended at least ``SETTLE_TIME`` s before) some joint's
  |e| exceeds ``UNSTABLE_ERROR``, or an overshoot exceeds ``UNSTABLE_OVERSHOOT_PCT``, or a joint
  left its range by more than ``RANGE_MARGIN``, or the torques were saturated in at least
  ``SUSTAINED_SATURATION`` of the final window's samples;
- ``failed``: the run could not be completed (divergence |qd| > MAX_VELOCITY or a non-finite
  state, a controller or plant error, a non-finite ISE), with the reason.
"""
UNSTABLE_ERROR = 0.1  # [rad]
SETTLE_WINDOW = 0.25  # [s]
SETTLE_TIME = 0.5  # [s]
UNSTABLE_OVERSHOOT_PCT = 100.0  # [%]
RANGE_MARGIN = 0.02  # [rad]
SUSTAINED_SATURATION = 0.9


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run: an algorithm with its options in a scenario."""

    algo: str
    scenario: Scenario = field(default_factory=Scenario)
    options: tuple[tuple[str, Any], ...] = ()
    """Controller options as sorted (name, value) pairs; missing ones take the defaults."""

    @staticmethod
    def make(algo: str, scenario: Scenario, **options: Any) -> RunSpec:
        """A spec from keyword options (an option left out takes its default); ``algo`` in any case."""
        opts = tuple(sorted((k, _frozen(v)) for k, v in options.items()))
        return RunSpec(find_name(algo) or algo, scenario, opts)

    def context(self) -> Context:
        """What the controller's per-scenario defaults depend on."""
        sc = self.scenario
        reference = sc.reference(np.arange(sc.n_samples + 1) * sc.Tc)
        return Context(sc.Tc, sc.ref, sc.delay, sc.robot_obj.controller_model(), sc.robot, tuple(sc.levels[0]), reference)

    def controller_options(self) -> dict[str, Any]:
        """Options with the entry's per-scenario defaults filled in (e.g. N by Tc, T_ref for steps)."""
        return resolve_options(self.algo, self.context(), dict(self.options))

    def resolved(self) -> dict[str, Any]:
        """The fully resolved configuration (validated), as plain JSON-able values (computed once)."""
        return json.loads(_resolved_text(self))

    def run_id(self) -> str:
        """A stable hash of the resolved configuration (computed once per spec)."""
        return _run_id(self)

    def label(self) -> str:
        """A readable description, e.g. 'mpc-npln Nu=2 | cubic Cf+Zu Tc=0.005 delay=0 plant=mujoco'."""
        opts = " ".join(f"{k}={_fmt(v)}" for k, v in self.options)
        return f"{self.algo}{' ' + opts if opts else ''} | {self.scenario.label()}"


def _frozen(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return tuple(_frozen(a) for a in v)
    return v


@functools.lru_cache(maxsize=1 << 16)
def _resolved_text(spec: RunSpec) -> str:
    cfg = make_config(spec.algo, spec.controller_options())
    scen = dataclasses.asdict(spec.scenario)
    return json.dumps(_plain({"algo": spec.algo, "scenario": scen, "controller": dataclasses.asdict(cfg)}), sort_keys=True)


@functools.lru_cache(maxsize=1 << 16)
def _run_id(spec: RunSpec) -> str:
    return hashlib.sha256(_resolved_text(spec).encode()).hexdigest()[:12]


def _fmt(v: Any) -> str:
    if isinstance(v, (tuple, list)):
        return ",".join(_fmt(a) for a in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


@dataclass
class RunResult:
    """Everything one run recorded: trajectories (time first), diagnostics, metrics, status."""

    spec: RunSpec
    t: np.ndarray
    """Sample times k Tc, k = 0..Nsym [s], (Nsym+1,)."""
    x: np.ndarray
    """Measured states [q1, q2, qd1, qd2] at the samples, (Nsym+1, 4)."""
    q_ref: np.ndarray
    """Position references at the samples [rad], (Nsym+1, 2)."""
    u: np.ndarray
    """Torque computed at each sample [N m], (Nsym, 2)."""
    u_applied: np.ndarray
    """Torque acting over [k Tc, (k+1) Tc) [N m], (Nsym, 2)."""
    tau_ext: np.ndarray
    """External disturbance torque over [k Tc, (k+1) Tc) [N m], (Nsym, 2)."""
    compute_s: np.ndarray
    """Wall time of each controller step [s], (Nsym,)."""
    diagnostics: list[Diagnostics]
    apply_substep: np.ndarray | None = None
    """Real-time modes: plant substeps of Tp after k Tc at which u(k) started to act, (Nsym,); -1 if it
    never acted (a later torque overtook it, or the run ended first); None for the fixed delay."""
    status: str = "ok"
    """One of :data:`STATUSES` ('ok' or 'failed' until the run is classified)."""
    reason: str = ""
    """Why the run is not ok (empty for ok)."""
    metrics: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.u.shape[1]

    @property
    def q(self) -> np.ndarray:
        """Joint positions at the samples [rad], (Nsym+1, n)."""
        return self.x[:, : self.u.shape[1]]


MeasureFn = Callable[[np.ndarray], np.ndarray]
"""What the controller measures of the plant's true state [q; qd] (2n,) -> (2n,)."""
ActedFn = Callable[[], tuple[np.ndarray, np.ndarray]]
"""The torque [N m] (n,) and the external torque [N m] (n,) that acted over the interval just simulated."""


def run(
    spec: RunSpec,
    *,
    plant: Plant | None = None,
    measure: MeasureFn | None = None,
    acted: ActedFn | None = None,
) -> RunResult:
    """Simulate one closed loop (ASSUMPTIONS.md §4 timing) and compute its metrics.

    At sample k the plant state x(k) is measured and the controller computes u(k); with a delay
    of d samples the torque acting over [k Tc, (k+1) Tc) is u(k - d) (zero before the start).
    The plant integrates n = Tc / Tp substeps per sample. A non-finite or absurd state ends the
    run as failed with the reason; what was simulated until then is kept.

    The keyword hooks put something between the controller and the plant (the robustness
    studies, :func:`bench.study.loop.perturbed_run`); without them the run is the plain loop:

    - ``plant``: simulate this plant instead of the robot's own (``robot.make_plant``); it is reset
      to the start state here. ``result.x`` records its (true) states.
    - ``measure(x)``: what the controller is given instead of the true state ``x``.
    - ``acted()``: called after each control interval, the torque and the external torque that
      really acted over it, recorded as ``u_applied`` and ``tau_ext`` instead of what the loop sent
      (e.g. the mean torque behind an actuator lag).
    """
    from models.plants import all_finite, substeps  # MuJoCo is imported on the first run, not with the runner

    wall0 = time.perf_counter()
    sc = spec.scenario
    robot = sc.robot_obj
    nj = robot.n
    n_sub = substeps(sc.Tc, sc.Tp)
    ctx = spec.context()
    controller = make_controller(spec.algo, sc.Tc, spec.controller_options(), ctx.robot)
    if plant is None:
        plant = robot.make_plant(sc.plant_spec())
    n = sc.n_samples
    H = int(controller.horizon)
    t_ref = np.arange(n + H + 1) * sc.Tc
    q_r, qd_r, qdd_r = sc.reference(t_ref)
    x0 = np.concatenate([q_r[0], np.zeros(nj)])
    plant.reset(x0[:nj], x0[nj:])
    controller.reset(x0, np.zeros(nj))

    xs = np.full((n + 1, 2 * nj), np.nan)
    us = np.full((n, nj), np.nan)
    ua = np.full((n, nj), np.nan)
    te = np.zeros((n, nj))
    cs = np.full(n, np.nan)
    diags: list[Diagnostics] = []
    pending: deque[np.ndarray] = deque(np.zeros(nj) for _ in range(sc.delay))
    realtime = sc.delay_source != "fixed"
    if realtime:  # each torque acts from its own substep: a time-ordered queue of (substep, k, u)
        from bench.scenarios import compute_substeps, read_delay_trace

        trace = read_delay_trace(sc.delay_trace) if sc.delay_source == "trace" else None
        events: list[tuple[int, int, np.ndarray]] = []
        u_act, k_act = np.zeros(nj), -1
        applied = np.full(n, -1, dtype=np.int64)
    status, reason = "ok", ""
    perf = time.perf_counter
    external = sc.external_torque if sc.has_external_torque else None
    k_done = 0
    for k in range(n + 1):
        x = plant.state
        xs[k] = x
        if not _in_bounds(x, nj):
            status, reason = (
                "failed",
                f"diverged at t = {k * sc.Tc:.4f} s: state {np.array2string(x, precision=3)}",
            )
            break
        if k == n:
            k_done = n
            break
        ref = Reference(q_r[k : k + H + 1], qd_r[k : k + H + 1], qdd_r[k : k + H + 1])
        y = x if measure is None else measure(x)
        t0 = perf()
        try:
            res = controller.step(y, ref)
        except Exception as exc:  # a controller bug must not take the sweep down
            status, reason = (
                "failed",
                f"controller error at t = {k * sc.Tc:.4f} s: {type(exc).__name__}: {exc}",
            )
            break
        cs[k] = perf() - t0
        u = np.asarray(res.u, dtype=float)
        if u.shape != (nj,) or not all_finite(u):
            status, reason = "failed", f"non-finite torque or wrong shape {u.shape} at t = {k * sc.Tc:.4f} s"
            break
        us[k] = u
        diags.append(res.diagnostics)
        if sc.delay:
            pending.append(u)
            u_now = pending.popleft()
        else:
            u_now = u
        ua[k] = u_now
        if external is None:
            tau_ext = None  # te[k] stays zero
        else:
            tau = external(k * sc.Tc)
            te[k] = tau
            tau_ext = tau if any(tau.tolist()) else None  # None: no external torque (cheaper than tau.any())
        try:
            if realtime:
                c_us = trace[k] if trace is not None else cs[k] * 1e6
                heapq.heappush(events, (k * n_sub + compute_substeps(c_us, sc.compute_scale, sc.Tp), k, u))
                t_sub, end = k * n_sub, (k + 1) * n_sub
                while t_sub < end:
                    while events and events[0][0] <= t_sub:
                        at, j, uj = heapq.heappop(events)
                        if j > k_act:  # a torque overtaken by a later one never acts
                            u_act, k_act = uj, j
                            applied[j] = at - j * n_sub
                    nxt = min(end, events[0][0]) if events else end
                    plant.step(u_act, nxt - t_sub, tau_ext)
                    t_sub = nxt
                ua[k] = u_act
            else:
                plant.step(u_now, n_sub, tau_ext)
        except Exception as exc:  # e.g. MuJoCo's numerical blow-up: the run failed, the sweep goes on
            status, reason = "failed", f"plant error at t = {k * sc.Tc:.4f} s: {exc}"
            k_done = k + 1
            xs[k + 1] = np.nan
            break
        if acted is not None:
            ua[k], te[k] = acted()
        k_done = k + 1

    result = RunResult(
        spec=spec,
        t=np.arange(n + 1) * sc.Tc,
        x=xs,
        q_ref=q_r[: n + 1],
        u=us,
        u_applied=ua,
        tau_ext=te,
        compute_s=cs,
        diagnostics=diags,
        status=status,
        reason=reason,
        apply_substep=applied if realtime else None,
    )
    result.metrics = compute_metrics(result, k_done)
    if result.status == "ok":
        result.status, result.reason = classify(result)
    result.wall_s = time.perf_counter() - wall0
    return result


def _in_bounds(x: np.ndarray, nj: int) -> bool:
    """Whether the state [q; qd] is finite with every |qd| <= MAX_VELOCITY (else the run diverged)."""
    values = x.tolist()
    return all(map(math.isfinite, values)) and max(map(abs, values[nj:]), default=0.0) <= MAX_VELOCITY


def classify(result: RunResult) -> tuple[str, str]:
    """The status class of a completed run (see :data:`STATUSES`) and its reason."""
    sc = result.spec.scenario
    m = result.metrics
    if not math.isfinite(m["ise"]):
        return "failed", f"ISE is not finite ({m['ise']!r})"
    n = len(result.u)
    robot = sc.robot_obj
    problems: list[str] = []
    window = max(1, int(round(min(SETTLE_WINDOW, 0.1 * sc.t_end) / sc.Tc)))
    settled = is_checked(sc)
    if settled:
        e = np.abs(result.q_ref[-window:] - result.q[-window:])
        worst = float(e.max())
        if worst > UNSTABLE_ERROR:
            j = int(np.unravel_index(np.argmax(e), e.shape)[1])
            problems.append(f"|e| {worst:.3g} rad on joint {j + 1} after settling (bound {UNSTABLE_ERROR:g} rad)")
    if m["overshoot_pct"] > UNSTABLE_OVERSHOOT_PCT:
        problems.append(f"overshoot {m['overshoot_pct']:.0f} % (bound {UNSTABLE_OVERSHOOT_PCT:g} %)")
    q = result.q
    below = q < robot.q_min - RANGE_MARGIN
    above = q > robot.q_max + RANGE_MARGIN
    if below.any() or above.any():
        j = int(np.argmax((below | above).any(axis=0)))
        problems.append(f"joint {j + 1} left its range [{robot.q_min[j]:.3g}, {robot.q_max[j]:.3g}] rad")
    sat = np.abs(result.u[-window:]) >= robot.u_max - 1e-9
    if n and settled and sat.any(axis=1).mean() >= SUSTAINED_SATURATION:
        problems.append(f"torques saturated in {sat.any(axis=1).mean() * 100:.0f} % of the final {window} samples")
    if problems:
        return "unstable", "; ".join(problems)
    degraded = [d for d in result.diagnostics if d.degraded]
    fallback = ""
    if degraded:
        holds = sum(1 for d in degraded if d.status == "hold")
        fallback = (
            f"{len(degraded)} of {n} torques from a fallback ({holds} held u(k-1)); first: {degraded[0].fallback}"
        )
    if not settled:
        return "unchecked", unchecked_reason(sc) + (f"; {fallback}" if fallback else "")
    if degraded:
        return "degraded", fallback
    return "ok", ""


def last_move_end(sc: Scenario) -> float:
    """When the reference's last move ends [s]: the last change (plus t_move if cubic), 0 without one."""
    if not sc.t_changes:
        return 0.0
    return sc.t_changes[-1] + (sc.t_move if sc.ref == "cubic" else 0.0)


def is_checked(sc: Scenario) -> bool:
    """Whether a run of ``sc`` lasts ``SETTLE_TIME`` after its last move, so that every criterion of
    :data:`STATUSES` applies (a rounding of 1e-9 s is allowed: 1.4 - 0.9 is 0.49999999999999994)."""
    return sc.t_end - last_move_end(sc) >= SETTLE_TIME - 1e-9


def checked_t_end(sc: Scenario) -> float:
    """The shortest t_end [s], a whole number of samples, for which a run of ``sc`` is checked."""
    samples = math.ceil((last_move_end(sc) + SETTLE_TIME) / sc.Tc - 1e-9)
    return samples * sc.Tc


def unchecked_reason(sc: Scenario) -> str:
    """Why a run of ``sc`` is 'unchecked', naming the shortest t_end that would be checked."""
    end = last_move_end(sc)
    if not sc.t_changes:
        when = f"the run is shorter than {SETTLE_TIME:g} s (t_end = {sc.t_end:g} s)"
    elif end >= sc.t_end:
        when = f"the last reference move ends at {end:g} s, after t_end = {sc.t_end:g} s"
    else:
        when = (
            f"the last reference move ends at {end:g} s, less than {SETTLE_TIME:g} s before "
            f"t_end = {sc.t_end:g} s"
        )
    return f"settling and saturation not checked: {when}; t_end >= {checked_t_end(sc):.10g} s is checked"


def compute_metrics(result: RunResult, k_done: int) -> dict[str, Any]:
    """Metrics of a run; for a failed run ISE is NaN and the rest cover what was simulated."""
    sc = result.spec.scenario
    ok = result.status != "failed"
    q, q_ref = result.q[: k_done + 1], result.q_ref[: k_done + 1]
    nj = q.shape[1]
    total, per_joint = metrics.ise(q, q_ref, sc.Tc) if ok else (math.nan, np.full(nj, math.nan))
    e = np.abs(q_ref - q)
    u = result.u[:k_done]
    kappa = metrics.overshoot(result.t[: k_done + 1], q, sc.levels, sc.t_changes, min_step=1e-9) if ok else []
    kappa_main = [r["kappa_pct"] for r in kappa if abs(r["move_rad"]) >= metrics.OVERSHOOT_MIN_MOVE]
    fallbacks = sum(1 for d in result.diagnostics if d.degraded)
    notes = sum(1 for d in result.diagnostics if d.fallback and not d.degraded)
    iters = [d.iterations for d in result.diagnostics]
    return {
        "ise": total,
        "ise_per_joint": [float(v) for v in per_joint],
        "overshoot_pct": max(kappa_main, default=0.0) if ok else math.nan,
        "overshoot": kappa,
        "max_abs_error": [float(v) for v in np.nanmax(e, axis=0)] if len(e) else [math.nan] * nj,
        "saturation_fraction": metrics.saturation_fraction(u, sc.robot_obj.u_max),
        "control_tv": [float(v) for v in metrics.total_variation(u)],
        "compute_us": metrics.timing(result.compute_s[:k_done], sc.Tc),
        "fallbacks": fallbacks,
        "solver_notes": notes,
        "iterations_mean": float(np.mean(iters)) if iters else 0.0,
        "samples": k_done,
        "deterministic": sc.deterministic,
    }


MEMORY_CAP_ENV = "EDDM_MAX_MEMORY_GB"
"""Environment variable of the per-run memory cap [GB] (``--max-memory`` sets it for one command)."""
DEFAULT_MEMORY_CAP_GB = 4.0
"""Default per-run memory cap [GB, 1e9 bytes]: a run estimated above it is refused before it starts."""
BASE_MEMORY = 500e6  # [bytes]
"""A worker's interpreter, numpy, MuJoCo and the compiled kernels (measured peaks 220-250 MB, up to
450 MB in a process that compiles the kernels)."""
SAMPLE_MEMORY = 512  # [bytes]
"""What the loop records per sample: states, torques, timings, one Diagnostics (CTC-PID measured 390 B)."""
PREDICTIVE_SAMPLE_MEMORY = 2048  # [bytes]
"""Per sample for a controller with a horizon, plus 16 N n for its predicted outputs (MPC-NPLa
N = 18: 2.0 KB measured, N = 180: 3.6 KB, at Tc = 1e-4 s over 30 s)."""


def memory_cap() -> float:
    """The per-run memory cap [bytes]: ``EDDM_MAX_MEMORY_GB`` [GB] if set, else DEFAULT_MEMORY_CAP_GB."""
    import os

    text = os.environ.get(MEMORY_CAP_ENV, "").strip()
    if not text:
        return DEFAULT_MEMORY_CAP_GB * 1e9
    try:
        gb = float(text)
    except ValueError:
        gb = math.nan
    if not (math.isfinite(gb) and gb > 0):
        raise ConfigError(f"{MEMORY_CAP_ENV}: must be a number of GB > 0, got {text!r}")
    return gb * 1e9


def estimate_memory(spec: RunSpec) -> float:
    """An upper estimate of a run's peak memory [bytes]: the process, the controller's arrays
    (its config's ``memory_bytes(n)``, if it has one) and what the loop records per sample."""
    sc = spec.scenario
    cfg = make_config(spec.algo, spec.controller_options())
    n = sc.n_joints
    ctl = getattr(cfg, "memory_bytes", None)
    controller = float(ctl(n)) if callable(ctl) else 0.0
    horizon = getattr(cfg, "N", 0)
    per_sample = SAMPLE_MEMORY + (PREDICTIVE_SAMPLE_MEMORY + 16 * horizon * n if horizon else 0)
    return BASE_MEMORY + controller + (sc.n_samples + horizon + 1) * per_sample


def check_memory(spec: RunSpec, cap: float | None = None) -> None:
    """A ConfigError if the run's estimated memory exceeds ``cap`` [bytes] (default :func:`memory_cap`)."""
    cap = memory_cap() if cap is None else cap
    need = estimate_memory(spec)
    if need > cap:
        cfg = spec.resolved()["controller"]
        sizes = ", ".join(f"{k}={cfg[k]}" for k in ("N", "Nu") if k in cfg)
        raise ConfigError(
            f"memory: the run would need about {need / 1e9:.3g} GB ({sizes + ', ' if sizes else ''}"
            f"{spec.scenario.n_samples:,} samples), more than the cap of {cap / 1e9:.3g} GB; make it smaller "
            f"or raise the cap with --max-memory GB (or {MEMORY_CAP_ENV})"
        )


def validate(spec: RunSpec) -> None:
    """Check a spec fully without running it (raises ConfigError), its memory estimate included."""
    from models.plants import substeps

    substeps(spec.scenario.Tc, spec.scenario.Tp)
    spec.resolved()
    check_memory(spec)
