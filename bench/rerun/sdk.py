"""The one import point of rerun-sdk (pinned 0.41), recording ids, timelines and which samples are logged."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from models.errors import EddmError

if TYPE_CHECKING:
    from bench.runner import RunResult

APP_ID = "eddm-bench"
"""Application id of every EDDM run recording (they share the default blueprint)."""
SWEEP_APP_ID = "eddm-bench-sweep"
"""Application id of a sweep file's overview recording (its own blueprint)."""
TIME = "sim_time"
"""Timeline of simulated time (duration) [s]."""
STEP = "step"
"""Timeline of the sample index k (sequence)."""


def rerun_module() -> Any:
    """The rerun module, or an EddmError with the install hint (imported here only, when first needed)."""
    try:
        import rerun
    except ImportError:  # pragma: no cover - rerun-sdk is a core dependency
        raise EddmError(
            "rerun: rerun-sdk is not installed; pip install -e . (it pins rerun-sdk 0.41)"
        ) from None
    return rerun


def blueprint_module() -> Any:
    """``rerun.blueprint`` (see :func:`rerun_module`)."""
    rerun_module()
    import rerun.blueprint as rrb

    return rrb


def viewer_cli() -> list[str]:
    """The Rerun CLI and viewer binary of this environment's rerun-sdk (no SDK import).

    The binary itself, found where ``python -m rerun_cli`` finds it: that wrapper (rerun-sdk
    0.41) exits 0 whatever the binary returns, which would hide a viewer that cannot start.
    """
    spec = importlib.util.find_spec("rerun_cli")
    folders = list(spec.submodule_search_locations or []) if spec is not None else []
    for folder in folders:
        names = ("Rerun.app/Contents/MacOS/Rerun", "rerun") if sys.platform == "darwin" else ("rerun",)
        for name in names:
            exe = Path(folder) / (name + (".exe" if sys.platform.startswith("win") else ""))
            if exe.is_file():
                return [str(exe)]
    return [sys.executable, "-m", "rerun_cli"]


def viewer_executable() -> str | None:
    """The `rerun` script of this interpreter's environment, for ``rr.spawn`` (PATH may not contain it)."""
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.is_file() else None


def arm_label(robot_key: str) -> str:
    """The arm's short name for titles ('eddm', 'franka_emika_panda')."""
    from models.robots import load_robot

    return load_robot(robot_key).name.split(":", 1)[-1]


def app_id(robot_key: str) -> str:
    """Application id of a run recording of ``robot_key``: ``eddm-bench`` for the EDDM, else per arm."""
    if robot_key == "eddm":
        return APP_ID
    name = arm_label(robot_key)
    return f"{APP_ID}-{re.sub(r'[^A-Za-z0-9_.-]+', '_', name).strip('_') or 'arm'}"


def indexes(rr: Any, t: np.ndarray, start: int = 0) -> list[Any]:
    """The two time columns of samples ``start``, ``start + 1``... at times ``t`` [s]."""
    k = np.arange(start, start + len(t), dtype=np.int64)
    return [rr.TimeColumn(TIME, duration=np.asarray(t, dtype=float)), rr.TimeColumn(STEP, sequence=k)]


def logged_samples(result: RunResult) -> tuple[int, int]:
    """(states, torques) to log: states until the first non-finite one, torques of those samples."""
    finite = np.all(np.isfinite(result.x), axis=1)
    n_x = int(np.argmin(finite)) if not finite.all() else len(finite)
    n_u = min(len(result.diagnostics), max(n_x - 1, 0), len(result.u))
    return n_x, n_u
