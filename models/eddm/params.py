"""Lumped parameters of the EDDM arm (the paper's p1..p5, friction and torque limits)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from models.errors import ConfigError

GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class LumpedParams:
    """Lumped parameters of the model (1), (33)-(36).

    The inertia matrix is ``M = [[p1 + 2 p3 cos q2, p2 + p3 cos q2], [p2 + p3 cos q2, p2]]``
    and the gravity vector ``g = [p4 sin q1 + p5 sin(q1+q2), p5 sin(q1+q2)]``.
    """

    p1: float = 2.352
    """Lumped inertia [N m s^2]."""
    p2: float = 0.102
    """Lumped inertia of link 2 about joint 2 [N m s^2]."""
    p3: float = 0.084
    """Coupling inertia m2 l1 lc2 [N m s^2]."""
    p4: float = 38.466
    """Gravity coefficient of joint 1 [N m]."""
    p5: float = 1.825
    """Gravity coefficient of link 2 [N m]."""
    fv1: float = 2.288
    """Viscous friction of joint 1 [N m s]."""
    fv2: float = 0.175
    """Viscous friction of joint 2 [N m s]."""
    fc1_pos: float = 7.17
    """Coulomb friction of joint 1 for positive velocity [N m]."""
    fc1_neg: float = 8.05
    """Coulomb friction of joint 1 for negative velocity [N m]."""
    fc2: float = 1.734
    """Coulomb friction of joint 2 [N m]."""
    u_max: tuple[float, float] = (200.0, 15.0)
    """Torque limits |u_i| <= u_max_i [N m]."""
    name: str = "nominal"
    """A label for reports."""

    def __post_init__(self) -> None:
        for field in ("p1", "p2", "p3", "p4", "p5"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{field}: must be a finite number > 0, got {value!r}")
        for field in ("fv1", "fv2", "fc1_pos", "fc1_neg", "fc2"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{field}: must be a finite number >= 0, got {value!r}")
        if len(self.u_max) != 2 or not all(math.isfinite(v) and v > 0 for v in self.u_max):
            raise ConfigError(f"u_max: must be two finite numbers > 0 [N m], got {self.u_max!r}")
        object.__setattr__(self, "u_max", (float(self.u_max[0]), float(self.u_max[1])))
        # M(q) is positive definite for every q2 iff p2 > 0 and det > 0 at cos q2 = +-1.
        for c in (-1.0, 1.0):
            det = (self.p1 + 2 * self.p3 * c) * self.p2 - (self.p2 + self.p3 * c) ** 2
            if det <= 0.0:
                raise ConfigError(
                    "p1..p3: M(q) must be positive definite for every q2 "
                    f"(det = {det:.3g} at cos q2 = {c:+.0f}); increase p1 or reduce p3"
                )

    @property
    def fv(self) -> tuple[float, float]:
        """Viscous friction coefficients (fv1, fv2) [N m s]."""
        return (self.fv1, self.fv2)

    @property
    def l1(self) -> float:
        """Length of link 1 implied by the exact mapping, l1 = g p3 / p5 [m]."""
        return GRAVITY * self.p3 / self.p5

    def replace(self, **changes: object) -> LumpedParams:
        """A copy with some fields changed (unknown fields are an error)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown parameter; valid: {', '.join(sorted(names))}")
        return dataclasses.replace(self, **changes)


NOMINAL = LumpedParams()
"""The paper's nominal parameters (§3.1)."""

P1 = LumpedParams(p1=2.596, p2=0.144, p3=0.154, p4=42.88, p5=3.351, name="P1")
"""The paper's parametric disturbance P1 (1 kg added at the end of link 2), friction unchanged."""


def with_payload(params: LumpedParams, mass: float, distance: float) -> LumpedParams:
    """Lumped parameters of the arm carrying a point mass on link 2.

    Parameters
    ----------
    params : the unloaded arm; its link-1 length is ``params.l1`` [m].
    mass : payload mass m >= 0 [kg].
    distance : distance of the payload from joint 2 along link 2 [m].

    A point mass m at distance r from joint 2 adds ``m (l1^2 + r^2)`` to p1, ``m r^2`` to p2,
    ``m l1 r`` to p3, ``g m l1`` to p4 and ``g m r`` to p5.
    """
    if not (math.isfinite(mass) and mass >= 0.0):
        raise ConfigError(f"payload mass: must be a finite number >= 0 [kg], got {mass!r}")
    if not (math.isfinite(distance) and distance > 0.0):
        raise ConfigError(f"payload distance: must be a finite number > 0 [m], got {distance!r}")
    l1, r = params.l1, distance
    return params.replace(
        p1=params.p1 + mass * (l1 * l1 + r * r),
        p2=params.p2 + mass * r * r,
        p3=params.p3 + mass * l1 * r,
        p4=params.p4 + GRAVITY * mass * l1,
        p5=params.p5 + GRAVITY * mass * r,
        name=f"{params.name}+payload({mass:g} kg @ {distance:g} m)",
    )
