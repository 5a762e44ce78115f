"""Tests of bench.scenarios: references, disturbances and parsing."""

import numpy as np
import pytest

from bench.scenarios import Scenario, canonical_disturbance, default_horizon, parse_delay, parse_levels
from models.eddm.params import NOMINAL, P1
from models.errors import ConfigError


def test_cubic_reference_hits_levels_and_is_smooth():
    """The cubic reference starts and ends each move at its levels, with consistent derivatives."""
    sc = Scenario(ref="cubic")
    t = np.arange(0, 2.5 + 1e-12, 1e-4)
    q, qd, qdd = sc.reference(t)
    for t_at, level in ((0.1, sc.levels[0]), (0.65, sc.levels[1]), (1.49, sc.levels[1]), (2.2, sc.levels[2])):
        np.testing.assert_allclose(q[int(round(t_at / 1e-4))], level, atol=1e-12)
    edges = np.array([0.15, 0.65, 1.5, 2.0])
    away = np.abs(t[:, None] - edges).min(axis=1) > 3e-4  # qdd jumps at the ends of each move
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[away], qd[away], atol=1e-6)
    np.testing.assert_allclose(np.gradient(qd, t, axis=0)[away], qdd[away], atol=1e-3)
    assert np.abs(np.diff(q, axis=0)).max() < 1e-3


def test_step_reference_jumps_at_change_times():
    """The step reference holds each level and jumps exactly at the change time."""
    sc = Scenario(ref="step")
    q, qd, qdd = sc.reference(np.array([0.0, 0.1499, 0.15, 1.4999, 1.5, 2.5]))
    np.testing.assert_allclose(q, [[0, 0], [0, 0], [1.13, 1.10], [1.13, 1.10], [1.05, 2.86], [1.05, 2.86]])
    assert not qd.any() and not qdd.any()


def test_disturbances_map_to_plants_and_torques():
    """Cf and Cf+Zu use the nominal plant, Cf+P1 the P1 set; Zu adds 4 N m on joint 2 from 1.25 s."""
    assert Scenario(dist="Cf").plant_spec().lumped is None
    assert Scenario(dist="P1").plant_spec().lumped == P1
    assert NOMINAL != P1
    zu = Scenario(dist="Zu")
    assert zu.dist == "Cf+Zu"
    assert tuple(zu.external_torque(1.245)) == (0.0, 0.0)
    assert tuple(zu.external_torque(1.25)) == (0.0, 4.0)
    assert tuple(Scenario(dist="Cf").external_torque(2.0)) == (0.0, 0.0)
    assert Scenario(dist="payload:1.5").payload[0] == 1.5


@pytest.mark.parametrize("bad", ["zu", "Cf+Q", "payload:", "payload:-1", "payload:abc"])
def test_bad_disturbance_names_the_field(bad):
    """An unknown disturbance is a ConfigError naming 'dist' and listing the valid ones."""
    with pytest.raises(ConfigError, match="dist"):
        canonical_disturbance(bad)


def test_delay_and_levels_parsing():
    """Delays are 0, Tc or whole samples; levels are 'q1,q2;...' pairs; bad text is an error."""
    assert parse_delay("0", 0.005) == 0
    assert parse_delay("Tc", 0.005) == 1
    assert parse_delay("3", 0.005) == 3
    for bad in ("-1", "x", "1.5"):
        with pytest.raises(ConfigError, match="delay"):
            parse_delay(bad, 0.005)
    assert parse_levels("0,0;1,2") == ((0.0, 0.0), (1.0, 2.0))
    for bad in ("0,0", "0,0;1", "a,b;1,2", "0,0;1,2,3"):
        with pytest.raises(ConfigError, match="levels"):
            parse_levels(bad)


def test_default_horizons_follow_the_paper():
    """N = 12, 18, 26 at Tc = 0.01, 0.005, 0.0025 s."""
    assert [default_horizon(t) for t in (0.01, 0.005, 0.0025)] == [12, 18, 26]
    assert default_horizon(0.002) == 45


def test_scenario_validation():
    """Bad scenario fields raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match="ref"):
        Scenario(ref="ramp")
    with pytest.raises(ConfigError, match="plant"):
        Scenario(plant="bullet")
    with pytest.raises(ConfigError, match="levels"):
        Scenario(levels=((0, 0), (1, 1)))


def test_realtime_fields_are_checked():
    """delay_source is one of the modes; compute_scale in (0, 1e6] and only with a real-time mode."""
    with pytest.raises(ConfigError, match=r"^delay_source: must be one of fixed, measured, trace, got 'x'"):
        Scenario(delay_source="x")
    with pytest.raises(ConfigError, match=r"^delay_source: must be one of .* got None$"):
        Scenario(delay_source=None)
    with pytest.raises(ConfigError, match=r"^compute_scale: applies to a real-time mode .* 'fixed'$"):
        Scenario(compute_scale=2.0)
    with pytest.raises(ConfigError, match=r"^compute_scale: must be a finite number in \(0, 1e\+06\]"):
        Scenario(delay_source="measured", compute_scale=-1.0)
    sc = Scenario(delay_source="measured", compute_scale=3)
    assert sc.compute_scale == 3.0 and not sc.deterministic and Scenario().deterministic


def test_settings_that_would_not_act_are_refused():
    """Zu after the run, Zu's settings without Zu and a payload distance without a payload are errors
    naming the conflict; the defaults themselves pass (a scenario without Zu keeps Zu's default values)."""
    short = {"t_end": 1.0, "t_changes": (0.1, 0.4)}
    with pytest.raises(ConfigError, match=r"^dist: Zu acts from zu_time = 1.25 s, .* Zu would never act"):
        Scenario(dist="Cf+Zu", **short)
    Scenario(dist="Cf+Zu", zu_time=0.995, **short)  # acts over the last interval [0.995, 1.0)
    with pytest.raises(ConfigError, match="Zu would never act"):
        Scenario(dist="Cf+Zu", zu_time=0.996, **short)
    for key, value in (("zu_torque", 3.0), ("zu_joint", 0), ("zu_time", 0.3)):
        with pytest.raises(ConfigError, match=f"^{key}: set to .* dist 'Cf' has no Zu, so it would not act"):
            Scenario(**{key: value})
    assert Scenario(dist="Cf").zu_torque == 4.0
    with pytest.raises(ConfigError, match=r"^payload_distance: .* dist 'Cf\+P1' carries no payload"):
        Scenario(dist="Cf+P1", payload_distance=0.1)  # the EDDM's P1 is a lumped set, not a point mass
    assert Scenario(dist="payload:1", payload_distance=0.1).payload == (1.0, 0.1)


def test_change_times_are_distinct_and_t_end_whole_samples():
    """Two changes at one time, or a t_end between samples (0.0123 s was rounded to 0.010 s), are errors."""
    with pytest.raises(ConfigError, match="^t_changes: must be strictly increasing"):
        Scenario(t_changes=(0.1, 0.1))
    between = r"^t_end: must be a whole number of samples of Tc = 0.005 s, got 0.0123 s \(2.46 samples\)"
    with pytest.raises(ConfigError, match=between):
        Scenario(t_end=0.0123, t_changes=(0.001,), levels=((0, 0), (1, 1)))
    with pytest.raises(ConfigError, match="the nearest are 0.005 s"):
        Scenario(t_end=0.001, t_changes=(0.0,), levels=((0, 0), (1, 1)))
    assert Scenario(Tc=0.0075, t_end=0.6, t_changes=(0.05,), levels=((0, 0), (1, 1))).n_samples == 80
