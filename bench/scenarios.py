"""Scenarios of §3.1: reference trajectories, disturbances, sampling period, delay and plant."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models.errors import ConfigError
from models.params import NOMINAL, P1, LumpedParams

REFERENCES = ("cubic", "step")
DISTURBANCES = ("Cf", "Cf+Zu", "Cf+P1", "payload:KG")
PLANTS = ("mujoco", "euler")
DIST_ALIASES = {"none": "Cf", "Zu": "Cf+Zu", "P1": "Cf+P1"}
"""The paper's CTC-table names for the same plants (its CTC model contains Coulomb friction)."""

DEFAULT_LEVELS = ((0.0, 0.0), (1.13, 1.10), (1.05, 2.86))
"""Reference levels [rad] (ASSUMPTIONS.md §1: inferred, not given by the paper)."""
DEFAULT_N = {0.01: 12, 0.005: 18, 0.0025: 26}
"""The paper's prediction horizon for each sampling period (Table 5)."""


def default_horizon(Tc: float) -> int:
    """The paper's N for Tc in {0.01, 0.005, 0.0025} s, else ceil(0.09 s / Tc)."""
    for tc, n in DEFAULT_N.items():
        if abs(Tc - tc) < 1e-12:
            return n
    return max(1, math.ceil(0.09 / Tc - 1e-9))


def canonical_disturbance(name: str) -> str:
    """Map a disturbance name (or the paper's CTC alias) to its canonical form, or raise."""
    name = DIST_ALIASES.get(name, name)
    if name in ("Cf", "Cf+Zu", "Cf+P1"):
        return name
    if name.startswith("payload:"):
        try:
            mass = float(name.split(":", 1)[1])
        except ValueError:
            mass = math.nan
        if not (math.isfinite(mass) and mass >= 0.0):
            raise ConfigError(
                f"dist: payload mass must be a number >= 0 [kg], as in payload:1.0, got {name!r}"
            )
        return f"payload:{mass:g}"
    valid = ", ".join(DISTURBANCES + tuple(DIST_ALIASES))
    raise ConfigError(f"dist: unknown disturbance {name!r}; valid: {valid}")


def parse_delay(value: str | int, Tc: float) -> int:
    """'0', 'Tc' (one sample) or an integer number of samples d >= 0."""
    if isinstance(value, int) and not isinstance(value, bool):
        d = value
    elif isinstance(value, str) and value.strip() in ("Tc", "tc"):
        d = 1
    else:
        try:
            d = int(str(value).strip())
        except ValueError:
            raise ConfigError(
                f"delay: must be 0, Tc or a whole number of samples >= 0, got {value!r}"
            ) from None
    if d < 0:
        raise ConfigError(f"delay: must be 0, Tc or a whole number of samples >= 0, got {value!r}")
    return d


