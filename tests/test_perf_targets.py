"""The speed-target arithmetic of `bench perf --peers` (bench.perf_controllers), on made-up rows."""

from __future__ import annotations

import math

from bench import perf_controllers as pc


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
        _peer("mpc-npln", 20.0),
        _peer("mpc-npln proxsuite", 10.0),
        _peer("casadi-rti gn jit", 50.0),
        _peer("mpc-npla", 10.0),
        _peer("mpc-npla python", 60.0),
        _peer("mpc-npla k1", 5.0),
        _peer("mpc-npla k1 python", 20.0),
        _peer("ctc-pid", 3.0),
        _peer("ctc-pid python", 9.0),
        _peer("mpc-no", 1.0, ref="step"),  # another reference: ignored
    ]
    items = pc.targets(rows, "cubic")
    sqp = _by_name(items, "MPC-NO <= 1/3")
    assert sqp["ours"] == "mpc-no" and math.isclose(sqp["value"], 0.3) and sqp["met"]
    ipopt = _by_name(items, "MPC-NO >= 20x")
    assert math.isclose(ipopt["value"], 30.0) and ipopt["met"]
    rti = _by_name(items, "MPC-NPLn <= 1/3")
    assert rti["ours"] == "mpc-npln" and math.isclose(rti["value"], 0.4) and rti["met"] is False
    info = _by_name(items, "MPC-NPLn on proxsuite")
    assert info["met"] is None and math.isclose(info["value"], 0.2)
    assert _by_name(items, "MPC-NO on proxsuite")["met"] is None
    assert _by_name(items, "K1")["met"] is False  # 4x < 5x
    assert _by_name(items, "CTC-PID")["met"] is True


def test_a_missing_case_is_not_met_nor_failed() -> None:
    """A target whose rows are missing is neither met nor failed (None)."""
    items = pc.targets([_peer("mpc-no", 10.0)], "cubic")
    assert all(t["met"] is None for t in items if t["theirs"] == "casadi-sqp gn jit")


def _arm(controller: str, algo: str, med: float, p99: float) -> dict:
    return {
        "controller": controller, "algo": algo, "robot": pc.PANDA, "Tc": 0.001,
        "median_us": med, "p99_us": p99,
    }  # fmt: skip


def test_arm_targets_bound_median_and_p99_of_the_defaults() -> None:
    """The Panda targets hold the default rows (not the fastest of the variants)."""
    rows = [
        _arm("panda 1 kHz mpc-npln", "mpc-npln", 180.0, 1200.0),
        _arm("panda 1 kHz mpc-npln proxsuite", "mpc-npln", 150.0, 900.0),
        _arm("panda 1 kHz mpc-no", "mpc-no", 2500.0, 4000.0),
    ]
    items = pc.arm_targets(rows)
    med = _by_name(items, "Panda at Tc = 1 ms: MPC-NPLn median")
    p99 = _by_name(items, "Panda at Tc = 1 ms: MPC-NPLn p99")
    assert med["ours"] == "panda 1 kHz mpc-npln" and med["met"] is True and med["value"] == 180.0
    assert p99["value"] == 1200.0 and p99["met"] is False
    assert _by_name(items, "Panda at Tc = 1 ms: MPC-NO median")["met"] is False
    missing = pc.arm_targets([])
    assert len(missing) == 4 and all(t["met"] is None and math.isnan(t["value"]) for t in missing)


def test_grid_target_and_the_table() -> None:
    g = pc.grid_target({"runs": 74, "jobs": 2, "python_s": 10.0, "compiled_s": 4.0})
    assert math.isclose(g["value"], 0.4) and g["met"] is True
    assert pc.grid_target({"runs": 74, "jobs": 2, "python_s": 10.0, "compiled_s": 6.0})["met"] is False
    text = pc.format_targets([g, *pc.arm_targets([_arm("panda 1 kHz mpc-no", "mpc-no", 150.0, 400.0)])])
    lines = text.strip().splitlines()
    assert len(lines) == 2 + 5
    assert "| 0.400 | <= 0.500 | yes |" in lines[2]
    no_med = next(line for line in lines if "MPC-NO median" in line)
    assert "| 150.0 us | <= 200 us | yes |" in no_med
    npln = next(line for line in lines if "MPC-NPLn median" in line)
    assert npln.endswith("| - |")


def test_grid_baseline_target_is_this_trees_median_over_the_other_trees() -> None:
    grid = {"runs": 74, "jobs": 2, "baseline": "/somewhere/at-217e7bd", "baseline_s": 7.0, "current_s": 3.3}
    g = pc.grid_baseline_target(dict(grid, baseline_ratio=3.3 / 7.0))
    assert g["met"] is True and math.isclose(g["value"], 3.3 / 7.0)
    assert "at-217e7bd's" in g["name"] and g["ours_us"] == 3.3 and g["theirs_us"] == 7.0
    assert pc.grid_baseline_target(dict(grid, current_s=3.6, baseline_ratio=3.6 / 7.0))["met"] is False
    assert "| 0.471 | <= 0.500 | yes |" in pc.format_targets([g])
