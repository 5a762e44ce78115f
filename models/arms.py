"""Any MJCF arm driven by joint torques (``menagerie:NAME[/ENTRY]`` or ``mjcf:PATH``), servos made motors.

:func:`load_arm` reads an arm, checks that it is a rigid chain of actuated hinge/slide joints
that the controllers' model (1) describes exactly, and returns an :class:`MjcfArm`: the joints,
torque limits, ranges and home pose, plus :meth:`MjcfArm.plant_model` (the MuJoCo plant, with an
optional payload and extra Coulomb friction) and :meth:`MjcfArm.controller_model` (the nominal
:class:`models.pinocchio_model.PinocchioModel` of the same file). Every failure is a
:class:`models.errors.ConfigError` with a one-line message that starts ``robot:``.

Keys
----
- ``menagerie:NAME[/ENTRY]``: a MuJoCo Menagerie model through the ``mujoco_menagerie`` package
  (``MENAGERIE_ROOT`` points it at a local copy, else it downloads once into its cache). Without
  ENTRY, :data:`DEFAULT_ENTRIES` gives the arm-only entry of the seven arms checked here (the
  ones without a gripper), and the package's ``default_model`` for any other robot.
- ``mjcf:PATH``: a user's own MJCF file (relative paths from the working directory).
Loaded arms are cached by key (and by the file's path, size and modification time).

Choices, each to keep the plant and the controllers' model the same arm
------------------------------------------------------------------------
- **Torque motors.** Every actuator is replaced by a direct torque motor on its joint
  (``set_to_motor``: gain 1, no bias, no activation dynamics, gear 1, no actuator-level damping
  or armature), with ``ctrlrange = forcerange = [-u_max, u_max]`` and both limits on, so that
  ``ctrl`` is the joint torque [N m] (or force [N]). The servos' gains, damping and bias go
  with them. The motors are re-created in the joints' qpos order: ``ctrl[i]`` drives
  ``joint_names[i]``. They keep the servos' names (an unnamed one becomes ``<joint>_motor``).
  Keyframes keep ``qpos``/``qvel``; their ``ctrl`` (the servos' position targets) is zeroed.
- **Torque limits** ``u_max``, per joint: the smaller of the actuator's ``forcerange`` (times
  ``|gear|``) and the joint's ``actfrcrange``, whichever exist; an asymmetric range gives the
  smaller magnitude. With neither, :data:`DATASHEET_TORQUE_LIMITS` (by MJCF model name and joint
  name); with none of the three a ConfigError asks for a ``forcerange``.
- **Contacts are disabled** in the plant (``<flag contact="disable"/>``): the controllers' model
  has no contacts, the Menagerie arm files have no floor, and the only contacts left would be
  self-collisions of the collision geoms, which would act as unmodelled disturbances. Joint
  limits are not contacts and stay active (hard stops at ``q_min``/``q_max``).
- **Refused** (a ConfigError, never a silently different model): gravity compensation
  (``gravcomp``), equality constraints, tendons, flexes, plugins, free and ball joints, joints
  without exactly one actuator, actuators that drive anything other than one hinge/slide joint
  (grippers, tendons, sites), joint springs (``stiffness``, ``springdamper``, plasticity),
  nonlinear damping, a joint ``ref`` other than 0, actuator-level ``damping``/``armature``,
  fluid forces (``density``/``viscosity``), disabled damping, friction loss or actuation
  flags, unnamed joints.
- **Friction.** The joints' ``damping`` is the viscous friction ``fv`` [N m s] and their
  ``frictionloss`` the Coulomb friction ``fc`` [N m], in both models; ``extra_coulomb`` adds to
  the plant's ``frictionloss`` only (an unmodelled disturbance).
- **Payload.** A point mass (with a tiny regularising inertia :data:`PAYLOAD_INERTIA` about each
  axis) in a joint-less body rigidly attached to :attr:`MjcfArm.payload_body`, the body that
  carries the last joint (the distal link; a payload at the flange is given in its frame).
- **The controllers' model is built from the original file**, not from ``MjSpec.to_xml()`` of the
  converted spec: the conversion changes only actuators, keyframe controls and the contact flag,
  none of which Pinocchio reads, while ``to_xml`` writes numbers with 6 significant digits (the
  Panda's M moves by 7e-5). :meth:`MjcfArm.controller_model` checks the result against the
  converted MuJoCo plant (M and C qd + g at several states, relative 1e-9) and takes the
  friction coefficients from the plant.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from models.errors import ConfigError
from models.files import check_regular_file

if TYPE_CHECKING:
    from models.pinocchio_model import PinocchioModel

__all__ = [
    "DATASHEET_TORQUE_LIMITS",
    "DEFAULT_ENTRIES",
    "MAX_TORQUE_LIMIT",
    "PAYLOAD_INERTIA",
    "MjcfArm",
    "clear_cache",
    "load_arm",
]

DEFAULT_ENTRIES: dict[str, str] = {
    "franka_emika_panda": "panda_nohand",
    "kuka_iiwa_14": "iiwa14",
    "kinova_gen3": "gen3",
    "ufactory_xarm7": "xarm7_nohand",
    "universal_robots_ur5e": "ur5e",
    "universal_robots_ur10e": "ur10e",
    "ufactory_lite6": "lite6",
}
"""The arm-only entry of each Menagerie arm checked here (the seven shipped for offline tests)."""

DATASHEET_TORQUE_LIMITS: dict[str, dict[str, float]] = {
    # KUKA LBR iiwa 14 R820 data sheet, maximum torque per axis A1..A7 [N m]. Menagerie's
    # iiwa14.xml has position servos without forcerange.
    "iiwa14": {
        "joint1": 320.0,
        "joint2": 320.0,
        "joint3": 176.0,
        "joint4": 176.0,
        "joint5": 110.0,
        "joint6": 40.0,
        "joint7": 40.0,
    },
}
"""Torque limits [N m] by MJCF model name and joint name, used where the file gives none."""

MENAGERIE_HINT = "to work offline, export MENAGERIE_ROOT=<a local copy of the mujoco_menagerie repository>"
"""What to do when a Menagerie arm cannot be downloaded (said wherever one is skipped or fails)."""

MAX_TORQUE_LIMIT = 1e6
"""Largest joint torque limit accepted [N m] ([N] for a slide joint): the scenarios' bound on an external
torque, so that a forcerange of 1e300 is named here and not later as the Zu torque derived from it."""

PAYLOAD_INERTIA = 1e-8
"""Rotational inertia of the payload point mass about its centre, each axis [kg m^2]."""

PAYLOAD_BODY = "payload_point_mass"
"""Name of the body that carries the payload in :meth:`MjcfArm.plant_model`."""

_VERIFY_TOL = 1e-9
"""Relative tolerance of the Pinocchio-against-MuJoCo check in :meth:`MjcfArm.controller_model`."""

_CACHE: dict[tuple[str, str, int, int], MjcfArm] = {}

_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
_JOINT_TRN = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
_JOINT_TYPES = {int(v): k.removeprefix("mjJNT_").lower() for k, v in mujoco.mjtJoint.__members__.items()}
_TRN_TYPES = {int(v): k.removeprefix("mjTRN_").lower() for k, v in mujoco.mjtTrn.__members__.items()}


def _readonly(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


@dataclass(frozen=True, eq=False)
class MjcfArm:
    """An MJCF arm whose every joint is driven by one torque motor (see the module docstring).

    Built by :func:`load_arm`; the arrays are read-only. The methods build fresh objects on
    every call (a spec, a compiled plant, a Pinocchio model with its own buffers).
    """

    key: str
    """The canonical key: ``menagerie:NAME/ENTRY`` or ``mjcf:/absolute/path.xml``."""
    name: str
    """Label for reports: ``menagerie:NAME`` (``/ENTRY`` if not the default) or ``mjcf:STEM``."""
    source: Path
    """The MJCF file as read (the file Pinocchio reads)."""
    model_name: str
    """The MJCF ``<mujoco model=...>`` name."""
    n: int
    """Number of joints (= motors)."""
    joint_names: tuple[str, ...]
    """The actuated hinge/slide joints in MuJoCo's qpos order (the order of q)."""
    actuator_names: tuple[str, ...]
    """The torque motors, one per joint in the same order (the order of ``ctrl``)."""
    u_max: np.ndarray
    """Torque limits |u_j| <= u_max_j [N m] ([N] for a slide joint), (n,)."""
    u_max_source: tuple[str, ...]
    """Where each limit comes from: 'forcerange', 'actfrcrange' or 'datasheet'."""
    q_min: np.ndarray
    """Lower joint limits [rad] ([m] for a slide joint), (n,); -inf where unlimited."""
    q_max: np.ndarray
    """Upper joint limits, (n,); +inf where unlimited."""
    home: np.ndarray
    """Home pose, (n,): the 'home' keyframe, else the middle of each range (0 if unlimited)."""
    payload_body: str
    """The body that carries the last joint (where :meth:`plant_model` attaches a payload)."""
    fv: np.ndarray
    """Viscous friction, the joints' damping [N m s], (n,)."""
    fc: np.ndarray
    """Coulomb friction, the joints' frictionloss [N m], (n,)."""
    armature: np.ndarray
    """Rotor inertia on each joint [kg m^2], (n,)."""
    gravity: np.ndarray
    """Gravity [m/s^2], (3,) (zero if the file disables gravity)."""

    def __repr__(self) -> str:
        return f"MjcfArm({self.key!r}, n={self.n})"

    # -- MuJoCo ----------------------------------------------------------------------------------
    def spec(self) -> mujoco.MjSpec:
        """A fresh converted spec: torque motors in joint order, contacts disabled, key ctrl zeroed."""
        spec = _read_spec(self.source)
        for act in list(spec.actuators):
            spec.delete(act)
        for joint, act_name, limit in zip(self.joint_names, self.actuator_names, self.u_max, strict=True):
            act = spec.add_actuator()
            act.name = act_name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.target = joint
            act.set_to_motor()
            act.gear = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            act.ctrlrange = [-float(limit), float(limit)]
            act.forcerange = [-float(limit), float(limit)]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.inheritrange = 0.0
            act.damping = np.zeros_like(np.asarray(act.damping, dtype=float))
            act.armature = 0.0
        for key in spec.keys:
            key.ctrl = np.zeros(self.n)
            key.act = np.zeros(0)
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        return spec

    def mjcf_xml(self) -> str:
        """The converted spec as MJCF text (for reading or saving; ``to_xml`` keeps 6 digits)."""
        return self.spec().to_xml()

    def mjcf_path(self) -> Path:
        """The MJCF file Pinocchio reads (the original: the conversion changes nothing it reads)."""
        return self.source

    def plant_model(
        self,
        payload: tuple[float, Sequence[float]] | None = None,
        extra_coulomb: Sequence[float] | None = None,
    ) -> mujoco.MjModel:
        """The compiled MuJoCo plant of the converted arm.

        Parameters
        ----------
        payload : optional ``(mass [kg], position (3,) [m])``: a point mass rigidly attached to
            :attr:`payload_body` at ``position`` in that body's frame.
        extra_coulomb : optional (n,) [N m], >= 0: added to each joint's ``frictionloss``.
        """
        spec = self.spec()
        if extra_coulomb is not None:
            extra = _per_joint(extra_coulomb, self.n, "extra_coulomb", "[N m]")
            for joint, e in zip(self.joint_names, extra, strict=True):
                spec.joint(joint).frictionloss = float(spec.joint(joint).frictionloss) + float(e)
        if payload is not None:
            mass, pos = self._check_payload(payload)
            body = spec.body(self.payload_body)
            child = body.add_body()
            child.name = PAYLOAD_BODY
            child.pos = pos
            child.mass = mass
            child.ipos = [0.0, 0.0, 0.0]
            child.inertia = [PAYLOAD_INERTIA] * 3
            child.explicitinertial = True
        return _compile(spec, self.source)

    # -- the controllers' model ------------------------------------------------------------------
    def controller_model(self, payload: tuple[float, Sequence[float]] | None = None) -> PinocchioModel:
        """The nominal :class:`models.pinocchio_model.PinocchioModel` of this arm (needs Pinocchio).

        ``payload`` as in :meth:`plant_model` gives a model that knows the payload. Checked
        against :meth:`plant_model` (same payload) for M and ``C qd + g`` at several states.
        """
        from models.pinocchio_model import PinocchioModel

        pin_payload = None
        if payload is not None:
            mass, pos = self._check_payload(payload)
            pin_payload = (self.payload_body, mass, pos)
        model = PinocchioModel(
            self.source,
            self.joint_names,
            self.u_max,
            name=self.name,
            q_min=self.q_min,
            q_max=self.q_max,
            gravity=self.gravity,
            payload=pin_payload,
            payload_inertia=PAYLOAD_INERTIA,
        )
        model.fv = np.array(self.fv)
        model.fc_pos = np.array(self.fc)
        model.fc_neg = np.array(self.fc)
        self._verify(model, self.plant_model(payload=payload))
        return model

    def _verify(self, model: PinocchioModel, plant: mujoco.MjModel) -> None:
        """ConfigError unless Pinocchio's M and bias equal MuJoCo's at the home pose and random states."""
        data = mujoco.MjData(plant)
        rng = np.random.default_rng(7)
        M = np.zeros((self.n, self.n))
        lo = np.where(np.isfinite(self.q_min), self.q_min, -math.pi)
        hi = np.where(np.isfinite(self.q_max), self.q_max, math.pi)
        states = [(self.home, np.zeros(self.n))] + [
            (rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, self.n)) for _ in range(3)
        ]
        worst = 0.0
        for q, qd in states:
            data.qpos[:] = q
            data.qvel[:] = qd
            mujoco.mj_forward(plant, data)
            mujoco.mj_fullM(plant, data, M)
            bias = data.qfrc_bias
            worst = max(
                worst,
                float(np.max(np.abs(model.mass_matrix(q) - M)) / np.max(np.abs(M))),
                float(np.max(np.abs(model.bias(q, qd) - bias)) / max(np.max(np.abs(bias)), 1e-300)),
            )
        if not worst <= _VERIFY_TOL:
            raise ConfigError(
                f"robot: Pinocchio's model of {self.key} differs from MuJoCo's (relative error {worst:.1e} "
                f"in M or C qd + g); the file uses an MJCF feature Pinocchio's parser does not read"
            )

    def _check_payload(self, payload: Any) -> tuple[float, list[float]]:
        try:
            mass, pos = payload
            mass = float(mass)
            p = [float(v) for v in pos]
        except (TypeError, ValueError):
            raise ConfigError(f"payload: must be (mass [kg], position (3,) [m]), got {payload!r}") from None
        if not (math.isfinite(mass) and mass > 0.0) or len(p) != 3 or not all(map(math.isfinite, p)):
            raise ConfigError(f"payload: must be (mass > 0 [kg], 3 finite numbers [m]), got {payload!r}")
        if not self.payload_body:
            raise ConfigError(f"payload: the body that carries {self.joint_names[-1]!r} has no name; name it")
        return mass, p


