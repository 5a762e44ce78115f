"""Perturbed plants: an arm's true model differing from the nominal one, built through MjSpec.

Two builders, one per kind of arm, used by the robustness studies (:mod:`bench.study`); the
controllers keep the nominal model, only the plant changes.

- :func:`eddm_plant`: the EDDM arm for any lumped set ``p1..p5`` and friction. A scaled set is
  often not realisable with the mapping's fixed link masses (e.g. ``l1 = g p3 / p5`` grows so
  that ``m2 l1^2 > p1``), so :func:`realise` picks link masses that realise it exactly; this is
  always possible when ``M(q)`` is positive definite (see :func:`realise`).
- :func:`arm_plant`: an MJCF arm with every moving body's mass, centre of mass and inertia
  scaled, the joints' viscous and Coulomb friction scaled or raised, and a point-mass payload.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from models.eddm import mjcf
from models.eddm.params import GRAVITY, LumpedParams, with_payload
from models.errors import ConfigError

__all__ = ["ArmPerturbation", "arm_plant", "eddm_plant", "moving_bodies", "realise"]

_MASS_MARGIN = 0.5
"""With free masses, link 1's inertia I1 is set to this fraction of what remains available."""


def realise(params: LumpedParams) -> mjcf.PhysicalParams:
    """Physical links that reproduce ``params.p1..p5`` exactly, with link masses chosen as needed.

    The mapping's default masses (m1 = 23.9 kg, m2 = 3.88 kg) are kept when they realise the set.
    Otherwise ``m2`` is taken in its feasible interval ``(p5^2 / (g^2 p2), (p1 - p2) / l1^2)``
    (I2 > 0 and, for m1 large enough, I1 > 0; the interval is not empty exactly when
    ``p2 (p1 - p2) > p3^2``, i.e. when M(q) is positive definite for every q2), at its
    geometric mean, and ``m1`` large enough for I1 to be ``_MASS_MARGIN`` of what remains.
    """
    try:
        return mjcf.physical_from_lumped(params)
    except ConfigError:
        pass
    g = GRAVITY
    l1 = g * params.p3 / params.p5
    lo = params.p5**2 / (g * g * params.p2)
    hi = (params.p1 - params.p2) / (l1 * l1)
    if not lo < hi:
        raise ConfigError(
            f"model: the lumped set p1..p5 = {params.p1:g}, {params.p2:g}, {params.p3:g}, {params.p4:g}, "
            f"{params.p5:g} is not realisable by two links (M(q) is not positive definite)"
        )
    m2 = math.sqrt(lo * hi)
    if mjcf.M2_DEFAULT > lo and mjcf.M2_DEFAULT < hi:
        m2 = mjcf.M2_DEFAULT
    room = params.p1 - params.p2 - m2 * l1 * l1  # > 0: what I1 + m1 lc1^2 may take
    moment = params.p4 / g - m2 * l1  # m1 lc1
    m1 = max(mjcf.M1_DEFAULT, moment * moment / ((1.0 - _MASS_MARGIN) * room))
    return mjcf.physical_from_lumped(params, m1=m1, m2=m2)


def eddm_plant(kind: str, params: LumpedParams, payload: tuple[float, float] | None = None, Tp: float = 1e-4):  # noqa: ANN201 - a models.plants.Plant
    """The EDDM plant with the lumped set and friction ``params`` and an optional payload on link 2.

    Parameters
    ----------
    kind : 'mujoco' (``models/eddm.xml`` edited through MjSpec, links from :func:`realise`) or
        'euler' (the paper's explicit Euler scheme).
    params : the plant's true lumped parameters, friction and torque limits.
    payload : ``(mass [kg], distance from joint 2 along link 2 [m])`` or None.
    Tp : plant substep [s].
    """
    from models.plants import EulerPlant, MujocoPlant

    if kind == "euler":
        return EulerPlant.eddm(params, payload=payload, Tp=Tp)
    if kind != "mujoco":
        raise ConfigError(f"plant: unknown kind {kind!r}; valid: mujoco, euler")
    phys = realise(params)
    spec = mjcf._load_spec(None)
    spec.modelname = f"eddm-{params.name}"
    link1, link2 = spec.body("link1"), spec.body("link2")
    mjcf._set_inertial(link1, phys.m1, phys.lc1, phys.I1)
    mjcf._set_inertial(link2, phys.m2, phys.lc2, phys.I2)
    link2.pos = [0.0, 0.0, -phys.l1]
    spec.geom("link1").fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -phys.l1]
    shoulder, elbow = spec.joint("shoulder"), spec.joint("elbow")
    shoulder.damping = [params.fv1, 0.0, 0.0]
    elbow.damping = [params.fv2, 0.0, 0.0]
    # as models.eddm.mjcf.build_model: symmetric frictionloss plus a constant torque on joint 1
    shoulder.frictionloss = 0.5 * (params.fc1_pos + params.fc1_neg)
    spec.actuator(mjcf._COULOMB_OFFSET).biasprm = [0.5 * (params.fc1_neg - params.fc1_pos)] + [0.0] * 9
    elbow.frictionloss = params.fc2
    for name, limit in zip(mjcf._MOTORS, params.u_max, strict=True):
        spec.actuator(name).ctrlrange = [-limit, limit]
    truth = params
    if payload is not None and payload[0] > 0.0:
        mass, distance = float(payload[0]), float(payload[1])
        truth = with_payload(params, mass, distance)  # validates both numbers
        body = link2.add_body(name="payload", pos=[0.0, 0.0, -distance])
        body.explicitinertial = True
        body.mass = mass
        body.ipos = [0.0, 0.0, 0.0]
        body.inertia = [0.0, 0.0, 0.0]
    model = spec.compile()
    return MujocoPlant(model, ("shoulder", "elbow"), mjcf._MOTORS, params.u_max, Tp, truth)


