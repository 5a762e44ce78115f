"""The closed-loop runner: sample-and-hold loop, delay, disturbances, recording and metrics."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench import metrics
from bench.scenarios import Scenario, default_horizon
from controllers.base import Diagnostics, Reference
from controllers.registry import MPC_ALGORITHMS, make_config, make_controller
from models.errors import ConfigError
from models.params import NOMINAL

MAX_VELOCITY = 200.0  # [rad/s] a state beyond this is taken as divergence


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run: an algorithm with its options in a scenario."""

    algo: str
    scenario: Scenario = field(default_factory=Scenario)
    options: tuple[tuple[str, Any], ...] = ()
    """Controller options as sorted (name, value) pairs; missing ones take the defaults."""

    @staticmethod
    def make(algo: str, scenario: Scenario, **options: Any) -> RunSpec:
        """A spec from keyword options (an option left out takes its default)."""
        opts = tuple(sorted(options.items()))
        return RunSpec(algo, scenario, opts)

    def controller_options(self) -> dict[str, Any]:
        """Options with the harness defaults filled in (N by Tc, T_ref for steps, delay-aware MPC)."""
        opts = dict(self.options)
        if self.algo in MPC_ALGORITHMS:
            opts.setdefault("N", default_horizon(self.scenario.Tc))
            if self.scenario.ref == "step":
                opts.setdefault("t_ref", 0.95)
            aware = opts.pop("delay_aware", True)
            opts.setdefault("delay", self.scenario.delay if aware else 0)
        return opts

    def resolved(self) -> dict[str, Any]:
        """The fully resolved configuration (validated), as plain JSON-able values."""
        cfg = make_config(self.algo, self.controller_options())
        scen = dataclasses.asdict(self.scenario)
        return _plain({"algo": self.algo, "scenario": scen, "controller": dataclasses.asdict(cfg)})

    def run_id(self) -> str:
        """A stable hash of the resolved configuration."""
        text = json.dumps(self.resolved(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def label(self) -> str:
        """A readable description, e.g. 'mpc-npln Nu=2 | cubic Cf+Zu Tc=0.005 delay=0 plant=mujoco'."""
        opts = " ".join(f"{k}={_fmt(v)}" for k, v in self.options)
        return f"{self.algo}{' ' + opts if opts else ''} | {self.scenario.label()}"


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
    status: str = "ok"
    """'ok' or 'failed'."""
    reason: str = ""
    """Why a failed run failed."""
    metrics: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def q(self) -> np.ndarray:
        """Joint positions at the samples [rad], (Nsym+1, 2)."""
        return self.x[:, :2]


def run(spec: RunSpec) -> RunResult:
    """Simulate one closed loop (ASSUMPTIONS.md §4 timing) and compute its metrics.

    At sample k the plant state x(k) is measured and the controller computes u(k); with a delay
    of d samples the torque acting over [k Tc, (k+1) Tc) is u(k - d) (zero before the start).
    The plant integrates n = Tc / Tp substeps per sample. A non-finite or absurd state ends the
    run as failed with the reason; what was simulated until then is kept.
    """
    from models.plants import make_plant, substeps

    wall0 = time.perf_counter()
    sc = spec.scenario
    n_sub = substeps(sc.Tc, sc.Tp)
    controller = make_controller(spec.algo, sc.Tc, spec.controller_options(), NOMINAL)
    plant = make_plant(sc.plant, sc.plant_params, payload=sc.payload, Tp=sc.Tp)
    n = sc.n_samples
    H = int(controller.horizon)
    t_ref = np.arange(n + H + 1) * sc.Tc
    q_r, qd_r, qdd_r = sc.reference(t_ref)
    x0 = np.array([q_r[0, 0], q_r[0, 1], 0.0, 0.0])
    plant.reset(x0[:2], x0[2:])
    controller.reset(x0, np.zeros(2))

    xs = np.full((n + 1, 4), np.nan)
    us = np.full((n, 2), np.nan)
    ua = np.full((n, 2), np.nan)
    te = np.zeros((n, 2))
    cs = np.full(n, np.nan)
    diags: list[Diagnostics] = []
    pending: deque[np.ndarray] = deque(np.zeros(2) for _ in range(sc.delay))
    status, reason = "ok", ""
    perf = time.perf_counter
    k_done = 0
    for k in range(n + 1):
        x = plant.state
        xs[k] = x
        if not np.all(np.isfinite(x)) or abs(x[2]) > MAX_VELOCITY or abs(x[3]) > MAX_VELOCITY:
            status, reason = (
                "failed",
                f"diverged at t = {k * sc.Tc:.4f} s: state {np.array2string(x, precision=3)}",
            )
            break
        if k == n:
            k_done = n
            break
        ref = Reference(q_r[k : k + H + 1], qd_r[k : k + H + 1], qdd_r[k : k + H + 1])
        t0 = perf()
        try:
            res = controller.step(x, ref)
        except Exception as exc:  # a controller bug must not take the sweep down
            status, reason = (
                "failed",
                f"controller error at t = {k * sc.Tc:.4f} s: {type(exc).__name__}: {exc}",
            )
            break
        cs[k] = perf() - t0
        u = np.asarray(res.u, dtype=float)
        if not np.all(np.isfinite(u)):
            status, reason = "failed", f"non-finite torque at t = {k * sc.Tc:.4f} s"
            break
        us[k] = u
        diags.append(res.diagnostics)
        if sc.delay:
            pending.append(u)
            u_now = pending.popleft()
        else:
            u_now = u
        ua[k] = u_now
        tau = sc.external_torque(k * sc.Tc)
        te[k] = tau
        plant.step(u_now, n_sub, tau if tau[0] or tau[1] else None)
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
    )
    result.metrics = compute_metrics(result, k_done)
    result.wall_s = time.perf_counter() - wall0
    return result


def compute_metrics(result: RunResult, k_done: int) -> dict[str, Any]:
    """Metrics of a run; for a failed run ISE is NaN and the rest cover what was simulated."""
    sc = result.spec.scenario
    ok = result.status == "ok"
    q, q_ref = result.q[: k_done + 1], result.q_ref[: k_done + 1]
    total, per_joint = metrics.ise(q, q_ref, sc.Tc) if ok else (math.nan, np.full(2, math.nan))
    e = np.abs(q_ref - q)
    u = result.u[:k_done]
    kappa = metrics.overshoot(result.t[: k_done + 1], q, sc.levels, sc.t_changes, min_step=1e-9) if ok else []
    kappa_main = [r["kappa_pct"] for r in kappa if abs(r["move_rad"]) >= metrics.OVERSHOOT_MIN_MOVE]
    fallbacks = sum(1 for d in result.diagnostics if d.fallback)
    iters = [d.iterations for d in result.diagnostics]
    return {
        "ise": total,
        "ise_per_joint": [float(v) for v in per_joint],
        "overshoot_pct": max(kappa_main, default=0.0) if ok else math.nan,
        "overshoot": kappa,
        "max_abs_error": [float(v) for v in np.nanmax(e, axis=0)] if len(e) else [math.nan, math.nan],
        "saturation_fraction": metrics.saturation_fraction(u, NOMINAL.u_max),
        "control_tv": [float(v) for v in metrics.total_variation(u)],
        "compute_us": metrics.timing(result.compute_s[:k_done], sc.Tc),
        "fallbacks": fallbacks,
        "iterations_mean": float(np.mean(iters)) if iters else 0.0,
        "samples": k_done,
    }


def validate(spec: RunSpec) -> None:
    """Check a spec fully without running it (raises ConfigError)."""
    from models.plants import substeps

    substeps(spec.scenario.Tc, spec.scenario.Tp)
    spec.resolved()
    if spec.scenario.payload is not None and spec.scenario.payload[1] <= 0:
        raise ConfigError("payload_distance: must be > 0 [m]")