# -- loading -------------------------------------------------------------------------------------
def load_arm(key: str) -> MjcfArm:
    """The arm named by ``key``: ``menagerie:NAME[/ENTRY]`` or ``mjcf:PATH`` (cached).

    Every failure is a ConfigError whose one-line message starts ``robot:``.
    """
    if not isinstance(key, str):
        raise ConfigError(f"robot: must be 'menagerie:NAME[/ENTRY]' or 'mjcf:PATH', got {key!r}")
    kind, sep, rest = key.partition(":")
    if not sep or kind not in ("menagerie", "mjcf") or not rest.strip():
        raise ConfigError(f"robot: must be 'menagerie:NAME[/ENTRY]' or 'mjcf:PATH', got {key!r}")
    rest = rest.strip()
    if kind == "menagerie":
        path, canonical, name = _menagerie_file(rest)
    else:
        try:
            path = Path(rest).expanduser().resolve()
        except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop (Python < 3.13)
            raise ConfigError(f"robot: cannot resolve the MJCF path {rest!r}: {_one_line(exc)}") from None
        if not os.path.lexists(path):
            raise ConfigError(f"robot: MJCF file {rest!r} does not exist (resolved to {str(path)!r})")
        check_regular_file(path, "robot")  # a FIFO or a device would block MuJoCo's parser
        canonical, name = f"mjcf:{path}", f"mjcf:{path.stem}"
    stat = path.stat()
    cache_key = (canonical, str(path), stat.st_size, stat.st_mtime_ns)
    arm = _CACHE.get(cache_key)
    if arm is None:
        arm = _inspect(path, canonical, name)
        _CACHE[cache_key] = arm
    return arm


