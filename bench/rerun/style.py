"""Colours, series names and line styles of the Rerun views, and the colour keys their titles carry.

The time-series views hide Rerun's legends (drawn inside the plot, they cover the curves): a
view's title names its series and their colours where they fit (:func:`joint_key`), a key strip
beside the plots holds the rest (:func:`key_text`), and a series' full name shows on hover. The
MPC prediction plane labels each joint's curves (:func:`prediction_labels`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from bench.runner import RunResult

JOINT_COLORS = (
    (64, 115, 191),
    (217, 153, 51),
    (76, 160, 80),
    (23, 165, 190),
    (140, 86, 75),
    (218, 112, 180),
    (160, 160, 40),
    (95, 95, 150),
)
"""Joint colours, cycled for more joints: joint 1 blue and joint 2 orange are the link materials of
models/eddm.xml; no red or purple (the torque limits and the disturbance)."""
JOINT_COLOR_NAMES = ("blue", "orange", "green", "cyan", "brown", "pink", "olive", "slate")
"""The names of :data:`JOINT_COLORS` in the titles' colour keys."""
BASE_COLOR = (120, 120, 120)
"""The fixed base and its links."""
TIP_COLOR = (60, 60, 60)
LIMIT_COLOR = (200, 60, 60)
"""Torque limits, the compute budget and fallbacks (red)."""
DISTURBANCE_COLOR = (150, 80, 180)
"""The external torque (purple)."""
COMPUTE_COLOR = (70, 160, 90)
WARMUP_COLOR = (190, 190, 190)
"""The warm-up samples of the compute time (grey markers)."""
ITER_COLOR = (110, 110, 120)

LINK_RADIUS = (0.025, 0.017)  # drawn link radius at the base and at the tip, times the arm's reach
PREDICTION_COLOR = (240, 240, 240)
"""The MPC's predicted horizon in the (t, q) plane (white over the joints' colours)."""
PREDICTION_RADIUS = 0.006  # [s or rad] strip radius in the (t, q) plane
CURVE_RADIUS = 0.003  # [s or rad] the measured curves in the (t, q) plane (references: 2/3 of it)
PREDICTION_DEPTH = 0.002  # [s or rad] z offsets in the (t, q) plane: horizon in front of q, q_ref behind
STEP_AFTER = "StepAfter"  # torques and flags hold over the sampling interval


def joint_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j`` (from 0), cycling :data:`JOINT_COLORS`."""
    return JOINT_COLORS[j % len(JOINT_COLORS)]


def ref_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j``'s reference: its colour, lighter."""
    return tuple(int(round(c + 0.5 * (255 - c))) for c in joint_color(j))  # type: ignore[return-value]


def applied_color(j: int) -> tuple[int, int, int]:
    """Colour of joint ``j``'s applied torque: its colour, darker."""
    return tuple(int(round(0.5 * c)) for c in joint_color(j))  # type: ignore[return-value]


def joint_title(j: int, name: str) -> str:
    """'joint 2 (elbow)' for joint j (from 1), without a name that only repeats the number."""
    plain = re.sub(r"[^a-z0-9]", "", name.lower())
    return f"joint {j}" if plain in (f"joint{j}", f"j{j}", "") else f"joint {j} ({name})"


def joint_key(symbol: str, n: int) -> str:
    """'q1 blue, q2 orange' for ``symbol`` 'q' and n = 2: which colour is which joint."""
    return ", ".join(f"{symbol}{j + 1} {JOINT_COLOR_NAMES[j % len(JOINT_COLOR_NAMES)]}" for j in range(n))


def series_styles(result: RunResult) -> dict[str, dict[str, Any]]:
    """Static SeriesLines fields (colours, names, widths, interpolation) of every time-series entity."""
    budget_us = result.spec.scenario.Tc * 1e6
    u_limits = result.spec.scenario.robot_obj.u_max
    styles: dict[str, dict[str, Any]] = {
        "timing/compute_us": {"colors": COMPUTE_COLOR, "names": "controller compute time [us]"},
        "timing/budget_us": {"colors": LIMIT_COLOR, "names": f"budget Tc = {budget_us:g} us", "widths": 1.0},
        "solver/iterations": {
            "colors": ITER_COLOR,
            "names": "solver iterations",
            "interpolation": STEP_AFTER,
        },
        "solver/fallback": {
            "colors": LIMIT_COLOR,
            "names": "fallback used (0/1)",
            "interpolation": STEP_AFTER,
        },
    }
    for i in range(result.n_joints):
        j = i + 1
        c, rc, ac = joint_color(i), ref_color(i), applied_color(i)
        u_max = float(u_limits[i])
        styles |= {
            f"position/q{j}": {"colors": c, "names": f"q{j} [rad]", "widths": 2.0},
            f"position/q{j}_ref": {"colors": rc, "names": f"q{j} reference [rad]", "widths": 1.5},
            f"error/e{j}": {"colors": c, "names": f"e{j} = q{j}_ref - q{j} [rad]"},
            f"torque/joint{j}/computed": {
                "colors": c,
                "names": f"u{j} computed [N m]",
                "widths": 2.0,
                "interpolation": STEP_AFTER,
            },
            f"torque/joint{j}/applied": {
                "colors": ac,
                "names": f"u{j} applied [N m]",
                "widths": 1.0,
                "interpolation": STEP_AFTER,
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
                "widths": 1.0,  # thinner than u, which it would hide where both are zero
                "interpolation": STEP_AFTER,
            },
        }
    return styles


def key_text(n: int, prediction: bool = True) -> str:
    """The window's colour key (a text strip beside the plots, where no legend covers a curve)."""
    joints = joint_key("q", n)
    return (
        f"**Key**: each joint in its colour, on the arm and in every plot ({joints}) · "
        "references lighter · applied torque darker · disturbance tau_ext purple · "
        "±u_max, budget Tc and fallbacks red · compute time green, warm-up steps grey · "
        + ("MPC prediction white · " if prediction else "")
        + "hover a curve for its name"
    )


def prediction_labels(t: np.ndarray, q_ref: np.ndarray) -> tuple[np.ndarray, list[str], list[tuple]]:
    """Labels of the joints' curves in the (t, q) prediction plane, right of their ends.

    Joints whose references end within 3 % of the plane's q span of each other share one label
    ('q1, q2, q3, q5': their curves coincide there, one label would hide the other).

    Returns
    -------
    positions : (G, 3) label points (t [s], q [rad], 0); texts : G labels; colors : G colours
    (the joint's, or light grey for a shared label).
    """
    finite = q_ref[np.all(np.isfinite(q_ref), axis=1)]
    if not len(finite):
        return np.zeros((0, 3)), [], []
    end = finite[-1]
    span = max(float(np.ptp(finite)), 1e-3)
    t_end = float(t[-1]) if len(t) else 0.0
    groups: list[list[int]] = []
    for j in np.argsort(end, kind="stable"):
        if groups and abs(end[j] - end[groups[-1][0]]) < 0.03 * span:
            groups[-1].append(int(j))
        else:
            groups.append([int(j)])
    gap = 0.02 * max(t_end, span)
    positions = np.array([[t_end + gap, float(np.mean(end[g])), 0.0] for g in groups])
    texts = [", ".join(f"q{j + 1}" for j in sorted(g)) for g in groups]
    colors = [joint_color(g[0]) if len(g) == 1 else (210, 210, 210) for g in groups]
    return positions, texts, colors
