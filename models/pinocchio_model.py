"""Any rigid arm given as MJCF as the controllers' model (1): M, C qd + g, F and derivatives, by Pinocchio.

:class:`PinocchioModel` implements :class:`models.robot.RobotModel` for an n-joint arm read by
``pinocchio.buildModelFromMJCF`` from the same MJCF file that the MuJoCo plant compiles, so that
the nominal controller model and the plant share one description of the arm. This is the only
module that imports Pinocchio (an optional dependency: ``pip install -e ".[arms]"``).

What is read from the MJCF, and how:

- **Joints.** Every joint of the file must be one-dof (hinge or slide); ``joint_names`` gives the
  order of q (normally MuJoCo's qpos order of the actuated joints) and is mapped to Pinocchio's
  joints by name, never by position. When the two orders agree (they do for every Menagerie
  arm) no permutation is applied on the hot path.
- **Inertia.** Link inertials as MuJoCo compiles them; the joints' ``armature`` is added to the
  diagonal of M by Pinocchio's ``crba`` and ``aba`` (Pinocchio >= 3). The constructor checks
  both once and refuses a Pinocchio that ignores it.
- **Friction (35).** Viscous ``fv`` = the joints' ``damping`` [N m s]; Coulomb ``fc_pos = fc_neg``
  = the joints' ``frictionloss`` [N m]. Pinocchio reads both into ``model.damping`` and
  ``model.friction`` but its ``rnea``/``aba`` ignore them: the viscous term is added here
  (``tau = u - fv qd`` before ``aba``), the Coulomb term only where
  :meth:`models.robot.RobotModel.friction` asks for it. Anything else MuJoCo adds to the joint
  torques (constant bias actuators, springs, gravity compensation, fluid forces) is not read:
  :mod:`models.arms` refuses arms that have them.
- **Gravity.** Pinocchio's MJCF parser does not read ``<option gravity>``; the ``gravity``
  argument sets it (MuJoCo's default, (0, 0, -9.81) m/s^2, when omitted).
- **Joint ranges.** ``q_min``/``q_max`` default to the file's joint ranges (+-inf when
  unlimited).

The hot paths are one Pinocchio call each on preallocated ``Data`` (Pinocchio's split of the
constant ``Model`` from per-call buffers): :meth:`PinocchioModel.mass_matrix` is ``crba``,
:meth:`~PinocchioModel.bias` is ``nonLinearEffects`` (``rnea`` at zero acceleration),
:meth:`~PinocchioModel.accel_derivatives` is ``computeABADerivatives`` and
:meth:`~PinocchioModel.forward_dynamics` is ``aba``. Pinocchio returns M and M^-1 with only the
upper triangle guaranteed; the constructor checks once whether this build already fills the
lower triangle and symmetrises from the upper triangle only if it does not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from models.errors import ConfigError
from models.robot import RobotModel

__all__ = ["PinocchioModel", "import_pinocchio"]

INSTALL_HINT = 'install the optional arm dependencies: pip install -e ".[arms]" (Pinocchio is "pin" on PyPI)'
"""How to get Pinocchio, named in every ConfigError about it."""

MUJOCO_GRAVITY = (0.0, 0.0, -9.81)
"""MuJoCo's default gravity [m/s^2], used when no ``gravity`` is given."""

_PROBE_SEED = 20240601
"""Seed of the random state at which the constructor probes Pinocchio's conventions."""


def import_pinocchio() -> Any:
    """The ``pinocchio`` module, or a ConfigError with the install hint."""
    try:
        import pinocchio
    except ImportError as exc:
        raise ConfigError(f"robot: Pinocchio is not installed ({exc}); {INSTALL_HINT}") from None
    return pinocchio


def _vector(value: Any, n: int, field: str, unit: str, positive: bool = False) -> np.ndarray:
    """``value`` as a float array (n,) (a scalar is broadcast), or a ConfigError naming ``field``."""
    try:
        arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (n,)), dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{field}: must be {n} numbers {unit}, got {value!r}") from None
    if np.any(np.isnan(arr)) or (positive and not np.all(np.isfinite(arr) & (arr > 0.0))):
        what = "finite numbers > 0" if positive else "numbers"
        raise ConfigError(f"{field}: must be {n} {what} {unit}, got {value!r}")
    return arr