def clear_cache() -> None:
    """Forgets every loaded arm."""
    _CACHE.clear()


def _menagerie_file(rest: str) -> tuple[Path, str, str]:
    """``(xml path, canonical key, report name)`` of ``NAME[/ENTRY]`` through ``mujoco_menagerie``."""
    try:
        import mujoco_menagerie as mm
    except ImportError:
        raise ConfigError(
            'robot: menagerie keys need the mujoco_menagerie package; pip install -e ".[arms]" '
            "(or pip install mujoco-menagerie)"
        ) from None
    robot_name, _, entry = rest.partition("/")
    try:
        robot = mm.get(robot_name)
    except mm.MenagerieError as exc:
        hint = getattr(exc, "suggestions", None)
        did_you_mean = f" (did you mean {hint[0]!r}?)" if hint else ""
        raise ConfigError(
            f"robot: unknown menagerie robot {robot_name!r}{did_you_mean}; checked arms: "
            f"{', '.join(DEFAULT_ENTRIES)}; any name of mujoco_menagerie.names() may work"
        ) from None
    default = DEFAULT_ENTRIES.get(robot_name, robot.default_model)
    entry = entry or default
    if entry not in robot.entry_names:
        raise ConfigError(
            f"robot: menagerie robot {robot_name!r} has no entry {entry!r}; "
            f"valid: {', '.join(robot.entry_names)}"
        )
    try:
        path = Path(robot.xml(entry))
    except (mm.MenagerieError, OSError) as exc:
        root = os.environ.get("MENAGERIE_ROOT")
        where = f"MENAGERIE_ROOT={root}" if root else "no MENAGERIE_ROOT set, download failed"
        raise ConfigError(
            f"robot: cannot get menagerie:{robot_name}/{entry} ({where}): {_one_line(exc)}; {MENAGERIE_HINT}"
        ) from None
    if not path.is_file():
        raise ConfigError(
            f"robot: menagerie:{robot_name}/{entry} has no file {str(path)!r} "
            f"(MENAGERIE_ROOT={os.environ.get('MENAGERIE_ROOT')!r} may hold only some entries; "
            "point it at a full copy of the mujoco_menagerie repository)"
        )
    name = f"menagerie:{robot_name}" if entry == default else f"menagerie:{robot_name}/{entry}"
    return path, f"menagerie:{robot_name}/{entry}", name


