"""The two simulated plants behind one interface, for any arm: MuJoCo, and the paper's explicit-Euler model.

Both hold the torque constant over a control interval of ``n`` substeps of ``Tp`` (zero-order
hold), clip it to the torque limits (as MuJoCo's ``ctrllimited`` actuators do) and add an
optional external joint torque that is not clipped. Both are deterministic: the same calls give
bit-identical states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np

from models.eddm.mjcf import build_model
from models.eddm.params import NOMINAL, LumpedParams, with_payload
from models.errors import ConfigError, EddmError
from models.robot import RobotModel
from models.validation import all_finite

TP_DEFAULT = 1e-4  # [s]
"""The paper's simulation step Tp [s]."""

_REL_TOL = 1e-9


@runtime_checkable
class Plant(Protocol):
    """A simulated arm of n joints advanced by zero-order-hold torque over whole control intervals."""

    dt: float
    """Simulation substep Tp [s]."""
    n: int
    """Number of joints."""
    u_max: np.ndarray
    """Torque limits [N m], (n,)."""

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (n,), velocities ``qd`` [rad/s] (n,) and time ``t`` [s]."""
        ...

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` substeps with motor torque ``u`` [N m] (n,) held constant.

        ``u`` is clipped to the torque limits; ``tau_ext`` [N m] (n,) is an external joint
        torque added after clipping (``None`` means zero).
        """
        ...

    @property
    def state(self) -> np.ndarray:
        """``[q; qd]`` ([rad], [rad/s]), (2n,)."""
        ...

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        ...


class PlantError(EddmError):
    """The simulation itself went wrong (e.g. MuJoCo reset its state after a numerical blow-up)."""


def substeps(Tc: float, Tp: float = TP_DEFAULT) -> int:
    """Number of plant substeps in one control period; the one check that Tc is a multiple of Tp.

    Parameters
    ----------
    Tc : control period [s].
    Tp : plant substep [s].
    """
    if not (math.isfinite(Tp) and Tp > 0.0):
        raise ConfigError(f"Tp: must be a finite number > 0 [s], got {Tp!r}")
    if not (math.isfinite(Tc) and Tc > 0.0):
        raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
    n = round(Tc / Tp)
    if n < 1 or abs(n * Tp - Tc) > _REL_TOL * Tc:
        raise ConfigError(f"Tc: must be an integer multiple of Tp = {Tp:g} s, got {Tc!r} s")
    return int(n)


def _check_tp(Tp: float) -> float:
    if not (math.isfinite(Tp) and Tp > 0.0):
        raise ConfigError(f"Tp: must be a finite number > 0 [s], got {Tp!r}")
    return float(Tp)


def _check_n(n_substeps: int) -> int:
    if type(n_substeps) is int and n_substeps >= 1:  # the common case, checked first
        return n_substeps
    if isinstance(n_substeps, bool) or int(n_substeps) != n_substeps or n_substeps < 1:
        raise ConfigError(f"n_substeps: must be an integer >= 1, got {n_substeps!r}")
    return int(n_substeps)


