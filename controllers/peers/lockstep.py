"""Lockstep comparison: peers solve the same MPC problem as a reference controller at every sample.

A closed-loop trajectory is recorded once (states and reference windows at each sample, for
instance with our MPC-NO in the loop, :func:`record`); :func:`lockstep` then replays it: at each
sample the reference controller and every peer get the same measured state and reference window,
and their torques and costs (``Diagnostics.cost``, each computed by the controller's own cost (7))
are compared. Each controller keeps its own torque history (u(k-1), v(k)), so differences stay
at the level of the solvers' tolerances instead of being averaged away by the loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.base import Controller, Reference


@dataclass(frozen=True)
class PeerReport:
    """How one peer agreed with the reference over a trajectory."""

    name: str
    max_du: float
    """max_k max_j |u_peer(k) - u_ref(k)| [N m]."""
    max_cost_rel: float
    """max_k |cost_peer(k) - cost_ref(k)| / max(|cost_ref(k)|, cost_floor) [-]; inf if a cost is NaN."""
    u_diff: np.ndarray
    """|u_peer - u_ref| per sample and joint [N m], (samples, n)."""
    cost_rel: np.ndarray
    """Relative cost difference per sample [-], (samples,)."""
    statuses: dict[str, int]
    """How often each Diagnostics.status occurred."""
    fallbacks: int
    """Samples where the peer fell back (Diagnostics.fallback set)."""
    mean_iterations: float
    """Mean Diagnostics.iterations."""
    median_step_us: float
    """Median wall time of the peer's step [us] (as measured inside the lockstep loop)."""


@dataclass(frozen=True)
class LockstepReport:
    """The reference's answers and one :class:`PeerReport` per peer."""

    u_ref: np.ndarray
    """Reference torques [N m], (samples, n)."""
    cost_ref: np.ndarray
    """Reference costs, (samples,)."""
    ref_statuses: dict[str, int]
    peers: dict[str, PeerReport] = field(default_factory=dict)

    def summary(self) -> str:
        """One line per peer: max |du|, max relative cost difference, statuses, fallbacks."""
        lines = [f"reference statuses: {self.ref_statuses}"]
        for p in self.peers.values():
            lines.append(
                f"{p.name:24s} max|du| = {p.max_du:.3e} N m  cost rel = {p.max_cost_rel:.3e}  "
                f"statuses = {p.statuses}  fallbacks = {p.fallbacks}  iterations = {p.mean_iterations:.2f}  "
                f"step = {p.median_step_us:.0f} us"
            )
        return "\n".join(lines)


def windows(q_ref: np.ndarray, horizon: int, n_samples: int) -> list[Reference]:
    """Reference windows (rows k..k+horizon) for k = 0..n_samples-1 from positions ``q_ref`` (T, n).

    ``q_ref`` needs at least ``n_samples + horizon`` rows; velocities and accelerations are 0
    (the MPCs use positions only).
    """
    q_ref = np.asarray(q_ref, dtype=float)
    if len(q_ref) < n_samples + horizon:
        raise ValueError(f"q_ref: needs {n_samples + horizon} rows, got {len(q_ref)}")
    out = []
    for k in range(n_samples):
        Q = q_ref[k : k + horizon + 1]
        Z = np.zeros_like(Q)
        out.append(Reference(Q, Z, Z))
    return out


def record(
    controller: Controller,
    plant_step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x0: np.ndarray,
    refs: Sequence[Reference],
    u_prev: np.ndarray | None = None,
) -> np.ndarray:
    """Run ``controller`` in closed loop on ``plant_step(x, u) -> x_next`` and return the states.

    ``x0`` (2n,); one sample per reference window in ``refs``. Returns the measured states
    x(k), k = 0..len(refs)-1, (samples, 2n) (the state the controller saw at each sample).
    """
    controller.reset(np.asarray(x0, dtype=float), u_prev)
    x = np.asarray(x0, dtype=float)
    xs = []
    for ref in refs:
        xs.append(x.copy())
        u = controller.step(x, ref).u
        x = np.asarray(plant_step(x, u), dtype=float)
    return np.array(xs)