class PinocchioModel(RobotModel):
    """An n-joint arm read from an MJCF file by Pinocchio, as a :class:`models.robot.RobotModel`.

    Parameters
    ----------
    mjcf_path : the MJCF file (the one the plant compiles, or one with the same bodies, joints
        and inertials).
    joint_names : the joints in the order of q, (n,); every joint of the file, each once.
    u_max : torque limits |u_j| <= u_max_j [N m], (n,) or a scalar.
    name : label for reports (default: the file's stem).
    q_min, q_max : joint limits [rad] or [m], (n,); default the file's ranges (+-inf unlimited).
    gravity : gravity vector [m/s^2], (3,); default MuJoCo's (0, 0, -9.81). Pinocchio does not
        read ``<option gravity>``: pass the plant's ``opt.gravity``.
    payload : optional ``(body, mass [kg], position (3,) [m])``: a point mass rigidly attached to
        the named body at ``position`` in that body's frame, as :meth:`models.arms.MjcfArm.plant_model`
        adds it to the plant (for a controller that knows its payload).
    payload_inertia : rotational inertia of that point mass about its centre, each axis
        [kg m^2] (the plant's tiny regularising inertia).
    """

    def __init__(
        self,
        mjcf_path: str | Path,
        joint_names: Sequence[str],
        u_max: Sequence[float] | float,
        name: str | None = None,
        q_min: Sequence[float] | None = None,
        q_max: Sequence[float] | None = None,
        gravity: Sequence[float] | None = None,
        payload: tuple[str, float, Sequence[float]] | None = None,
        payload_inertia: float = 0.0,
    ) -> None:
        pin = import_pinocchio()
        path = Path(mjcf_path)
        if not path.is_file():
            raise ConfigError(f"robot: MJCF file {str(path)!r} does not exist")
        try:
            model = pin.buildModelFromMJCF(str(path))
        except Exception as exc:  # noqa: BLE001 - any parser failure becomes one line
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"robot: Pinocchio cannot read {str(path)!r}: {msg}") from None

        names = tuple(str(j) for j in joint_names)
        n = len(names)
        pin_names = [str(model.names[i]) for i in range(1, model.njoints)]
        if n == 0 or len(set(names)) != n or set(names) != set(pin_names):
            raise ConfigError(
                f"robot: joint_names must name every joint of {path.name} once, "
                f"valid: {pin_names}, got {list(names)}"
            )
        for jid in range(1, model.njoints):
            joint = model.joints[jid]
            if joint.nq != 1 or joint.nv != 1:
                raise ConfigError(
                    f"robot: joint {pin_names[jid - 1]!r} of {path.name} is a {joint.shortname()} with "
                    f"nq={joint.nq}, nv={joint.nv}; only one-dof (hinge or slide) joints are supported"
                )
        idx = np.array([model.joints[model.getJointId(j)].idx_v for j in names], dtype=np.intp)

        self.path = path
        self.name = name if name is not None else path.stem
        self.n = n
        self.joint_names = names
        self.u_max = _vector(u_max, n, "u_max", "[N m]", positive=True)
        self.fv = np.array(model.damping)[idx]
        self.fc_pos = np.array(model.friction)[idx]
        self.fc_neg = self.fc_pos.copy()
        self.armature = np.array(model.armature)[idx]
        """Rotor inertia added to M's diagonal [kg m^2], (n,) (the joints' ``armature``)."""

        def limits(value: Sequence[float] | None, pin_value: np.ndarray, field: str) -> np.ndarray:
            if value is None:
                return np.array(pin_value, dtype=float)[idx]
            return _vector(value, n, field, "[rad]")

        self.q_min = limits(q_min, model.lowerPositionLimit, "q_min")
        self.q_max = limits(q_max, model.upperPositionLimit, "q_max")
        self.q_min[self.q_min <= -1e300] = -math.inf
        self.q_max[self.q_max >= 1e300] = math.inf
        if np.any(self.q_min > self.q_max):
            raise ConfigError(f"q_min: must be <= q_max, got {self.q_min} and {self.q_max}")

        g = _vector(MUJOCO_GRAVITY if gravity is None else gravity, 3, "gravity", "[m/s^2]")
        if not np.all(np.isfinite(g)):
            raise ConfigError(f"gravity: must be 3 finite numbers [m/s^2], got {gravity!r}")
        model.gravity.linear = g
        self.gravity = g
        """Gravity vector [m/s^2], (3,)."""

        self.payload = None
        """``(body, mass [kg], position (3,) [m])`` of the modelled payload, or None."""
        if payload is not None:
            self._add_payload(pin, model, payload, payload_inertia)

        self._pin = pin
        self._model = model
        self._data = model.createData()
        self._idx = idx
        self._identity = bool(np.array_equal(idx, np.arange(n)))
        self._ix = np.ix_(idx, idx)
        self._lower = np.tril(np.ones((n, n), dtype=bool), -1)
        self._crba = pin.crba
        self._nle = pin.nonLinearEffects
        self._aba = pin.aba
        self._aba_derivatives = pin.computeABADerivatives
        self._probe()
        self._fast = self._identity and self._full_M and self._full_Minv
        """One call and one copy per output: no permutation, and Pinocchio fills both triangles."""

    # -- construction helpers ------------------------------------------------------------------
    def _add_payload(self, pin: Any, model: Any, payload: Any, payload_inertia: float) -> None:
        """Adds the point mass to the inertia of the joint that carries ``payload``'s body."""
        try:
            body, mass, pos = payload
        except (TypeError, ValueError):
            raise ConfigError(
                f"payload: must be (body, mass [kg], position (3,) [m]), got {payload!r}"
            ) from None
        body = str(body)
        if not model.existFrame(body) or model.frames[model.getFrameId(body)].type != pin.FrameType.BODY:
            bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
            raise ConfigError(f"payload: no body {body!r} in {self.path.name}, valid: {bodies}")
        mass = float(mass)
        if not (math.isfinite(mass) and mass > 0.0):
            raise ConfigError(f"payload: mass must be a finite number > 0 [kg], got {mass!r}")
        p = _vector(pos, 3, "payload", "position [m]")
        if not np.all(np.isfinite(p)):
            raise ConfigError(f"payload: position must be 3 finite numbers [m], got {pos!r}")
        if not (math.isfinite(payload_inertia) and payload_inertia >= 0.0):
            raise ConfigError(
                f"payload_inertia: must be a finite number >= 0 [kg m^2], got {payload_inertia!r}"
            )
        frame = model.frames[model.getFrameId(body)]
        inertia = pin.Inertia(mass, p, np.eye(3) * payload_inertia)
        model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + frame.placement.act(inertia)
        self.payload = (body, mass, p)

    def _probe(self) -> None:
        """Checks once that crba/aba include armature and whether M, M^-1 come back full."""
        rng = np.random.default_rng(_PROBE_SEED)
        q = rng.uniform(-1.0, 1.0, self.n)
        qd = rng.uniform(-1.0, 1.0, self.n)
        u = rng.uniform(-1.0, 1.0, self.n)
        qp, vp, up = self._to_pin(q), self._to_pin(qd), self._to_pin(u)
        M = np.array(self._crba(self._model, self._data, qp))
        self._full_M = bool(np.any(M[self._lower] != 0.0) and np.array_equal(M, M.T))
        self._aba_derivatives(self._model, self._data, qp, vp, up)
        Minv = np.array(self._data.Minv)
        self._full_Minv = bool(np.any(Minv[self._lower] != 0.0) and np.array_equal(Minv, Minv.T))
        M_sym = np.triu(M) + np.triu(M, 1).T
        if np.any(self._model.armature != 0.0):
            bare = self._pin.Model(self._model)
            bare.armature = np.zeros(self._model.nv)
            M_bare = np.array(self._crba(bare, bare.createData(), qp))
            if not np.allclose(np.diag(M) - np.diag(M_bare), self._model.armature, rtol=1e-12, atol=1e-14):
                raise ConfigError(
                    f"robot: this Pinocchio ({self._pin.__version__}) leaves armature out of crba; "
                    f"{INSTALL_HINT}"
                )
        a = np.array(self._aba(self._model, self._data, qp, vp, up))
        a_ref = np.linalg.solve(M_sym, up - np.array(self._nle(self._model, self._data, qp, vp)))
        if not np.allclose(a, a_ref, rtol=1e-9, atol=1e-9 * (1.0 + np.max(np.abs(a_ref)))):
            raise ConfigError(
                f"robot: this Pinocchio ({self._pin.__version__}) gives aba != crba^-1 (u - nle) "
                f"(armature left out of aba?); {INSTALL_HINT}"
            )

    def __repr__(self) -> str:
        return f"PinocchioModel({self.name!r}, n={self.n})"

    # -- order of q ------------------------------------------------------------------------------
    def _to_pin(self, x: Any) -> np.ndarray:
        """A per-joint vector in Pinocchio's order (contiguous float64)."""
        arr = np.asarray(x, dtype=float)
        if self._identity:
            return arr
        out = np.empty(self.n)
        out[self._idx] = arr
        return out

    def _symmetric(self, A: np.ndarray, full: bool) -> np.ndarray:
        """A fresh full symmetric copy of ``A`` (Pinocchio's order, upper triangle valid) in our order."""
        if not full:
            A = A.copy()
            np.copyto(A, A.T, where=self._lower)
            return A if self._identity else A[self._ix]
        return A.copy() if self._identity else A[self._ix]

    # -- continuous-time pieces ------------------------------------------------------------------
    def kernel_constants(self) -> np.ndarray | None:
        """The serial-chain constants of :func:`models.fast.chain.chain_constants` as the kernels take them
        (1, len), or None when the arm is not a chain of hinge joints (computed once)."""
        if not hasattr(self, "_kernel_constants"):
            from models.fast.chain import chain_constants

            K = chain_constants(self)
            self._kernel_constants = None if K is None else K.reshape(1, -1)
        return self._kernel_constants

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) [kg m^2] (armature included), (n, n), symmetric: Pinocchio's ``crba``."""
        if self._fast:
            return self._crba(self._model, self._data, np.asarray(q, dtype=float)).copy()
        return self._symmetric(self._crba(self._model, self._data, self._to_pin(q)), self._full_M)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` [N m], (n,): Pinocchio's ``nonLinearEffects`` (MuJoCo's ``qfrc_bias``)."""
        b = self._nle(self._model, self._data, self._to_pin(q), self._to_pin(qd))
        return b.copy() if self._identity else b[self._idx]

    def forward_dynamics(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray, coulomb: bool = False
    ) -> np.ndarray:
        """``qdd = M^-1 (u - C qd - F(qd) - g)`` [rad/s^2], (n,): Pinocchio's ``aba``."""
        qd = np.asarray(qd, dtype=float)
        tau = np.asarray(u, dtype=float) - (self.friction(qd, coulomb) if coulomb else self.fv * qd)
        a = self._aba(self._model, self._data, self._to_pin(q), self._to_pin(qd), self._to_pin(tau))
        return a.copy() if self._identity else a[self._idx]

    def accel_derivatives(
        self, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(a, da/dq, da/dqd, M^-1)`` of ``a = M^-1 (u - C qd - Fv qd - g)``: ``computeABADerivatives``.

        Pinocchio differentiates ``aba(q, qd, tau)`` at ``tau = u - fv qd``; the viscous term adds
        ``-M^-1 diag(fv)`` to ``da/dqd``. Shapes (n,), (n, n), (n, n), (n, n).
        """
        qd = np.asarray(qd, dtype=float)
        tau = np.asarray(u, dtype=float) - self.fv * qd
        if self._fast:
            ddq_dq, ddq_dv, Minv = self._aba_derivatives(
                self._model, self._data, np.asarray(q, dtype=float), qd, tau
            )
            Minv = Minv.copy()
            return self._data.ddq.copy(), ddq_dq.copy(), ddq_dv - Minv * self.fv, Minv
        ddq_dq, ddq_dv, Minv = self._aba_derivatives(
            self._model, self._data, self._to_pin(q), self._to_pin(qd), self._to_pin(tau)
        )
        Minv = self._symmetric(Minv, self._full_Minv)
        if self._identity:
            return self._data.ddq.copy(), ddq_dq.copy(), ddq_dv - Minv * self.fv, Minv
        return self._data.ddq[self._idx], ddq_dq[self._ix], ddq_dv[self._ix] - Minv * self.fv, Minv
