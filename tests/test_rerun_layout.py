"""Tests of bench/rerun/layout.py: no legend covers a plot, every per-joint view names its joints, the
compute view is scaled on the steady samples and the budget."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from bench.rerun import log_run
from bench.rerun.layout import run_compute_scale
from tests.rerun_read import blueprint_views, recording, static

pytest_plugins = ("tests.rerun_runs",)  # the fixtures results, files and panda


def _joint_numbers(text: str, symbol: str) -> list[int]:
    return sorted(int(m) for m in re.findall(rf"\b{symbol}(\d+)\b", text))


def _file(which: str, request: pytest.FixtureRequest) -> tuple[object, int]:
    """The recording of an EDDM run ('ctc-pid', 'mpc-npla') or of the Panda's MPC run, and its joints."""
    if which == "panda":
        return request.getfixturevalue("panda")["mpc-npln"][1], 7
    return request.getfixturevalue("files")[which], 2


def test_blueprint_is_in_the_file(files):
    """The file holds the default blueprint with the arm, positions, errors, torques, timing and the key."""
    names = [v["name"] for v in blueprint_views(files["mpc-npla"], "eddm-bench")]
    for want in (
        "arm in the vertical x-z plane [m]",
        "joint positions q [rad]: q1 blue, q2 orange; references lighter",
        "tracking errors e = q_ref - q [rad]: e1 blue, e2 orange",
        "joint 1 (shoulder) torque [N m]",
        "joint 2 (elbow) torque [N m]",
        "MPC prediction y(k+p|k) (white) over q and q_ref: x = time [s], y = q [rad]",
        "key",
    ):
        assert want in names
    assert any(n.startswith("compute [log10 us: ") for n in names), names


@pytest.mark.parametrize("which", ["ctc-pid", "mpc-npla", "panda"])
def test_no_time_series_view_shows_a_legend(which, request):
    """Every time-series view hides Rerun's legend (drawn over the curves); the key strip says the colours."""
    path, n = _file(which, request)
    views = blueprint_views(path)
    series = [v for v in views if v["class"] == "TimeSeries"]
    assert len(series) >= 6
    assert all(v["legend_visible"] is False for v in series), [v["name"] for v in series]
    assert [v["origin"] for v in views if v["class"] == "TextDocument"] == ["/key"]
    key = static(recording(path)["/key"], "TextDocument:text")[0][0]
    assert _joint_numbers(key, "q") == list(range(1, n + 1))


@pytest.mark.parametrize("which", ["mpc-npla", "panda"])
def test_every_per_joint_view_names_its_joints(which, request):
    """Positions and errors name each joint's colour, each torque pane its joint, the prediction all."""
    path, n = _file(which, request)
    views = {v["origin"]: v["name"] for v in blueprint_views(path)}
    assert _joint_numbers(views["/position"], "q") == list(range(1, n + 1))
    assert _joint_numbers(views["/error"], "e") == list(range(1, n + 1))
    for j in range(1, n + 1):
        assert views[f"/torque/joint{j}"].startswith(f"joint {j} "), views[f"/torque/joint{j}"]
    assert "/prediction" in views
    labels = static(recording(path)["/prediction/labels"], "Points3D:labels")[0]
    assert _joint_numbers(", ".join(labels), "q") == list(range(1, n + 1))


def test_compute_view_scale_leaves_the_warm_up_out(results, tmp_path):
    """An 8 ms first step against a 14-150 us signal and a 5 ms budget: the compute view is log10, its range
    spans the steady samples and the budget, not the warm-up, and its title says the warm-up is off scale."""
    res = results["mpc-npla"]
    rng = np.random.default_rng(1)
    compute_s = rng.uniform(14e-6, 150e-6, len(res.compute_s))
    compute_s[0] = 8e-3
    spiked = dataclasses.replace(res, compute_s=compute_s)
    path = tmp_path / "spike.rrd"
    log_run(spiked, rrd=path)
    (view,) = [v for v in blueprint_views(path) if v["origin"] == "/timing/plot"]
    lo, hi = view["y_range"]
    steady = np.log10(compute_s[1:] * 1e6)
    assert lo < steady.min() and np.log10(5000.0) < hi < np.log10(8000.0)
    assert hi - np.log10(5000.0) < 0.2 and steady.min() - lo < 0.2  # fitted, not padded to the spike
    assert view["legend_visible"] is False
    assert "warm-up 8 ms off scale" in view["name"] and "budget 5 ms" in view["name"]
    assert run_compute_scale(spiked).warmup == 1
    without = dataclasses.replace(res, compute_s=np.full(len(res.compute_s), 4e-3))
    assert not run_compute_scale(without).log  # near the budget: a linear scale from 0


def test_sweep_overview_shows_no_legend(files):
    """The sweep overview's plots (one curve per run) hide their legends too."""
    views = blueprint_views(files["sweep"], "eddm-bench-sweep")
    series = [v for v in views if v["class"] == "TimeSeries"]
    assert len(series) == 6 and all(v["legend_visible"] is False for v in series)
