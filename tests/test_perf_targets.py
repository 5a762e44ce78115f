"""The speed-target arithmetic of `bench perf --peers` (bench/perf/targets.py), on made-up rows."""

from __future__ import annotations

import math

from bench.perf import targets as pt
from bench.perf.controllers import PANDA


def _peer(label: str, us: float, ref: str = "cubic") -> dict:
    return {"label": label, "ref": ref, "median_us": us}


def _by_name(items: list[dict], start: str) -> dict:
    (item,) = [t for t in items if t["name"].startswith(start)]
    return item


def test_targets_hold_the_defaults_and_state_each_ratio() -> None:
    """Each target is the default row's ratio (what `run --algo X` gives); other backends are info rows."""
    rows = [
        _peer("mpc-no", 30.0),
        _peer("mpc-no proxsuite", 100.0),
        _peer("casadi-sqp gn jit", 100.0),
        _peer("casadi-ipopt", 900.0),
        _peer("crocoddyl-fddp", 80.0),
        _peer("mpc-npln", 20.0),
        _peer("mpc-npln proxsuite", 10.0),
        _peer("casadi-rti gn jit", 50.0),
        _peer("mpc-no", 1.0, ref="step"),  # another reference: ignored
    ]
    items = pt.targets(rows, "cubic")
    sqp = _by_name(items, "MPC-NO <= 1/3")
    assert sqp["ours"] == "mpc-no" and math.isclose(sqp["value"], 0.3) and sqp["met"]
    ipopt = _by_name(items, "MPC-NO >= 20x")
    assert math.isclose(ipopt["value"], 30.0) and ipopt["met"]
    fddp = _by_name(items, "MPC-NO >= 3x faster than Crocoddyl")
    assert math.isclose(fddp["value"], 80.0 / 30.0) and fddp["met"] is False
    rti = _by_name(items, "MPC-NPLn <= 1/3")
    assert rti["ours"] == "mpc-npln" and math.isclose(rti["value"], 0.4) and rti["met"] is False
    info = _by_name(items, "MPC-NPLn on proxsuite")
    assert info["met"] is None and math.isclose(info["value"], 0.2)
    assert _by_name(items, "MPC-NO on proxsuite")["met"] is None


def test_a_missing_case_is_not_met_nor_failed() -> None:
    """A target whose rows are missing is neither met nor failed (None)."""
    items = pt.targets([_peer("mpc-no", 10.0)], "cubic")
    assert all(t["met"] is None for t in items if t["theirs"] == "casadi-sqp gn jit")


def _arm(controller: str, algo: str, med: float, p99: float) -> dict:
    return {
        "controller": controller, "algo": algo, "robot": PANDA, "Tc": 0.001,
        "median_us": med, "p99_us": p99,
    }  # fmt: skip


def test_arm_targets_bound_median_and_p99_of_the_defaults() -> None:
    """The Panda targets hold the default rows (not the fastest of the variants), each controller to its
    own median bound (MPC-NPLn 150 us, MPC-NO 700 us) and both to a p99 of 1 ms."""
    rows = [
        _arm("panda 1 kHz mpc-npln", "mpc-npln", 140.0, 1200.0),
        _arm("panda 1 kHz mpc-npln proxsuite", "mpc-npln", 100.0, 900.0),
        _arm("panda 1 kHz mpc-no", "mpc-no", 650.0, 4000.0),
    ]
    items = pt.arm_targets(rows)
    med = _by_name(items, "Panda at Tc = 1 ms: MPC-NPLn median <= 150 us")
    p99 = _by_name(items, "Panda at Tc = 1 ms: MPC-NPLn p99 <= 1000 us")
    assert med["ours"] == "panda 1 kHz mpc-npln" and med["met"] is True and med["value"] == 140.0
    assert p99["value"] == 1200.0 and p99["met"] is False
    assert _by_name(items, "Panda at Tc = 1 ms: MPC-NO median <= 700 us")["met"] is True
    assert _by_name(items, "Panda at Tc = 1 ms: MPC-NO p99")["met"] is False
    missing = pt.arm_targets([])
    assert len(missing) == 4 and all(t["met"] is None and math.isnan(t["value"]) for t in missing)


def test_grid_baseline_target_is_this_trees_median_over_the_other_trees() -> None:
    """Against another checkout the paper grid's median wall time must not exceed that tree's."""
    grid = {"runs": 74, "jobs": 2, "baseline": "/somewhere/at-75f69c2", "baseline_s": 7.0, "current_s": 6.3}
    g = pt.grid_baseline_target(dict(grid, baseline_ratio=6.3 / 7.0))
    assert g["met"] is True and math.isclose(g["value"], 0.9)
    assert "at-75f69c2's" in g["name"] and g["ours_us"] == 6.3 and g["theirs_us"] == 7.0
    assert pt.grid_baseline_target(dict(grid, current_s=7.7))["met"] is False
    text = pt.format_targets([g, *pt.arm_targets([_arm("panda 1 kHz mpc-no", "mpc-no", 150.0, 400.0)])])
    lines = text.strip().splitlines()
    assert len(lines) == 2 + 5
    assert "| 0.900 | <= 1.000 | yes |" in lines[2]
    no_med = next(line for line in lines if "MPC-NO median" in line)
    assert "| 150.0 us | <= 700 us | yes |" in no_med