def _read_spec(path: Path) -> mujoco.MjSpec:
    from models.plants import _install_warning_handler

    _install_warning_handler()  # MuJoCo's parser warnings (a NaN in the file) would write MUJOCO_LOG.TXT
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # noqa: BLE001 - MuJoCo's parser errors become one line
        raise ConfigError(f"robot: MuJoCo cannot read {str(path)!r}: {_one_line(exc)}") from None


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"robot: MuJoCo cannot compile {str(path)!r}: {_one_line(exc)}") from None


def _per_joint(value: Any, n: int, field: str, unit: str) -> np.ndarray:
    try:
        arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (n,)), dtype=float)
    except (TypeError, ValueError):
        arr = np.full(n, np.nan)
    if not np.all(np.isfinite(arr) & (arr >= 0.0)):
        raise ConfigError(f"{field}: must be {n} finite numbers >= 0 {unit}, got {value!r}")
    return arr


def _name(m: mujoco.MjModel, obj: Any, i: int) -> str:
    return mujoco.mj_id2name(m, obj, i) or ""


def _inspect(path: Path, key: str, name: str) -> MjcfArm:
    """Checks the file (see the module docstring) and reads joints, limits and home pose."""
    spec = _read_spec(path)
    m = _compile(spec, path)
    where = path.name

    def refuse(what: str) -> ConfigError:
        return ConfigError(f"robot: {where}: {what}")

    for b in range(m.nbody):
        if m.body_gravcomp[b] != 0.0:
            raise refuse(
                f"body {_name(m, mujoco.mjtObj.mjOBJ_BODY, b)!r} has gravcomp={m.body_gravcomp[b]:g}; "
                "gravity "
                "compensation is not in the controllers' model: remove it"
            )
    if m.neq:
        names = [_name(m, mujoco.mjtObj.mjOBJ_EQUALITY, i) or f"#{i}" for i in range(m.neq)]
        raise refuse(
            f"has equality constraints {names} (a gripper or closed chain?); only open chains are supported"
        )
    if m.ntendon:
        raise refuse(
            f"has {m.ntendon} tendon(s) (a gripper?); tendons are not supported: use an arm-only entry"
        )
    for count, what in ((m.nflex, "flexes"), (m.nplugin, "plugins")):
        if count:
            raise refuse(f"has {count} {what}; not supported")
    if m.opt.density != 0.0 or m.opt.viscosity != 0.0:
        raise refuse(
            "has fluid forces (option density/viscosity); not in the controllers' model: set them to 0"
        )
    flags = int(m.opt.disableflags)
    for bit, field in (
        (mujoco.mjtDisableBit.mjDSBL_DAMPER, "damper"),
        (mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS, "frictionloss"),
        (mujoco.mjtDisableBit.mjDSBL_ACTUATION, "actuation"),
    ):
        if flags & int(bit):
            raise refuse(f"disables <flag {field}>; enable it (the controllers' model assumes it)")
    if m.njnt == 0:
        raise refuse("has no joints")

    joints = sorted(range(m.njnt), key=lambda j: m.jnt_qposadr[j])
    joint_names = []
    for j in joints:
        jname = _name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        jtype = int(m.jnt_type[j])
        label = repr(jname) if jname else f"#{j}"
        if jtype not in (_HINGE, _SLIDE):
            raise refuse(
                f"joint {label} is a {_JOINT_TYPES.get(jtype, jtype)} joint; only hinge and slide joints are "
                "supported (a floating base or ball joint?)"
            )
        if not jname:
            raise refuse(f"joint #{j} has no name; name every joint")
        dof = m.jnt_dofadr[j]
        if m.jnt_stiffness[j] != 0.0 or np.any(m.jnt_stiffnesspoly[j] != 0.0) or m.jnt_springyield[j] != 0.0:
            raise refuse(f"joint {label} has a spring (stiffness/springdamper/springyield); remove it")
        if np.any(m.dof_dampingpoly[dof] != 0.0):
            raise refuse(f"joint {label} has nonlinear damping; only linear damping is supported")
        if m.qpos0[m.jnt_qposadr[j]] != 0.0:
            raise refuse(f"joint {label} has ref={m.qpos0[m.jnt_qposadr[j]]:g}; only ref=0 is supported")
        joint_names.append(jname)

    by_joint: dict[int, list[int]] = {j: [] for j in joints}
    for a in range(m.nu):
        aname = _name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        label = repr(aname) if aname else f"#{a}"
        trn = int(m.actuator_trntype[a])
        if trn not in _JOINT_TRN:
            raise refuse(
                f"actuator {label} drives a {_TRN_TYPES.get(trn, trn)}; every actuator must drive one "
                "hinge/slide "
                "joint (a gripper? use an arm-only entry)"
            )
        if (
            m.actuator_armature[a] != 0.0
            or np.any(m.actuator_damping[a] != 0.0)
            or np.any(m.actuator_dampingpoly[a] != 0.0)
        ):
            raise refuse(
                f"actuator {label} has actuator-level damping or armature; put it on the joint instead"
            )
        by_joint[int(m.actuator_trnid[a, 0])].append(a)
    actuators, actuator_names = [], []
    used = {_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(m.nu)}
    for j, jname in zip(joints, joint_names, strict=True):
        acts = by_joint[j]
        if len(acts) != 1:
            names = [_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"#{a}" for a in acts]
            what = "no actuator" if not acts else f"{len(acts)} actuators {names}"
            raise refuse(f"joint {jname!r} has {what}; every joint needs exactly one actuator")
        aname = _name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, acts[0])
        if not aname:
            aname = f"{jname}_motor"
            while aname in used:
                aname += "_"
            used.add(aname)
        actuators.append(acts[0])
        actuator_names.append(aname)

    u_max, sources = [], []
    datasheet = DATASHEET_TORQUE_LIMITS.get(spec.modelname, {})
    for j, jname, a in zip(joints, joint_names, actuators, strict=True):
        candidates = []
        if m.actuator_forcelimited[a]:
            lo, hi = m.actuator_forcerange[a]
            candidates.append((abs(m.actuator_gear[a, 0]) * min(-lo, hi), "forcerange"))
        if m.jnt_actfrclimited[j]:
            lo, hi = m.jnt_actfrcrange[j]
            candidates.append((min(-lo, hi), "actfrcrange"))
        if not candidates and jname in datasheet:
            candidates.append((datasheet[jname], "datasheet"))
        if not candidates:
            raise refuse(f"no torque limit known for joint {jname!r}; give the actuator a forcerange")
        limit, source = min(candidates)
        if not (math.isfinite(limit) and limit > 0.0):
            raise refuse(
                f"joint {jname!r}: torque range from {source} must contain 0 inside, got limit {limit:g}"
            )
        if limit > MAX_TORQUE_LIMIT:
            raise refuse(
                f"joint {jname!r}: torque limit {limit:g} from {source} is beyond {MAX_TORQUE_LIMIT:g} "
                "[N m or N]; give the actuator its real forcerange"
            )
        u_max.append(float(limit))
        sources.append(source)

    limited = np.array([bool(m.jnt_limited[j]) for j in joints])
    rng = np.array([m.jnt_range[j] for j in joints])
    q_min = np.where(limited, rng[:, 0], -math.inf)
    q_max = np.where(limited, rng[:, 1], math.inf)
    k = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    if k >= 0:
        home = np.array([m.key_qpos[k, m.jnt_qposadr[j]] for j in joints])
    else:
        home = np.where(limited, 0.5 * (q_min + q_max), 0.0)
        home = np.where(np.isfinite(home), home, 0.0)

    dofs = [m.jnt_dofadr[j] for j in joints]
    gravity = np.zeros(3) if m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY) else m.opt.gravity
    arm = MjcfArm(
        key=key,
        name=name,
        source=path,
        model_name=spec.modelname,
        n=len(joints),
        joint_names=tuple(joint_names),
        actuator_names=tuple(actuator_names),
        u_max=_readonly(u_max),
        u_max_source=tuple(sources),
        q_min=_readonly(q_min),
        q_max=_readonly(q_max),
        home=_readonly(home),
        payload_body=_name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.jnt_bodyid[joints[-1]])),
        fv=_readonly(m.dof_damping[dofs]),
        fc=_readonly(m.dof_frictionloss[dofs]),
        armature=_readonly(m.dof_armature[dofs]),
        gravity=_readonly(gravity),
    )
    _check_conversion(arm)
    return arm


