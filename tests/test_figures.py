"""Tests of bench/figures.py: the runs behind Figures 5-12 and one rendered PNG."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from bench import figures
from models.arms import MENAGERIE_HINT
from models.errors import EddmError

MENAGERIE = Path(os.environ.get("MENAGERIE_ROOT") or Path(__file__).resolve().parents[2] / "shared/menagerie")


def test_figure_specs_follow_the_captions():
    """Figures 5-12 map to the algorithm, reference, disturbance, Tc, delay and options of their captions."""
    specs = figures.figure_specs()
    assert sorted(specs) == list(range(5, 13))
    want = {
        5: ("mpc-npln", "cubic", "Cf+Zu", 0.005, 0),
        6: ("mpc-npln", "cubic", "Cf+P1", 0.005, 0),
        7: ("mpc-npln", "step", "Cf+Zu", 0.005, 0),
        8: ("mpc-npln", "step", "Cf+Zu", 0.005, 0),
        9: ("ctc-pid", "cubic", "Cf+Zu", 0.005, 0),
        10: ("ctc-pid2dof", "step", "Cf+Zu", 0.005, 0),
        11: ("mpc-npln", "cubic", "Cf+Zu", 0.005, 1),
        12: ("mpc-npln", "cubic", "Cf+Zu", 0.0025, 1),
    }
    for number, (algo, ref, dist, Tc, delay) in want.items():
        spec = specs[number].spec
        sc = spec.scenario
        assert (spec.algo, sc.ref, sc.dist, sc.Tc, sc.delay) == (algo, ref, dist, Tc, delay), number
        controller = spec.resolved()["controller"]
        if algo.startswith("mpc"):
            assert controller["Nu"] == 2
    ctrl = {n: specs[n].spec.resolved()["controller"] for n in specs}
    assert ctrl[7]["t_ref"] == 0.95 and ctrl[8]["t_ref"] == 0.0
    assert ctrl[5]["t_ref"] is None
    assert ctrl[10]["t_f"] == 0.15
    assert ctrl[11]["N"] == 18 and ctrl[12]["N"] == 26


def test_paper_ise_is_found_for_tabulated_figures():
    """Figures whose run is a table cell get the paper's ISE (Table 1: 0.0339e-3); Fig. 8 has none."""
    specs = figures.figure_specs()
    assert figures.paper_ise(specs[5].spec) == pytest.approx(0.0339e-3)
    assert figures.paper_ise(specs[9].spec) == pytest.approx(0.1006e-3)
    assert figures.paper_ise(specs[8].spec) is None


def test_missing_matplotlib_is_an_error_with_the_install_hint(monkeypatch):
    """Without matplotlib, drawing raises EddmError telling how to install the figures extra."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(EddmError, match=r'pip install -e "\.\[figures\]"'):
        figures.make_figures("unused", jobs=1, which=[9])


def test_one_figure_is_rendered(tmp_path):
    """Figure 9 (CTC-PID, a fast run) is written as a non-trivial PNG."""
    pytest.importorskip("matplotlib")
    (path,) = figures.make_figures(tmp_path, jobs=1, which=[9])
    assert path == tmp_path / "fig09.png"
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000


def test_unknown_figure_is_rejected():
    """Asking for a figure the paper does not have names the valid numbers."""
    with pytest.raises(EddmError, match="valid: 5, 6, 7, 8, 9, 10, 11, 12"):
        figures.make_figures("unused", which=[4])


def test_a_seven_joint_run_is_drawn_with_a_torque_panel_per_joint(tmp_path, monkeypatch):
    """plot_figure draws a 7-DOF Panda run: 7 positions on top and 7 torque panels with the arm's limits."""
    pytest.importorskip("matplotlib")
    if not (MENAGERIE / "franka_emika_panda").is_dir():
        pytest.skip(f"no MuJoCo Menagerie copy at {MENAGERIE}: {MENAGERIE_HINT}")
    pytest.importorskip("pinocchio", reason="an MJCF arm's controller model needs pin (Pinocchio)")
    monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE))
    import matplotlib.pyplot as plt

    from bench.runner import RunSpec, run
    from bench.scenarios import Scenario
    from models.robots import load_robot

    home = load_robot("menagerie:franka_emika_panda").home
    scen = Scenario(
        robot="menagerie:franka_emika_panda",
        dist="Zu",
        t_end=0.2,
        levels=(tuple(home), tuple(home + 0.05)),
        t_changes=(0.02,),
        t_move=0.1,
        zu_time=0.1,
    )
    result = run(RunSpec.make("ctc-pid", scen))
    drawn = {}
    real_close = plt.close

    def close(fig):  # keep the figure for the checks below
        drawn["fig"] = fig
        real_close(fig)

    monkeypatch.setattr(plt, "close", close)
    path = figures.plot_figure(result, tmp_path / "panda.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    axes = drawn["fig"].axes
    assert len(axes) == 8
    assert [ax.get_ylabel() for ax in axes[1:]] == [f"u{j} [N m]" for j in range(1, 8)]
    u_max = scen.robot_obj.u_max
    for ax, limit in zip(axes[1:], u_max, strict=True):
        assert ax.get_ylim()[1] >= limit
    assert len(axes[0].get_lines()) == 14 + 1  # q and reference per joint, and the Zu marker