def parse_levels(text: str) -> tuple[tuple[float, float], ...]:
    """Parse levels written as 'q1,q2;q1,q2;...' [rad]."""
    try:
        levels = tuple(tuple(float(v) for v in part.split(",")) for part in text.split(";"))
    except ValueError:
        levels = ()
    if len(levels) < 2 or any(len(lv) != 2 or not all(map(math.isfinite, lv)) for lv in levels):
        raise ConfigError(
            f"levels: must be at least two 'q1,q2' pairs [rad] separated by ';', e.g. "
            f"'0,0;1.13,1.10;1.05,2.86', got {text!r}"
        )
    return levels  # type: ignore[return-value]


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment of §3.1 (everything but the controller)."""

    ref: str = "cubic"
    """Reference shape: 'cubic' (0.5 s cubic moves) or 'step'."""
    dist: str = "Cf"
    """Disturbance: 'Cf', 'Cf+Zu', 'Cf+P1' or 'payload:KG' (aliases none, Zu, P1)."""
    Tc: float = 0.005
    """Controller sampling period [s]; an integer multiple of Tp."""
    delay: int = 0
    """Computational delay in samples (1 = the paper's tau_u = Tc)."""
    plant: str = "mujoco"
    """Simulated plant: 'mujoco' (MJCF) or 'euler' (the paper's explicit Euler)."""
    levels: tuple[tuple[float, float], ...] = DEFAULT_LEVELS
    """Reference levels [rad]: the start and the target after each change."""
    t_changes: tuple[float, ...] = (0.15, 1.5)
    """Times of the reference changes [s]."""
    t_move: float = 0.5
    """Duration of one cubic move [s]."""
    t_end: float = 2.5
    """Simulation horizon [s]."""
    zu_torque: float = 4.0
    """Zu: torque added to joint 2 [N m]."""
    zu_time: float = 1.25
    """Zu: time from which the torque acts [s]."""
    payload_distance: float | None = None
    """payload:KG: distance of the point mass from joint 2 [m] (None = the model's default)."""
    Tp: float = 1e-4
    """Plant integration step [s]."""

    def __post_init__(self) -> None:
        if self.ref not in REFERENCES:
            raise ConfigError(f"ref: unknown reference {self.ref!r}; valid: {', '.join(REFERENCES)}")
        object.__setattr__(self, "dist", canonical_disturbance(self.dist))
        if self.plant not in PLANTS:
            raise ConfigError(f"plant: unknown plant {self.plant!r}; valid: {', '.join(PLANTS)}")
        if not (math.isfinite(self.Tc) and 0.0 < self.Tc <= 0.1):
            raise ConfigError(f"tc: must be a number in (0, 0.1] [s], got {self.Tc!r}")
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise ConfigError(f"delay: must be a whole number of samples >= 0, got {self.delay!r}")
        for name in ("t_end", "t_move", "Tp"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}: must be a finite number > 0 [s], got {value!r}")
        for name in ("zu_torque", "zu_time"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name}: must be a finite number, got {getattr(self, name)!r}")
        if len(self.levels) != len(self.t_changes) + 1:
            raise ConfigError(
                f"levels: need {len(self.t_changes) + 1} levels for {len(self.t_changes)} reference "
                f"changes (set the change times with --changes / t_changes), got {len(self.levels)}"
            )
        if list(self.t_changes) != sorted(self.t_changes) or any(
            not (0.0 <= t < self.t_end) for t in self.t_changes
        ):
            raise ConfigError(f"t_changes: must be increasing times in [0, t_end), got {self.t_changes!r}")

    # -- derived ------------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        """Number of control samples Nsym over the horizon."""
        return int(round(self.t_end / self.Tc))

    @property
    def plant_params(self) -> LumpedParams:
        """Lumped parameters of the simulated plant (not of the controllers' model)."""
        return P1 if self.dist == "Cf+P1" else NOMINAL

    @property
    def payload(self) -> tuple[float, float] | None:
        """(mass [kg], distance [m]) of a physical payload, or None."""
        if not self.dist.startswith("payload:"):
            return None
        from models.mjcf import DEFAULT_PAYLOAD_DISTANCE

        r = DEFAULT_PAYLOAD_DISTANCE if self.payload_distance is None else self.payload_distance
        return (float(self.dist.split(":", 1)[1]), float(r))

    def external_torque(self, t: float) -> tuple[float, float]:
        """External joint torque acting from time t over the next control interval [N m]."""
        if self.dist == "Cf+Zu" and t >= self.zu_time - 1e-9:
            return (0.0, self.zu_torque)
        return (0.0, 0.0)

    def reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity and acceleration at times t, each (len(t), 2).

        Cubic: ``q = a + (b - a)(3 s^2 - 2 s^3)``, ``s = (t - t0) / t_move`` clipped to [0, 1].
        Step: ``q`` jumps at t0; velocity and acceleration are zero.
        """
        t = np.asarray(t, dtype=float)
        levels = np.asarray(self.levels, dtype=float)
        q = np.repeat(levels[:1], len(t), axis=0)
        qd = np.zeros_like(q)
        qdd = np.zeros_like(q)
        for i, t0 in enumerate(self.t_changes):
            delta = levels[i + 1] - levels[i]
            if self.ref == "step":
                q += np.where((t >= t0 - 1e-12)[:, None], delta, 0.0)
                continue
            T = self.t_move
            s = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
            inside = ((t > t0) & (t < t0 + T))[:, None]
            q += delta * (3 * s**2 - 2 * s**3)
            qd += np.where(inside, delta * (6 * s - 6 * s**2) / T, 0.0)
            qdd += np.where(inside, delta * (6 - 12 * s) / T**2, 0.0)
        return q, qd, qdd

    def label(self) -> str:
        """A short human-readable description."""
        d = {0: "0", 1: "Tc"}.get(self.delay, f"{self.delay}")
        return f"{self.ref} {self.dist} Tc={self.Tc:g} delay={d} plant={self.plant}"
