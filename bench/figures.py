"""The paper's Figures 5-12 redrawn from our runs: joint positions with references, torques with limits.

Each figure runs the algorithm and scenario of its caption (§3.2-3.4) and draws three panels
over time: q1, q2 and their references [rad] (top), u1 with +-200 N m and u2 with +-15 N m
(below; the computed torque u(k), held over the sampling interval). :func:`plot_figure` draws a
run of any arm the same way: all n joints on top, then one torque panel per joint with the
robot's limits. The title is the caption
and our ISE, with the paper's tabulated ISE when the same run is a cell of Tables 1-5.
matplotlib (the ``figures`` extra) is imported only when drawing, with the Agg backend.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bench.runner import RunSpec
from bench.scenarios import Scenario
from models.errors import EddmError

if TYPE_CHECKING:
    from bench.runner import RunResult

JOINT_COLORS = ("#4073bf", "#d99933", "#4ca050", "#17a5be", "#8c564b", "#da70b4", "#a0a028", "#5f5f96")
"""Joint colours, cycled for more joints: joint 1 blue, joint 2 orange (the link colours of
models/eddm.xml), the rest as in the Rerun logs (bench.rerun.style.JOINT_COLORS)."""
REF_COLORS = ("#173566", "#7a4a0c", "#1f5a22", "#0a5866", "#4a2c26", "#7a2f60", "#55550f", "#2c2c55")
"""References: the joint colours, darker, drawn dashed on top of the measured positions."""
LIMIT_COLOR = "#c83c3c"


@dataclass(frozen=True)
class FigureSpec:
    """One of the paper's trajectory figures and the run that redraws it."""

    number: int
    """Figure number in the paper (5-12)."""
    caption: str
    """The paper's caption, shortened to plain text."""
    spec: RunSpec

    @property
    def filename(self) -> str:
        """PNG file name, e.g. 'fig05.png'."""
        return f"fig{self.number:02d}.png"


def figure_specs() -> dict[int, FigureSpec]:
    """The runs behind Figures 5-12, keyed by figure number (captions of §3.2-3.4)."""
    zu = "Cf+Zu"
    figs = [
        FigureSpec(
            5,
            "Fig. 5: MPC-NPLn, Nu=2, external disturbance (Zu), cubic references",
            RunSpec.make("mpc-npln", Scenario(ref="cubic", dist=zu), Nu=2),
        ),
        FigureSpec(
            6,
            "Fig. 6: MPC-NPLn, Nu=2, parametric disturbance (P1), cubic references",
            RunSpec.make("mpc-npln", Scenario(ref="cubic", dist="Cf+P1"), Nu=2),
        ),
        FigureSpec(
            7,
            "Fig. 7: MPC-NPLn, Nu=2, T_ref=0.95, disturbance Zu, piecewise constant references",
            RunSpec.make("mpc-npln", Scenario(ref="step", dist=zu), Nu=2, t_ref=0.95),
        ),
        FigureSpec(
            8,
            "Fig. 8: MPC-NPLn, Nu=2, T_ref=0, disturbance Zu, piecewise constant references",
            RunSpec.make("mpc-npln", Scenario(ref="step", dist=zu), Nu=2, t_ref=0.0),
        ),
        FigureSpec(
            9,
            "Fig. 9: CTC-PID, external step disturbance at 1.25 s, cubic references",
            RunSpec.make("ctc-pid", Scenario(ref="cubic", dist=zu)),
        ),
        FigureSpec(
            10,
            "Fig. 10: CTC-PID2dof, T_F=0.15 s, external step disturbance at 1.25 s, step references",
            RunSpec.make("ctc-pid2dof", Scenario(ref="step", dist=zu), t_f=0.15),
        ),
        FigureSpec(
            11,
            "Fig. 11: MPC-NPLn, Tc=0.005 s, control delay tau_u=Tc, disturbance Zu, cubic references",
            RunSpec.make("mpc-npln", Scenario(ref="cubic", dist=zu, Tc=0.005, delay=1), Nu=2, N=18),
        ),
        FigureSpec(
            12,
            "Fig. 12: MPC-NPLn, Tc=0.0025 s (N=26), control delay tau_u=Tc, disturbance Zu, cubic references",
            RunSpec.make("mpc-npln", Scenario(ref="cubic", dist=zu, Tc=0.0025, delay=1), Nu=2, N=26),
        ),
    ]
    return {f.number: f for f in figs}


def paper_ise(spec: RunSpec) -> float | None:
    """The paper's ISE for this run if it is a cell of Tables 1-5 (same resolved config), else None."""
    from bench.paper import paper_cells

    run_id = spec.run_id()
    for cell in paper_cells():
        if cell.spec.run_id() == run_id:
            return float(cell.paper_ise)
    return None


