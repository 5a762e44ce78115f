"""Tests of the status margins: each unstable criterion as metric / bound, and comparing margin files."""

from __future__ import annotations

import math

from bench.margins import CRITERIA, closest, compare, margin_row, status_margins
from bench.runner import RunSpec, run
from bench.scenarios import Scenario


def _short(**options) -> RunSpec:
    levels = ((0, 0), (0.3, 0.4))
    sc = Scenario(robot="eddm", dist="Cf+Zu", t_end=1.2, t_changes=(0.05,), levels=levels, zu_time=0.3)
    return RunSpec.make("ctc-pid", sc, **options)


def test_margins_agree_with_the_status():
    """An ok run has every criterion below 1; a run made unstable by a far too slow pole has one above 1."""
    ok = run(_short())
    assert ok.status == "ok"
    m = status_margins(ok)
    assert set(m) == set(CRITERIA) and all(m[c] < 1.0 for c in CRITERIA)
    slow = run(_short(alpha=(0.5, 0.5)))
    assert slow.status == "unstable"
    value, criterion = closest(margin_row(slow))
    assert value > 1.0 and criterion == "settle_error"


def test_compare_lists_flips_and_spread():
    """Two margin files of the same runs: a differing status is a flip, the ISE spread is relative to the first."""
    a = [{"run_id": "r1", "label": "one", "status": "ok", "ise": 1.0, **dict.fromkeys(CRITERIA, 0.2)},
         {"run_id": "r2", "label": "two", "status": "ok", "ise": 2.0, **dict.fromkeys(CRITERIA, 0.9)}]
    b = [dict(a[0], ise=1.0 + 1e-9), dict(a[1], status="unstable", settle_error=1.1)]
    lines, flips = compare({"a": a, "b": b})
    assert flips == 1 and any(line.startswith("  FLIP two") for line in lines)
    assert any("spread: 1.00e-09" in line for line in lines)
    assert math.isinf(closest(dict(a[0], overshoot=math.nan))[0])