@dataclass(frozen=True)
class ArmPerturbation:
    """How an MJCF arm's plant differs from its nominal model; every field None means unchanged."""

    mass: Sequence[float] | None = None
    """Factor on each moving body's mass, (n_bodies,) in :func:`moving_bodies` order."""
    com: Sequence[float] | None = None
    """Factor on each moving body's centre-of-mass position in its own frame, (n_bodies,)."""
    inertia: Sequence[float] | None = None
    """Factor on each moving body's principal inertias, (n_bodies,)."""
    viscous: Sequence[float] | None = None
    """Factor on each joint's damping (viscous friction), (n,)."""
    coulomb: Sequence[float] | None = None
    """Factor on each joint's frictionloss (Coulomb friction), (n,)."""
    coulomb_add: Sequence[float] | None = None
    """Coulomb friction added to each joint [N m], (n,), after the factor."""
    payload: tuple[float, Sequence[float]] | None = None
    """``(mass [kg], position (3,) [m])`` of a point mass on the arm's payload body."""


def moving_bodies(model: mujoco.MjModel) -> tuple[str, ...]:
    """Names of the bodies that move with some joint and carry mass, in MuJoCo's tree order."""
    names = []
    for b in range(1, model.nbody):
        if model.body_weldid[b] != 0 and model.body_mass[b] > 0.0:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
            if not name:
                raise ConfigError(f"model: moving body #{b} has no name; name it to perturb its inertia")
            names.append(name)
    return tuple(names)


def _factors(values: Sequence[float] | None, n: int, field: str, low: float = 0.0) -> np.ndarray | None:
    if values is None:
        return None
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < low):
        raise ConfigError(f"{field}: must be {n} finite numbers >= {low:g}, got {tuple(np.ravel(values))!r}")
    return arr


def arm_plant(arm, change: ArmPerturbation, extra_coulomb: Sequence[float] | None = None, Tp: float = 1e-4):  # noqa: ANN001, ANN201
    """The MuJoCo plant of an MJCF arm (a :class:`models.arms.MjcfArm`) with ``change`` applied by MjSpec.

    The nominal inertials are read from the compiled converted arm (they may come from the
    geoms), then every moving body gets an explicit inertial: ``mass * f_m``, centre of mass
    ``ipos * f_c`` and principal inertias ``inertia * f_i`` (the principal axes are kept, so the
    inertia stays physical for any f_i > 0). ``extra_coulomb`` [N m] (n,) is the scenario's own
    added friction (``Cf``), applied before ``change.coulomb_add``.
    """
    from models.arms import PAYLOAD_BODY, PAYLOAD_INERTIA
    from models.plants import MujocoPlant

    spec = arm.spec()
    nominal = spec.compile()
    bodies = moving_bodies(nominal)
    nb, n = len(bodies), arm.n
    mass = _factors(change.mass, nb, "model.mass", 1e-9)
    com = _factors(change.com, nb, "model.com", -np.inf)
    inertia = _factors(change.inertia, nb, "model.inertia", 1e-9)
    if mass is not None or com is not None or inertia is not None:
        if spec.compiler.inertiafromgeom == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE:
            spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
        for k, name in enumerate(bodies):
            b = nominal.body(name)
            body = spec.body(name)
            body.explicitinertial = True
            body.mass = float(b.mass[0]) * (1.0 if mass is None else float(mass[k]))
            body.ipos = np.asarray(b.ipos, dtype=float) * (1.0 if com is None else float(com[k]))
            body.iquat = np.asarray(b.iquat, dtype=float)
            body.inertia = np.asarray(b.inertia, dtype=float) * (
                1.0 if inertia is None else float(inertia[k])
            )
            body.fullinertia = [math.nan] * 6
    viscous = _factors(change.viscous, n, "friction.viscous")
    coulomb = _factors(change.coulomb, n, "friction.coulomb")
    added = np.zeros(n)
    if extra_coulomb is not None:
        added += _factors(extra_coulomb, n, "extra_coulomb")
    if change.coulomb_add is not None:
        added += _factors(change.coulomb_add, n, "friction.coulomb_add")
    for j, joint in enumerate(arm.joint_names):
        sj = spec.joint(joint)
        if viscous is not None:
            sj.damping = np.asarray(sj.damping, dtype=float) * viscous[j]
        floss = float(sj.frictionloss) * (1.0 if coulomb is None else float(coulomb[j]))
        sj.frictionloss = floss + float(added[j])
    if change.payload is not None and float(change.payload[0]) > 0.0:
        pmass, pos = arm._check_payload(change.payload)
        child = spec.body(arm.payload_body).add_body()
        child.name = PAYLOAD_BODY
        child.pos = pos
        child.mass = pmass
        child.ipos = [0.0, 0.0, 0.0]
        child.inertia = [PAYLOAD_INERTIA] * 3
        child.explicitinertial = True
    try:
        model = spec.compile()
    except Exception as exc:  # noqa: BLE001 - MuJoCo's compiler errors become one line
        raise ConfigError(
            f"model: the perturbed {arm.key} does not compile: {' '.join(str(exc).split())}"
        ) from None
    return MujocoPlant(model, arm.joint_names, arm.actuator_names, arm.u_max, Tp=Tp)
