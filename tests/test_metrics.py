"""Tests of bench.metrics against hand-computed values."""

import numpy as np

from bench import metrics


def test_ise_excludes_sample_zero_and_scales_with_tc():
    """ISE (37) sums e^2 over k = 1..Nsym times Tc."""
    q = np.zeros((11, 2))
    ref = np.full((11, 2), 0.1)
    ref[0] = 100.0  # sample 0 must not count
    total, per_joint = metrics.ise(q, ref, 0.01)
    np.testing.assert_allclose(per_joint, [10 * 0.01 * 0.01] * 2)
    assert np.isclose(total, 2e-3)


def test_overshoot_is_percentage_of_the_move():
    """A response that goes 10 % past a 1 rad move has kappa = 10 % on that joint."""
    t = np.linspace(0, 2, 201)
    q = np.zeros((201, 2))
    q[t >= 1.0, 0] = 1.1
    q[t >= 1.2, 0] = 1.0
    rows = metrics.overshoot(t, q, ((0, 0), (1.0, 0.0)), (1.0,))
    assert len(rows) == 1 and rows[0]["change"] == 1 and rows[0]["joint"] == 1
    assert np.isclose(rows[0]["kappa_pct"], 10.0) and rows[0]["move_rad"] == 1.0


def test_saturation_and_total_variation():
    """Saturation counts samples at a limit; TV sums |du| from u(-1) = 0."""
    u = np.array([[200.0, 0.0], [10.0, -15.0], [0.0, 1.0]])
    assert np.isclose(metrics.saturation_fraction(u, (200.0, 15.0)), 2 / 3)
    np.testing.assert_allclose(metrics.total_variation(u), [200 + 190 + 10, 15 + 16])


def test_timing_reports_median_p99_and_margin():
    """Timing gives median, p99, max in us and Tc / p99."""
    t = metrics.timing(np.array([1e-5] * 99 + [1e-3]), 0.005)
    assert np.isclose(t["median"], 10.0) and np.isclose(t["max"], 1000.0)
    assert t["rt_margin"] == 0.005 * 1e6 / t["p99"]
