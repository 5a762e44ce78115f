"""Regression of our ISE tables: every run of the paper grid, on both plants, against the golden file."""

import json
import math

from bench.paper import golden


def test_golden_file_covers_the_paper_grid():
    """The golden file has exactly the paper grid's runs on both plants, every one with a finite ISE."""
    entries = golden.read()
    assert {s.label() for s in golden.paper_specs()} == set(entries)
    assert all(e["status"] == "ok" and math.isfinite(e["ise"]) for e in entries.values())


def test_every_run_stores_a_measured_tolerance():
    """Every golden run carries its tolerance (at least 1e-9 relative), measured over the numeric
    environments the file names (all of bench.paper.golden.ENVIRONMENTS)."""
    doc = json.loads(golden.GOLDEN_PATH.read_text())
    assert doc["environments"] == [name for name, _ in golden.ENVIRONMENTS]
    assert all(golden.RTOL <= e["rtol"] < 1e-6 for e in doc["runs"].values())


def test_every_ise_reproduces_to_its_tolerance():
    """The whole grid recomputed equals the golden ISE, each run to its stored tolerance (1e-9 relative
    unless the spread over other numeric environments needed more); the claims keep their verdicts."""
    ours = golden.compute(golden.paper_specs(), jobs=2)
    lines = golden.diff(ours, golden.read()) + golden.diff_claims(ours, golden.read_claims())
    assert not lines, (
        "ISE moved; if intended, run `python -m bench golden --update` and review:\n" + "\n".join(lines)
    )


def test_recorded_claims_follow_from_the_golden_numbers():
    """The claim verdicts stored with the golden file are what its numbers imply, all of them evaluated."""
    recorded = golden.read_claims()
    assert golden.claim_verdicts(golden.read()) == recorded
    assert len(recorded) == 16 and all(v is not None for v in recorded.values())


def test_diff_reports_a_moved_value():
    """A value moved by more than 1e-9 relative is reported in a readable line; less is not."""
    g = {"a": {"run_id": "x", "ise": 1.0, "overshoot_pct": 0.0, "status": "ok"}}
    assert golden.diff({"a": dict(g["a"], ise=1.0 + 5e-10)}, g) == []
    (line,) = golden.diff({"a": dict(g["a"], ise=1.00001)}, g)
    assert line.startswith("~ a: ISE 1.00001 vs golden 1") and "+1.000e-05 relative" in line
