"""Robots by name: ``eddm`` (the paper's arm), ``menagerie:NAME[/ENTRY]`` and ``mjcf:PATH`` (any torque-driven arm).

A :class:`Robot` ties together what the harness needs of an arm: its joints and torque limits,
the controllers' nominal model (:class:`models.robot.RobotModel`), plants with disturbances
applied (MuJoCo or the paper's Euler scheme), a default reference and a default disturbance set.

Defaults for an arm other than the EDDM (documented in the README, "A new arm"):

- reference levels: ``home``, then ``home + min(0.3 rad, a quarter of the half range)``, then
  ``home - min(0.2 rad, 0.15 of the half range)`` per joint (pi as the half range where
  unlimited), each target at least 10 % of the range away from the joint limits (hard stops);
  the moves are cubic over 0.5 s (or steps) at 0.15 s and 1.5 s, as the paper's;
- ``Cf``: Coulomb friction of ``CF_FRACTION`` of each joint's torque limit added to the plant
  (the controllers' MPC model has viscous friction only, as the paper's);
- ``Zu``: an external torque of ``ZU_FRACTION`` of the joint's torque limit on joint
  ``zu_joint`` (default: the second joint, the most loaded one) from 1.25 s;
- ``P1`` / ``payload:KG``: a point mass (1 kg for P1) on the last body, ``PAYLOAD_OFFSET`` along
  its z axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from models.eddm.params import NOMINAL, P1, LumpedParams
from models.errors import ConfigError
from models.robot import RobotModel

CF_FRACTION = 0.03
"""Coulomb friction added by ``Cf`` on an MJCF arm, as a fraction of each joint's torque limit."""
ZU_FRACTION = 0.25
"""External torque of ``Zu`` on an MJCF arm, as a fraction of that joint's torque limit (EDDM: 4/15)."""
LEVEL_UP = 0.3  # [rad]
"""First reference move of an MJCF arm's default reference, per joint [rad] (see Robot.default_levels)."""
LEVEL_DOWN = 0.2  # [rad]
"""The second move goes this far below home [rad]."""
LIMIT_MARGIN = 0.1
"""Default targets stay this fraction of the joint range away from each limit."""
PAYLOAD_OFFSET = 0.05  # [m]
"""Payload position on an MJCF arm's last body, along its z axis [m]."""


@dataclass(frozen=True)
class PlantSpec:
    """What a scenario asks of a plant."""

    kind: str = "mujoco"
    """'mujoco' or 'euler'."""
    lumped: LumpedParams | None = None
    """EDDM only: the plant's lumped parameters (P1); None = nominal."""
    payload_mass: float = 0.0
    """Point mass on the last body [kg]."""
    payload_distance: float | None = None
    """Its distance [m] (EDDM: from joint 2 along link 2; an arm: along the last body's z); None = default."""
    coulomb: bool = False
    """MJCF arms: add Coulomb friction CF_FRACTION * u_max (the EDDM plant always has its own)."""
    Tp: float = 1e-4
    """Plant substep [s]."""


class Robot:
    """An arm the harness can run: name, joints, limits, nominal model, plants and defaults."""

    key: str
    """Canonical name, e.g. 'eddm' or 'menagerie:franka_emika_panda/panda_nohand'."""
    name: str
    """Short label."""
    n: int
    joint_names: tuple[str, ...]
    u_max: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    home: np.ndarray
    """Default start configuration [rad] (n,)."""
    is_eddm: bool = False

    def controller_model(self) -> RobotModel:
        """The controllers' nominal model."""
        raise NotImplementedError

    def make_plant(self, spec: PlantSpec):  # noqa: ANN201 - a models.plants.Plant
        """A plant with the requested disturbances applied."""
        raise NotImplementedError

    def default_levels(self) -> tuple[tuple[float, ...], ...]:
        """Start and two targets [rad], each (n,): ``home``, ``home + UP``, ``home - DOWN``.

        ``UP = min(LEVEL_UP, 0.25 half_range)``, ``DOWN = min(LEVEL_DOWN, 0.15 half_range)`` per
        joint, each target clipped to the joint range shrunk by LIMIT_MARGIN of the range on both
        sides, so that no target sits on a joint limit (a hard stop in the plant).
        """
        rng = self.q_max - self.q_min
        finite = np.isfinite(rng)
        half = np.where(finite, 0.5 * np.where(finite, rng, 0.0), math.pi)
        lo = np.where(finite, self.q_min + LIMIT_MARGIN * np.where(finite, rng, 0.0), -math.inf)
        hi = np.where(finite, self.q_max - LIMIT_MARGIN * np.where(finite, rng, 0.0), math.inf)
        a = self.home
        b = np.clip(a + np.minimum(LEVEL_UP, 0.25 * half), lo, hi)
        c = np.clip(a - np.minimum(LEVEL_DOWN, 0.15 * half), lo, hi)
        return tuple(tuple(float(v) for v in lv) for lv in (a, b, c))

    def default_zu(self, joint: int | None = None) -> tuple[int, float]:
        """(joint index, torque [N m]) of the ``Zu`` disturbance: ZU_FRACTION of the limit of the joint it acts on.

        ``joint``: the joint it acts on (index from 0); None = the second joint (the first of a 1-joint arm).
        """
        j = (1 if self.n > 1 else 0) if joint is None else int(joint)
        return j, float(ZU_FRACTION * self.u_max[j])

    def default_payload_distance(self) -> float:
        """Default payload distance [m]."""
        return PAYLOAD_OFFSET

    def check_vector(self, values: Sequence[float], field: str, unit: str = "") -> tuple[float, ...]:
        """``values`` as n finite floats, or a ConfigError naming the field and n."""
        try:
            out = tuple(float(v) for v in values)
        except (TypeError, ValueError):
            out = ()
        if len(out) != self.n or not all(math.isfinite(v) for v in out):
            raise ConfigError(f"{field}: needs {self.n} finite numbers (one per joint of {self.key}){unit}, got {values!r}")
        return out