def lockstep(
    reference_controller: Controller,
    peers: Mapping[str, Controller] | Sequence[Controller],
    x_traj: np.ndarray,
    refs: Sequence[Reference],
    u_prev: np.ndarray | None = None,
    sync_history: bool = True,
    cost_floor: float = 1e-12,
) -> LockstepReport:
    """Step the reference and every peer on the same states and reference windows; compare.

    Parameters
    ----------
    reference_controller : the controller whose answers are the reference (our MPC-NO).
    peers : controllers to compare, by name (a sequence uses each one's ``name``).
    x_traj : measured states x(k), (samples, 2n), e.g. from :func:`record`.
    refs : the reference window at each sample, len = samples.
    u_prev : torque before the first sample given to every ``reset`` [N m] (default 0).
    sync_history : after each sample, give every peer that has ``adopt_torque`` the reference's
        torque as its own, so that at the next sample both see the same u(k-1) and v(k) and solve
        the very same problem. Without it each peer keeps its own torques, and since the
        disturbance model (9) feeds u(k-1) back, per-sample differences accumulate over the run.
    cost_floor : the relative cost difference is ``|cost_peer - cost_ref| / max(|cost_ref|,
        cost_floor)``, so that a sample where the reference cost is 0 (at rest on the reference)
        does not divide by zero.

    Every controller is reset at ``x_traj[0]`` first. Returns a :class:`LockstepReport`.
    """
    if not isinstance(peers, Mapping):
        peers = {getattr(p, "name", type(p).__name__): p for p in peers}
    x_traj = np.asarray(x_traj, dtype=float)
    if len(x_traj) != len(refs):
        raise ValueError(
            f"x_traj and refs: need one reference window per state, got {len(x_traj)} and {len(refs)}"
        )
    x0 = x_traj[0]
    reference_controller.reset(x0, u_prev)
    for p in peers.values():
        p.reset(x0, u_prev)
    u_ref, c_ref, ref_status = [], [], {}
    answers: dict[str, dict[str, list]] = {
        k: {"u": [], "cost": [], "status": [], "fb": [], "it": [], "t": []} for k in peers
    }
    perf = time.perf_counter_ns
    for x, ref in zip(x_traj, refs, strict=True):
        r = reference_controller.step(x, ref)
        u_ref.append(np.asarray(r.u, dtype=float))
        c_ref.append(r.diagnostics.cost)
        ref_status[r.diagnostics.status] = ref_status.get(r.diagnostics.status, 0) + 1
        for name, p in peers.items():
            t0 = perf()
            rp = p.step(x, ref)
            t1 = perf()
            a = answers[name]
            a["u"].append(np.asarray(rp.u, dtype=float))
            a["cost"].append(rp.diagnostics.cost)
            a["status"].append(rp.diagnostics.status)
            a["fb"].append(rp.diagnostics.fallback)
            a["it"].append(rp.diagnostics.iterations)
            a["t"].append((t1 - t0) * 1e-3)
            if sync_history and hasattr(p, "adopt_torque"):
                p.adopt_torque(r.u)
    U = np.array(u_ref)
    C = np.array(c_ref, dtype=float)
    report = LockstepReport(U, C, ref_status)
    for name, a in answers.items():
        du = np.abs(np.array(a["u"]) - U)
        cp = np.array(a["cost"], dtype=float)
        rel = np.abs(cp - C) / np.maximum(np.abs(C), cost_floor)
        statuses: dict[str, int] = {}
        for s in a["status"]:
            statuses[s] = statuses.get(s, 0) + 1
        report.peers[name] = PeerReport(
            name=name,
            max_du=float(np.max(du)) if du.size else 0.0,
            max_cost_rel=float(np.max(rel)) if rel.size and np.all(np.isfinite(rel)) else math.inf,
            u_diff=du,
            cost_rel=rel,
            statuses=statuses,
            fallbacks=sum(1 for f in a["fb"] if f),
            mean_iterations=float(np.mean(a["it"])) if a["it"] else 0.0,
            median_step_us=float(np.median(a["t"])) if a["t"] else 0.0,
        )
    return report
