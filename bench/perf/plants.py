"""Speed of the two plants: microseconds per substep and wall time of one 2.5 s closed-loop run."""

from __future__ import annotations

import statistics
import time

import mujoco

from models.eddm.params import NOMINAL
from models.errors import ConfigError
from models.plants import TP_DEFAULT, make_plant, substeps

HORIZON = 2.5  # [s]
"""Simulated time of one run [s] (the paper's scenario length)."""
TC = 0.005  # [s]
"""Control period of the PD loop [s]: 50 substeps of Tp = 1e-4 s."""
TARGET_MUJOCO_RUN = 0.1  # [s]
"""Wall-time budget for one MuJoCo run [s]."""

_KP = (400.0, 40.0)  # [N m / rad]
_KD = (40.0, 2.0)  # [N m s / rad]
_TARGET = (0.5, 0.5)  # [rad]


def _run_once(kind: str) -> float:
    """Wall time [s] of one PD run of HORIZON seconds on a fresh plant."""
    plant = make_plant(kind, NOMINAL, Tp=TP_DEFAULT)
    n = substeps(TC, TP_DEFAULT)
    calls = round(HORIZON / TC)
    plant.reset((0.0, 0.0), (0.0, 0.0))
    start = time.perf_counter()
    for _ in range(calls):
        x = plant.state
        u = (
            _KP[0] * (_TARGET[0] - x[0]) - _KD[0] * x[2],
            _KP[1] * (_TARGET[1] - x[1]) - _KD[1] * x[3],
        )
        plant.step(u, n)
    return time.perf_counter() - start


def _mujoco_substep_us(n_steps: int = 25_000) -> float:
    """Microseconds per bare ``mj_step`` substep of the nominal arm, moving under a constant torque."""
    plant = make_plant("mujoco", NOMINAL, Tp=TP_DEFAULT)
    plant.reset((0.3, -0.2), (0.5, -0.5))
    model, data = plant.model, plant.data
    data.ctrl[model.actuator("shoulder_motor").id] = 20.0
    data.ctrl[model.actuator("elbow_motor").id] = 2.0
    start = time.perf_counter()
    mujoco.mj_step(model, data, nstep=n_steps)
    return (time.perf_counter() - start) / n_steps * 1e6


def run(repeats: int = 5) -> list[dict]:
    """Time both plants ``repeats`` times; one row per plant with median numbers.

    Each row has ``plant``, ``substeps`` (per run), ``run_s`` (median wall time of one run [s]),
    ``run_min_s`` (fastest run [s]: the least noisy figure on a shared machine),
    ``us_per_substep`` (median over the run, loop overhead included [us]), ``bare_us_per_substep``
    (MuJoCo only: bare ``mj_step`` [us], else ``None``), ``target_s`` and ``ok``.
    """
    if repeats < 1:
        raise ConfigError(f"repeats: must be an integer >= 1, got {repeats!r}")
    n_total = round(HORIZON / TC) * substeps(TC, TP_DEFAULT)
    rows = []
    for kind in ("mujoco", "euler"):
        _run_once(kind)  # warm-up
        runs = [_run_once(kind) for _ in range(repeats)]
        run_s = statistics.median(runs)
        bare = statistics.median(_mujoco_substep_us() for _ in range(repeats)) if kind == "mujoco" else None
        target = TARGET_MUJOCO_RUN if kind == "mujoco" else None
        rows.append(
            {
                "plant": kind,
                "substeps": n_total,
                "run_s": run_s,
                "run_min_s": min(runs),
                "us_per_substep": run_s / n_total * 1e6,
                "bare_us_per_substep": bare,
                "target_s": target,
                "ok": None if target is None else run_s <= target,
                "mujoco_version": mujoco.__version__,
            }
        )
    return rows


def format_rows(rows: list[dict]) -> str:
    """A Markdown table of :func:`run`'s rows."""

    def fmt(value: object, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    lines = [
        f"Plants: {HORIZON:g} s at Tp = {TP_DEFAULT:g} s, PD loop at Tc = {TC:g} s "
        f"(MuJoCo {rows[0]['mujoco_version'] if rows else '?'})",
        "",
        "| plant | substeps | run, median [s] | run, min [s] | us/substep (loop) | "
        "us/substep (bare mj_step) | target [s] | ok |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['plant']} | {r['substeps']} | {r['run_s']:.4f} | {r['run_min_s']:.4f} | "
            f"{r['us_per_substep']:.2f} | "
            f"{fmt(r['bare_us_per_substep'], '.2f')} | {fmt(r['target_s'], 'g')} | "
            f"{'-' if r['ok'] is None else ('yes' if r['ok'] else 'NO')} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_rows(run()))