def _check_conversion(arm: MjcfArm) -> None:
    """The converted plant compiles and every actuator is a torque motor ``ctrl = joint torque``."""
    m = arm.plant_model()
    ok = m.nu == arm.n and m.na == 0
    for i, (joint, act) in enumerate(zip(arm.joint_names, arm.actuator_names, strict=True)):
        if not ok:
            break
        ok = (
            m.actuator(i).name == act
            and m.actuator_trnid[i, 0] == m.joint(joint).id
            and int(m.actuator_gaintype[i]) == int(mujoco.mjtGain.mjGAIN_FIXED)
            and m.actuator_gainprm[i, 0] == 1.0
            and int(m.actuator_biastype[i]) == int(mujoco.mjtBias.mjBIAS_NONE)
            and int(m.actuator_dyntype[i]) == int(mujoco.mjtDyn.mjDYN_NONE)
            and np.array_equal(m.actuator_gear[i], [1.0, 0, 0, 0, 0, 0])
            and np.array_equal(m.actuator_ctrlrange[i], [-arm.u_max[i], arm.u_max[i]])
            and np.array_equal(m.actuator_forcerange[i], [-arm.u_max[i], arm.u_max[i]])
            and bool(m.actuator_ctrllimited[i])
            and bool(m.actuator_forcelimited[i])
        )
    if not ok:
        raise ConfigError(
            f"robot: {arm.source.name}: converting the actuators to torque motors failed (MuJoCo API change?)"
        )