def _torques(
    u: Sequence[float], tau_ext: Sequence[float] | None, u_max: np.ndarray, u_min: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """``u`` clipped to [u_min, u_max] (``u_min`` default ``-u_max``) and ``tau_ext``, both checked."""
    ua = np.asarray(u, dtype=float)
    if ua.shape != u_max.shape or not all_finite(ua):
        raise ConfigError(f"u: must be {len(u_max)} finite torques [N m], got {tuple(np.ravel(u))!r}")
    ua = np.minimum(np.maximum(ua, -u_max if u_min is None else u_min), u_max)
    if tau_ext is None:
        return ua, None
    ea = np.asarray(tau_ext, dtype=float)
    if ea.shape != u_max.shape or not all_finite(ea):
        raise ConfigError(f"tau_ext: must be {len(u_max)} finite torques [N m], got {tuple(np.ravel(tau_ext))!r}")
    return ua, ea


_BAD_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADCTRL")
_LAST_WARNING: list[str] = []


def _on_mujoco_warning(message: str) -> None:
    """MuJoCo's warning hook: keep the text (the plant turns it into a PlantError); no MUJOCO_LOG.TXT."""
    _LAST_WARNING[:] = [str(message).strip()]


def _install_warning_handler() -> None:
    """Route MuJoCo's warnings to this module instead of stderr and MUJOCO_LOG.TXT in the working folder."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_on_mujoco_warning)


def _span(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice when it holds consecutive addresses (a view instead of a gather), else itself."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class MujocoPlant:
    """An arm simulated by MuJoCo, driven by one torque motor per joint, joints and motors reached by name.

    Parameters
    ----------
    model : a compiled MjModel whose actuators ``actuator_names`` are torque motors.
    joint_names : the actuated joints, in the order of q (n,).
    actuator_names : the motor of each joint, same order (n,).
    u_max : torque limits [N m] (n,): the plant clips to them, as ctrllimited actuators do.
    Tp : MuJoCo timestep [s] (overrides the model's).
    params : for the EDDM arm, its lumped parameters (payload included), for reports.

    Attributes ``model`` and ``data`` are the MuJoCo objects (for viewers and tests). A MuJoCo
    warning of a numerical blow-up (bad qacc, qpos or qvel, after which MuJoCo resets the state)
    raises :class:`PlantError` instead of going on from the reset state.

    A model of one kinematic tree (every arm here) is simulated without MuJoCo's constraint-island
    discovery (``mjDSBL_ISLAND``): all its constraints then lie in one island spanning every
    degree of freedom, so discovery only adds work (about a tenth of a step for the EDDM) and
    the solve is the same, bit for bit (tests/test_plants.py checks the trajectories).

    MuJoCo's profiler clock (``mjcb_time``, process-wide) is set to one that reads 0, unless
    something else set it first (:func:`quiet_profiler`): its clock reads cost about 30 % of a
    step of the EDDM and change nothing in the state. ``MjData.timer`` then counts stages but
    no durations.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        joint_names: Sequence[str],
        actuator_names: Sequence[str],
        u_max: Sequence[float],
        Tp: float = TP_DEFAULT,
        params: LumpedParams | None = None,
    ) -> None:
        self.dt = _check_tp(Tp)
        _install_warning_handler()
        quiet_profiler()
        self.model = model
        self.model.opt.timestep = self.dt
        if model.ntree == 1:
            self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
        self.data = mujoco.MjData(self.model)
        self.params = params
        self.n = len(joint_names)
        if len(actuator_names) != self.n:
            raise ConfigError(f"actuators: need one motor per joint ({self.n}), got {len(actuator_names)}")
        self.u_max = np.asarray(u_max, dtype=float)
        self._u_min = -self.u_max
        m = self.model
        try:
            joints = [m.joint(name) for name in joint_names]
            self._motors = np.array([m.actuator(name).id for name in actuator_names], dtype=int)
        except KeyError as exc:
            raise ConfigError(f"robot: the MJCF has no joint or actuator named {exc}") from None
        self.joint_names = tuple(joint_names)
        self._qadr = np.array([int(j.qposadr[0]) for j in joints], dtype=int)
        self._vadr = np.array([int(j.dofadr[0]) for j in joints], dtype=int)
        # the same addresses as slices where consecutive (the usual case): views, no gathers
        self._q, self._v, self._ctrl = _span(self._qadr), _span(self._vadr), _span(self._motors)
        self._warn_ids = [int(getattr(mujoco.mjtWarning, w)) for w in _BAD_WARNINGS]
        self._warn_counts = self.data.warning.number
        """A live view of MuJoCo's warning counters (read after each step without copying them)."""
        lo, hi = min(self._warn_ids), max(self._warn_ids) + 1
        self._bad_counts = self._warn_counts[lo:hi] if hi - lo == len(self._warn_ids) else self._warn_counts
        """The counters of the blow-up warnings (a contiguous view when they are, as in MuJoCo 3-4)."""
        self._ext_set = False
        """Whether qfrc_applied holds a nonzero external torque (else it is zero since the reset)."""
        self._t0 = 0.0
        self._k = 0
        self.reset(np.zeros(self.n), np.zeros(self.n))

    @classmethod
    def eddm(
        cls, params: LumpedParams = NOMINAL, payload: tuple[float, float] | None = None, Tp: float = TP_DEFAULT
    ) -> MujocoPlant:
        """The EDDM arm (``models/eddm.xml`` compiled for ``params`` and an optional payload on link 2)."""
        model = build_model(params, payload)
        truth = params if payload is None else with_payload(params, *payload)
        return cls(model, ("shoulder", "elbow"), ("shoulder_motor", "elbow_motor"), params.u_max, Tp, truth)

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (n,), velocities ``qd`` [rad/s] (n,) and time ``t`` [s]."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = np.asarray(q, dtype=float)
        d.qvel[self._vadr] = np.asarray(qd, dtype=float)
        d.time = float(t)
        self._t0 = float(t)
        self._k = 0
        self._ext_set = False  # mj_resetData zeroed qfrc_applied
        mujoco.mj_forward(m, d)

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` MuJoCo steps (one ``mj_step`` call) with torque ``u`` [N m] (n,)."""
        n = _check_n(n_substeps)
        ua, ea = _torques(u, tau_ext, self.u_max, self._u_min)
        d = self.data
        d.ctrl[self._ctrl] = ua
        if ea is not None:
            d.qfrc_applied[self._v] = ea
            self._ext_set = True
        elif self._ext_set:
            d.qfrc_applied[self._v] = 0.0
            self._ext_set = False
        mujoco.mj_step(self.model, d, nstep=n)
        self._k += n
        if any(self._bad_counts.tolist()):
            counts = self._warn_counts
            for i, w in enumerate(self._warn_ids):
                if counts[w]:
                    name = _BAD_WARNINGS[i]
                    text = f" ({_LAST_WARNING[0]})" if _LAST_WARNING else ""
                    raise PlantError(
                        f"MuJoCo reported {name}{text} at t = {self.time:.4f} s and reset the simulation "
                        "(a numerical blow-up: torques or disturbances far too large for this model)"
                    )

    @property
    def state(self) -> np.ndarray:
        """``[q; qd]`` ([rad], [rad/s]), (2n,)."""
        d = self.data
        return np.array(d.qpos[self._q].tolist() + d.qvel[self._v].tolist())

    @property
    def time(self) -> float:
        """Simulated time [s] (``t0 + k Tp``, free of accumulated rounding)."""
        return self._t0 + self._k * self.dt


def quiet_profiler() -> bool:
    """Give MuJoCo a profiler clock that reads 0 (:func:`models.fast.null_clock`), once per process.

    Left alone when another ``mjcb_time`` is installed (a user's profiling) or without numba.
    Returns whether the null clock is in place.
    """
    from models.fast import null_clock

    clock = null_clock()
    if clock is None:
        return False
    current = mujoco.get_mjcb_time()
    if current is None:
        mujoco.set_mjcb_time(clock)
        return True
    return current is clock


class EulerPlant:
    """The paper's plant: explicit Euler of (1)-(3) at ``Tp`` with full friction (35), for any RobotModel.

    Friction is viscous plus Coulomb with each joint's asymmetry (``fc_pos`` for qd > 0, ``fc_neg``
    for qd < 0) and ``sgn(0) = 0`` (:func:`models.robot.coulomb`).

    Parameters
    ----------
    robot : the plant's true model (its :meth:`~models.robot.RobotModel.simulate_euler`).
    Tp : integration step [s].
    """

    def __init__(self, robot: RobotModel, Tp: float = TP_DEFAULT) -> None:
        self.dt = _check_tp(Tp)
        self.robot = robot
        self.params = getattr(robot, "params", None)
        self.n = robot.n
        self.u_max = np.asarray(robot.u_max, dtype=float)
        self._x: tuple[float, ...] = (0.0,) * (2 * self.n)
        self._t0 = 0.0
        self._k = 0

    @classmethod
    def eddm(
        cls, params: LumpedParams = NOMINAL, payload: tuple[float, float] | None = None, Tp: float = TP_DEFAULT
    ) -> EulerPlant:
        """The EDDM arm with the lumped ``params`` (and a point-mass payload on link 2, by the lumped formulas)."""
        from models.eddm.analytic import EddmAnalytic

        truth = params if payload is None else with_payload(params, *payload)
        plant = cls(EddmAnalytic(truth), Tp)
        plant.u_max = np.asarray(params.u_max, dtype=float)
        return plant

    def reset(self, q: Sequence[float], qd: Sequence[float], t: float = 0.0) -> None:
        """Set joint angles ``q`` [rad] (n,), velocities ``qd`` [rad/s] (n,) and time ``t`` [s]."""
        self._x = tuple(float(a) for a in q) + tuple(float(a) for a in qd)
        self._t0 = float(t)
        self._k = 0

    def step(self, u: Sequence[float], n_substeps: int, tau_ext: Sequence[float] | None = None) -> None:
        """Advance ``n_substeps`` Euler steps of (3) at ``Tp`` with torque ``u`` [N m] (n,) held."""
        n = _check_n(n_substeps)
        ua, ea = _torques(u, tau_ext, self.u_max)
        total = ua if ea is None else ua + ea
        self._x = self.robot.simulate_euler(self._x, total.tolist(), n, self.dt)
        self._k += n

    @property
    def state(self) -> np.ndarray:
        """``[q; qd]`` ([rad], [rad/s]), (2n,)."""
        return np.array(self._x)

    @property
    def time(self) -> float:
        """Simulated time [s] (``t0 + k Tp``)."""
        return self._t0 + self._k * self.dt


PLANTS = ("mujoco", "euler")
"""Plant kinds by name."""


def make_plant(
    kind: str,
    params: LumpedParams = NOMINAL,
    payload: tuple[float, float] | None = None,
    Tp: float = TP_DEFAULT,
) -> MujocoPlant | EulerPlant:
    """The EDDM arm as a plant by name: ``"mujoco"`` (:class:`MujocoPlant`) or ``"euler"`` (:class:`EulerPlant`).

    Other arms' plants come from :func:`models.robots.load_robot` (``Robot.make_plant``).
    """
    if kind == "mujoco":
        return MujocoPlant.eddm(params, payload=payload, Tp=Tp)
    if kind == "euler":
        return EulerPlant.eddm(params, payload=payload, Tp=Tp)
    raise ConfigError(f"plant: unknown kind {kind!r}; valid: {', '.join(PLANTS)}")