def _pyplot():
    """matplotlib.pyplot with the Agg backend, or an EddmError with the install hint."""
    try:
        import matplotlib
    except ImportError:
        raise EddmError(
            'figures: matplotlib is not installed; pip install -e ".[figures]" '
            '(or pip install "matplotlib>=3.8")'
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ise(value: float) -> str:
    """An ISE as the paper prints it: '0.0339e-3' below 0.01, else '0.6191'."""
    if not math.isfinite(value):
        return "n/a"
    return f"{value * 1e3:.4f}e-3" if abs(value) < 0.01 else f"{value:.4f}"


def _ise_text(ise: float, paper: float | None) -> str:
    ref = "not tabulated" if paper is None else _ise(paper)
    return f"our ISE = {_ise(ise)} (paper: {ref})"


def plot_figure(
    result: RunResult, path: str | Path, title: str | None = None, paper: float | None = None
) -> Path:
    """Draw one run as a paper-style trajectory figure and save it as a PNG.

    Parameters
    ----------
    result : a finished run.
    path : the PNG file to write (parent folders are created).
    title : the first title line (default: the run label); our ISE (and ``paper``) is appended.
    paper : the paper's ISE for the same run, or None.
    """
    plt = _pyplot()
    sc = result.spec.scenario
    t, q, q_ref = result.t, result.q, result.q_ref
    n = result.n_joints
    u_limits = sc.robot_obj.u_max
    n_u = len(result.u)
    t_u = t[:n_u]
    fig, axes = plt.subplots(
        n + 1, 1, figsize=(9.0, 4.0 + 2.0 * n), sharex=True, gridspec_kw={"height_ratios": [2] + [1] * n}
    )
    ax = axes[0]
    for i in range(n):
        color, ref = JOINT_COLORS[i % len(JOINT_COLORS)], REF_COLORS[i % len(REF_COLORS)]
        ax.plot(t, q[:, i], color=color, lw=2.2, label=f"q{i + 1}")
        ax.plot(t, q_ref[:, i], color=ref, lw=0.9, ls="--", label=f"q{i + 1} reference")
    ax.set_ylabel("joint position [rad]")
    ax.legend(loc="lower right", ncol=2 if n <= 2 else 4, fontsize=8)
    for i in range(n):
        ax = axes[i + 1]
        u_max = float(u_limits[i])
        color = JOINT_COLORS[i % len(JOINT_COLORS)]
        ax.step(t_u, result.u[:, i], where="post", color=color, lw=1.2, label=f"u{i + 1}")
        for sign in (1, -1):
            ax.axhline(sign * u_max, color=LIMIT_COLOR, lw=0.9, ls=":")
        ax.text(t[-1], u_max, f"±{u_max:g} N m", color=LIMIT_COLOR, fontsize=7, ha="right", va="bottom")
        span = np.nanmax(np.abs(result.u[:, i])) if n_u and np.isfinite(result.u[:, i]).any() else u_max
        ax.set_ylim(-1.15 * max(span, u_max), 1.15 * max(span, u_max))
        ax.set_ylabel(f"u{i + 1} [N m]")
        ax.legend(loc="lower right", fontsize=8)
    if "Zu" in sc.dist.split("+"):
        for ax in axes:
            ax.axvline(sc.zu_time, color="0.6", lw=0.8, ls="-.")
        axes[0].text(sc.zu_time, axes[0].get_ylim()[1], " Zu", color="0.4", fontsize=8, va="top")
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(t[0], t[-1])
    head = title if title is not None else result.spec.label()
    status = "" if result.status == "ok" else f" - run failed: {result.reason}"
    fig.suptitle(f"{head}\n{_ise_text(result.metrics.get('ise', math.nan), paper)}{status}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def make_figure(number: int, out_dir: str | Path = "figures") -> Path:
    """Run the scenario of Figure ``number`` and write ``out_dir/figNN.png``."""
    from bench.runner import run

    specs = figure_specs()
    if number not in specs:
        raise EddmError(f"figures: no Figure {number}; valid: {', '.join(map(str, specs))}")
    fs = specs[number]
    _pyplot()  # fail before the run if matplotlib is missing
    result = run(fs.spec)
    return plot_figure(result, Path(out_dir) / fs.filename, title=fs.caption, paper=paper_ise(fs.spec))


def make_figures(
    out_dir: str | Path = "figures", jobs: int = 2, which: Iterable[int] | None = None
) -> list[Path]:
    """Write the PNGs of Figures 5-12 (or those in ``which``) to ``out_dir``; returns their paths.

    With ``jobs > 1`` the runs are spread over that many worker processes.
    """
    specs = figure_specs()
    numbers = sorted(specs) if which is None else [int(n) for n in which]
    bad = [n for n in numbers if n not in specs]
    if bad:
        raise EddmError(f"figures: no Figure {bad[0]}; valid: {', '.join(map(str, specs))}")
    if not (isinstance(jobs, int) and jobs >= 1):
        raise EddmError(f"jobs: must be a whole number >= 1, got {jobs!r}")
    _pyplot()
    out = Path(out_dir)
    if jobs == 1 or len(numbers) <= 1:
        return [make_figure(n, out) for n in numbers]
    with ProcessPoolExecutor(max_workers=min(jobs, len(numbers))) as pool:
        return list(pool.map(make_figure, numbers, [out] * len(numbers)))