class EddmRobot(Robot):
    """The paper's two-link direct-drive arm (``models/eddm.xml`` and the analytic model)."""

    def __init__(self) -> None:
        self.key = "eddm"
        self.name = "eddm"
        self.n = 2
        self.joint_names = ("shoulder", "elbow")
        self.u_max = np.array(NOMINAL.u_max)
        self.q_min = np.full(2, -math.inf)
        self.q_max = np.full(2, math.inf)
        self.home = np.zeros(2)
        self.is_eddm = True

    def controller_model(self) -> RobotModel:
        """The paper's analytic model with the nominal parameters."""
        from models.eddm.analytic import EddmAnalytic

        return EddmAnalytic(NOMINAL)

    def make_plant(self, spec: PlantSpec):  # noqa: ANN201
        """``models/eddm.xml`` (or the Euler scheme) with the lumped set and the payload of ``spec``."""
        from models.eddm.mjcf import DEFAULT_PAYLOAD_DISTANCE
        from models.plants import make_plant

        params = spec.lumped or NOMINAL
        payload = None
        if spec.payload_mass:
            r = DEFAULT_PAYLOAD_DISTANCE if spec.payload_distance is None else spec.payload_distance
            payload = (float(spec.payload_mass), float(r))
        return make_plant(spec.kind, params, payload=payload, Tp=spec.Tp)


class ArmRobot(Robot):
    """An MJCF arm driven by joint torques (:mod:`models.arms`), with a Pinocchio model for the controllers."""

    def __init__(self, arm) -> None:  # noqa: ANN001 - a models.arms.MjcfArm
        self.arm = arm
        self.key = arm.key
        self.name = arm.name
        self.n = arm.n
        self.joint_names = tuple(arm.joint_names)
        self.u_max = np.asarray(arm.u_max, dtype=float)
        self.q_min = np.asarray(arm.q_min, dtype=float)
        self.q_max = np.asarray(arm.q_max, dtype=float)
        self.home = np.asarray(arm.home, dtype=float)
        self._model: RobotModel | None = None

    def controller_model(self) -> RobotModel:
        """The Pinocchio model built from the same (converted) MJCF as the plant."""
        if self._model is None:
            self._model = self.arm.controller_model()
        return self._model

    def make_plant(self, spec: PlantSpec):  # noqa: ANN201
        """The converted MJCF with payload and added Coulomb friction through MjSpec."""
        from models.plants import EulerPlant, MujocoPlant

        if spec.lumped is not None:
            raise ConfigError(f"dist: a lumped parameter set (P1) exists only for eddm; use payload:KG on {self.key}")
        extra = CF_FRACTION * self.u_max if spec.coulomb else None
        if spec.kind == "euler":
            if spec.payload_mass or extra is not None:
                raise ConfigError(
                    f"plant: the euler plant of {self.key} takes no payload or added friction; use --plant mujoco"
                )
            return EulerPlant(self.controller_model(), Tp=spec.Tp)
        if spec.kind != "mujoco":
            raise ConfigError(f"plant: unknown kind {spec.kind!r}; valid: mujoco, euler")
        payload = None
        if spec.payload_mass:
            r = self.default_payload_distance() if spec.payload_distance is None else spec.payload_distance
            payload = (float(spec.payload_mass), (0.0, 0.0, float(r)))
        model = self.arm.plant_model(payload=payload, extra_coulomb=extra)
        return MujocoPlant(model, self.joint_names, self.arm.actuator_names, self.u_max, Tp=spec.Tp)


ROBOT_FORMS = ("eddm", "menagerie:NAME[/ENTRY]", "mjcf:PATH")
"""The accepted forms of --robot."""


@cache
def load_robot(key: str) -> Robot:
    """The robot named ``key`` (see :data:`ROBOT_FORMS`); a ConfigError naming ``robot`` otherwise."""
    if not isinstance(key, str) or not key.strip():
        raise ConfigError(f"robot: must be one of {', '.join(ROBOT_FORMS)}, got {key!r}")
    key = key.strip()
    if key == "eddm":
        return EddmRobot()
    if key.startswith(("menagerie:", "mjcf:")):
        from models.arms import load_arm

        return ArmRobot(load_arm(key))
    raise ConfigError(f"robot: unknown robot {key!r}; valid forms: {', '.join(ROBOT_FORMS)}")


__all__ = ["CF_FRACTION", "P1", "PAYLOAD_OFFSET", "ROBOT_FORMS", "ZU_FRACTION", "PlantSpec", "Robot", "load_robot"]
