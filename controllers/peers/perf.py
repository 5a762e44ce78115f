"""Speed of the peer controllers beside our MPC-NO: ``python -m controllers.peers.perf``.

Each controller runs the same closed loop (the paper's explicit-Euler plant with Coulomb friction,
50 substeps of 0.1 ms per Tc = 5 ms, the cubic reference (0, 0) -> (1.13, 1.10) rad from 0.15 s
over 0.5 s) for ``--samples`` samples; the wall time of each ``step`` is recorded and its median,
90th and 99th percentiles are printed [us]. A benchmark, not a test: numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from controllers.base import Reference
from controllers.peers.lockstep import windows

TC = 0.005  # [s]
TP = 1e-4  # [s] plant substep


def cubic_reference(
    t: np.ndarray, a=(0.0, 0.0), b=(1.13, 1.10), t0: float = 0.15, T: float = 0.5
) -> np.ndarray:
    """The paper's cubic move from a to b starting at t0 over T [s]: q(t) [rad], (len(t), 2)."""
    s = np.clip((np.asarray(t) - t0) / T, 0.0, 1.0)[:, None]
    return np.asarray(a) + (np.asarray(b) - np.asarray(a)) * (3.0 * s**2 - 2.0 * s**3)


def time_loop(controller, refs: list[Reference], plant_step: Callable) -> np.ndarray:
    """Closed loop from rest; the wall time of every ``step`` [us], (samples,)."""
    controller.reset(np.zeros(4), np.zeros(2))
    x = np.zeros(4)
    out = np.empty(len(refs))
    perf = time.perf_counter_ns
    for k, ref in enumerate(refs):
        t0 = perf()
        u = controller.step(x, ref).u
        out[k] = (perf() - t0) * 1e-3
        x = np.asarray(plant_step(x, u))
    return out


def controllers(N: int, Nu: int) -> dict[str, Callable[[], object]]:
    """Name -> builder of every peer variant and of our MPC-NO (through the registry)."""
    from controllers.peers.casadi_mpc import (
        CasadiIpopt,
        CasadiRti,
        CasadiSqp,
        DoMpc,
        DoMpcConfig,
        IpoptConfig,
        RtiConfig,
        SqpConfig,
    )
    from controllers.registry import make_controller
    from models.eddm.analytic import EddmAnalytic

    common = {"N": N, "Nu": Nu}
    return {
        "mpc-no (ours)": lambda: make_controller("mpc-no", TC, common, EddmAnalytic()),
        "casadi-ipopt": lambda: CasadiIpopt(IpoptConfig(**common), TC),
        "casadi-sqp exact": lambda: CasadiSqp(SqpConfig(hessian="exact", **common), TC),
        "casadi-sqp gauss-newton": lambda: CasadiSqp(SqpConfig(**common), TC),
        "casadi-sqp gauss-newton jit": lambda: CasadiSqp(SqpConfig(jit=True, **common), TC),
        "casadi-rti qpoases": lambda: CasadiRti(RtiConfig(**common), TC),
        "casadi-rti osqp": lambda: CasadiRti(RtiConfig(qpsol="osqp", **common), TC),
        "casadi-rti qrqp": lambda: CasadiRti(RtiConfig(qpsol="qrqp", **common), TC),
        "do-mpc": lambda: DoMpc(DoMpcConfig(**common), TC),
    }


def main(argv: list[str] | None = None) -> None:
    """Print the step-time table."""
    from controllers.peers.problem import c_compiler
    from models.eddm.analytic import EddmAnalytic

    parser = argparse.ArgumentParser(prog="python -m controllers.peers.perf", description=__doc__)
    parser.add_argument("--samples", type=int, default=200, help="samples per run (default 200 = 1 s)")
    parser.add_argument("--N", type=int, default=18)
    parser.add_argument("--Nu", type=int, default=2)
    parser.add_argument("--only", default="", help="comma-separated names to run (default: all)")
    args = parser.parse_args(argv)
    robot = EddmAnalytic()

    def plant_step(x, u):
        return robot.simulate_euler(x, u, round(TC / TP), TP)

    t = np.arange(args.samples + args.N + 1) * TC
    refs = windows(cubic_reference(t), args.N, args.samples)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    print(f"Tc = {TC * 1e3:g} ms, N = {args.N}, Nu = {args.Nu}, {args.samples} samples, step wall time [us]")
    print(f"{'controller':30s} {'build [s]':>9s} {'median':>9s} {'p90':>9s} {'p99':>9s}")
    for name, build in controllers(args.N, args.Nu).items():
        if only and name not in only:
            continue
        if "jit" in name and c_compiler() is None:
            print(f"{name:30s} skipped: no C compiler on PATH")
            continue
        t0 = time.perf_counter()
        ctrl = build()
        t_build = time.perf_counter() - t0
        times = time_loop(ctrl, refs, plant_step)
        p50, p90, p99 = np.percentile(times, [50, 90, 99])
        print(f"{name:30s} {t_build:9.2f} {p50:9.0f} {p90:9.0f} {p99:9.0f}")


if __name__ == "__main__":
    main()
