"""Tests of bench/rerun/timing.py: warm-up detection and the compute view's scale on made-up compute times."""

from __future__ import annotations

import math

import numpy as np

from bench.rerun.timing import LOG_PAD, WARMUP_MAX, compute_scale, warmup_samples


def _signal(n: int = 500, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(14.0, 150.0, n)  # [us]


def test_leading_slow_steps_are_warm_up_and_only_those():
    """Up to WARMUP_MAX leading steps above 5x the median are warm-up; a slow step later is not."""
    us = _signal()
    assert warmup_samples(us) == 0
    us[0] = 8000.0
    assert warmup_samples(us) == 1
    us[1] = 3000.0
    assert warmup_samples(us) == 2
    us[:10] = 9000.0
    assert warmup_samples(us) == WARMUP_MAX
    late = _signal()
    late[200] = 8000.0
    assert warmup_samples(late) == 0
    assert warmup_samples(np.array([8000.0, 10.0, 10.0])) == 0  # too short a run to tell


def test_a_budget_far_above_the_signal_gives_a_log_scale_fitted_to_signal_and_budget():
    """EDDM-like: 14-150 us against 5000 us is drawn in log10 us from the steady minimum to the budget."""
    us = _signal()
    us[0] = 8000.0
    scale = compute_scale(us, 5000.0)
    assert scale.log and scale.warmup == 1 and scale.warmup_max_us == 8000.0
    lo, hi = scale.range
    assert math.isclose(lo, math.log10(us[1:].min()) - LOG_PAD)
    assert math.isclose(hi, math.log10(5000.0) + LOG_PAD)
    np.testing.assert_allclose(scale.drawn(us[1:]), np.log10(us[1:]))
    assert scale.title() == "compute [log10 us: 2 = 100 us, 3 = 1 ms]; budget 5 ms; warm-up 8 ms off scale"


def test_a_signal_near_the_budget_stays_linear():
    """A signal within 20x of the top of the scale is drawn in us from 0, the budget inside the range."""
    us = np.random.default_rng(2).uniform(300.0, 900.0, 400)
    scale = compute_scale(us, 1000.0)
    assert not scale.log and scale.warmup == 0
    assert scale.range[0] == 0.0 and 1000.0 < scale.range[1] < 1100.0
    np.testing.assert_array_equal(scale.drawn(us), us)
    assert scale.title() == "compute per step [us]; budget 1 ms"


def test_steps_over_the_budget_stay_in_range():
    """Steady steps above the budget (a loaded machine) widen the range: no measured step is hidden."""
    us = _signal()
    us[300] = 20000.0
    scale = compute_scale(us, 1000.0)
    assert scale.drawn(np.array([20000.0]))[0] < scale.range[1]


def test_an_empty_run_has_a_linear_scale_to_the_budget():
    """No compute times (a run that failed at once): a linear scale from 0 to the budget, no warm-up."""
    scale = compute_scale(np.zeros(0), 5000.0)
    assert not scale.log and scale.warmup == 0 and scale.range[0] == 0.0 and scale.range[1] > 5000.0
