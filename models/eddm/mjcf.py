"""The MuJoCo model of the EDDM arm: the lumped <-> physical parameter mapping and MjSpec editing.

``models/eddm.xml`` is the nominal arm. :func:`build_model` compiles it for any lumped set
(and optionally a point-mass payload on link 2) by editing it through ``MjSpec``;
:func:`lumped_from_model` reads the lumped parameters back from a compiled model.

The mapping (link i: mass ``mi``, centre of mass at ``lci`` from its joint, inertia ``Ii`` about
its centre of mass around the hinge axis; joint 2 at ``l1`` from joint 1) is

.. math::
    p_1 = m_1 l_{c1}^2 + I_1 + m_2 (l_1^2 + l_{c2}^2) + I_2, \\quad
    p_2 = m_2 l_{c2}^2 + I_2, \\quad p_3 = m_2 l_1 l_{c2}, \\quad
    p_4 = g (m_1 l_{c1} + m_2 l_1), \\quad p_5 = g m_2 l_{c2}.

Five equations and seven unknowns: the masses are the free choice, ``m1 = 23.9 kg`` and
``m2 = 3.88 kg`` (the arm's published masses), and ``m2 = 4.88 kg`` for the paper's P1 set
(the same arm carrying 1 kg on link 2). Then ``l1 = g p3 / p5``, ``lc2 = p5 / (g m2)``,
``I2 = p2 - m2 lc2^2``, ``lc1 = (p4 / g - m2 l1) / m1``, ``I1 = p1 - p2 - m2 l1^2 - m1 lc1^2``.

Nominal: l1 = 0.45153 m, lc1 = 0.090760 m, lc2 = 0.047947 m, I1 = 1.26208 kg m^2,
I2 = 0.093080 kg m^2. P1 (m2 = 4.88 kg): l1 = 0.45083 m, lc1 = 0.090836 m, lc2 = 0.069998 m,
I1 = 1.26294 kg m^2, I2 = 0.12009 kg m^2.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from models.eddm.params import GRAVITY, NOMINAL, P1, LumpedParams, with_payload
from models.errors import ConfigError, EddmError

MODEL_PATH = Path(__file__).resolve().parents[1] / "eddm.xml"
"""The nominal MJCF file, shipped beside this module."""

M1_DEFAULT = 23.9  # [kg]
"""Mass of link 1 used by the mapping [kg]."""
M2_DEFAULT = 3.88  # [kg]
"""Mass of link 2 used by the mapping for every set except P1 [kg]."""
P1_EXTRA_MASS = 1.0  # [kg]
"""The paper's P1 set is the arm with 1 kg added on link 2, so its link-2 mass is 4.88 kg."""

_LUMPED = ("p1", "p2", "p3", "p4", "p5")
_THIN_LINK_RATIO = 0.1  # Izz / Iyy of a link (out-of-plane axes do not affect the planar dynamics)
_COULOMB_OFFSET = "shoulder_coulomb_offset"
_MOTORS = ("shoulder_motor", "elbow_motor")


@dataclass(frozen=True)
class PhysicalParams:
    """Physical parameters of the two links that realise a lumped set exactly."""

    m1: float
    """Mass of link 1 [kg]."""
    m2: float
    """Mass of link 2 [kg]."""
    l1: float
    """Distance from joint 1 to joint 2 [m]."""
    lc1: float
    """Distance from joint 1 to the centre of mass of link 1, along the link [m]."""
    lc2: float
    """Distance from joint 2 to the centre of mass of link 2, along the link [m]."""
    I1: float
    """Inertia of link 1 about its centre of mass, around the hinge axis [kg m^2]."""
    I2: float
    """Inertia of link 2 about its centre of mass, around the hinge axis [kg m^2]."""

    def __post_init__(self) -> None:
        for field in ("m1", "m2", "l1", "I1", "I2"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{field}: must be a finite number > 0, got {value!r}")
        for field in ("lc1", "lc2"):
            value = getattr(self, field)
            if not math.isfinite(value):
                raise ConfigError(f"{field}: must be a finite number [m], got {value!r}")

    def lumped(self, base: LumpedParams = NOMINAL, gravity: float = GRAVITY) -> LumpedParams:
        """The lumped set p1..p5 of these links; friction, limits and name are taken from ``base``."""
        m1, m2, l1, lc1, lc2 = self.m1, self.m2, self.l1, self.lc1, self.lc2
        return base.replace(
            p1=m1 * lc1 * lc1 + self.I1 + m2 * (l1 * l1 + lc2 * lc2) + self.I2,
            p2=m2 * lc2 * lc2 + self.I2,
            p3=m2 * l1 * lc2,
            p4=gravity * (m1 * lc1 + m2 * l1),
            p5=gravity * m2 * lc2,
        )


def _same_inertial_set(a: LumpedParams, b: LumpedParams) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in _LUMPED)


def physical_from_lumped(
    params: LumpedParams, m1: float = M1_DEFAULT, m2: float | None = None
) -> PhysicalParams:
    """Physical link parameters that reproduce ``params.p1..p5`` exactly.

    Parameters
    ----------
    params : lumped parameters (only p1..p5 are used).
    m1 : mass of link 1 [kg].
    m2 : mass of link 2 [kg]; ``None`` means 3.88 kg, or 4.88 kg when p1..p5 are the paper's P1.

    Raises
    ------
    ConfigError
        When the set is not realisable with these masses (a negative inertia).
    """
    if not (math.isfinite(m1) and m1 > 0.0):
        raise ConfigError(f"m1: must be a finite number > 0 [kg], got {m1!r}")
    if m2 is None:
        m2 = M2_DEFAULT + (P1_EXTRA_MASS if _same_inertial_set(params, P1) else 0.0)
    if not (math.isfinite(m2) and m2 > 0.0):
        raise ConfigError(f"m2: must be a finite number > 0 [kg], got {m2!r}")
    g = GRAVITY
    l1 = g * params.p3 / params.p5
    lc2 = params.p5 / (g * m2)
    I2 = params.p2 - m2 * lc2 * lc2
    if not I2 > 0.0:
        raise ConfigError(
            f"p2: not realisable with m2 = {m2:g} kg: needs p2 > p5^2 / (g^2 m2) = {m2 * lc2 * lc2:.6g} "
            f"N m s^2 (inertia I2 = {I2:.3g} kg m^2 must be > 0), got p2 = {params.p2!r}"
        )
    lc1 = (params.p4 / g - m2 * l1) / m1
    I1 = params.p1 - params.p2 - m2 * l1 * l1 - m1 * lc1 * lc1
    if not I1 > 0.0:
        raise ConfigError(
            f"p1: not realisable with m1 = {m1:g} kg, m2 = {m2:g} kg: needs p1 > "
            f"{params.p1 - I1:.6g} N m s^2 (inertia I1 = {I1:.3g} kg m^2 must be > 0), "
            f"got p1 = {params.p1!r}"
        )
    return PhysicalParams(m1=m1, m2=m2, l1=l1, lc1=lc1, lc2=lc2, I1=I1, I2=I2)


def fit_payload_distance(
    target: LumpedParams = P1, mass: float = 1.0, params: LumpedParams = NOMINAL
) -> tuple[float, float]:
    """Payload distance r [m] whose ``with_payload(params, mass, r)`` best matches ``target``.

    Least squares on the relative differences of p1..p5. Each difference is a polynomial of
    degree <= 2 in r, so the cost is a quartic whose stationary points are the roots of a cubic.

    Returns
    -------
    (r, rms) : the distance [m] and the RMS relative difference of p1..p5 at that distance.
    """
    l1 = params.l1
    # with_payload adds: p1: m (l1^2 + r^2), p2: m r^2, p3: m l1 r, p4: g m l1, p5: g m r.
    coeffs = {  # increasing powers of r
        "p1": (params.p1 + mass * l1 * l1, 0.0, mass),
        "p2": (params.p2, 0.0, mass),
        "p3": (params.p3, mass * l1, 0.0),
        "p4": (params.p4 + GRAVITY * mass * l1, 0.0, 0.0),
        "p5": (params.p5, GRAVITY * mass, 0.0),
    }
    cost = np.polynomial.Polynomial([0.0])
    for k, c in coeffs.items():
        t = getattr(target, k)
        residual = np.polynomial.Polynomial([(c[0] - t) / t, c[1] / t, c[2] / t])
        cost = cost + residual * residual
    candidates = [z.real for z in cost.deriv().roots() if abs(z.imag) < 1e-12 and z.real > 0.0]
    r = min(candidates, key=cost)
    return float(r), float(math.sqrt(cost(r) / len(coeffs)))


DEFAULT_PAYLOAD_DISTANCE = 0.16826544407033917  # [m]
"""Payload distance from joint 2 [m] for a 1 kg payload that best fits the paper's P1 set.

Equals ``fit_payload_distance()[0]``. At this distance ``with_payload(NOMINAL, 1.0, r)`` differs
from P1 by -0.45% (p1), -9.5% (p2), +3.9% (p3), +0.036% (p4), +3.7% (p5): P1 is not exactly a point
mass on the nominal arm (its own l1 = g p3 / p5 = 0.45083 m, not 0.45153 m).
"""


def _load_spec(model_path: str | os.PathLike[str] | None) -> mujoco.MjSpec:
    path = MODEL_PATH if model_path is None else Path(model_path)
    if not path.is_file():
        raise EddmError(
            f"model_path: MJCF file not found: {path} (the nominal model ships as models/eddm.xml)"
        )
    return mujoco.MjSpec.from_file(str(path))


def _set_inertial(body: mujoco.MjsBody, mass: float, lc: float, inertia: float) -> None:
    body.explicitinertial = True
    body.mass = mass
    body.ipos = [0.0, 0.0, -lc]
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = [inertia, inertia, _THIN_LINK_RATIO * inertia]


def build_model(
    params: LumpedParams = NOMINAL,
    payload: tuple[float, float] | None = None,
    model_path: str | os.PathLike[str] | None = None,
) -> mujoco.MjModel:
    """Compile the MuJoCo arm for a lumped set, optionally carrying a point mass on link 2.

    Parameters
    ----------
    params : lumped parameters of the unloaded arm: inertials (via :func:`physical_from_lumped`),
        friction (damping fv, frictionloss and joint 1's Coulomb offset) and torque limits u_max.
    payload : ``(mass [kg], distance from joint 2 along link 2 [m])``; the compiled arm's lumped
        parameters are then ``with_payload(params, mass, distance)``.
    model_path : MJCF file to edit; defaults to :data:`MODEL_PATH`.

    Returns
    -------
    The compiled ``mujoco.MjModel`` (timestep 1e-4 s, Euler).
    """
    phys = physical_from_lumped(params)
    if payload is not None:
        if len(payload) != 2:
            raise ConfigError(f"payload: must be (mass [kg], distance [m]), got {payload!r}")
        mass, distance = float(payload[0]), float(payload[1])
        with_payload(params, mass, distance)  # validates both numbers
    spec = _load_spec(model_path)
    spec.modelname = f"eddm-{params.name}"

    link1 = spec.body("link1")
    link2 = spec.body("link2")
    _set_inertial(link1, phys.m1, phys.lc1, phys.I1)
    _set_inertial(link2, phys.m2, phys.lc2, phys.I2)
    link2.pos = [0.0, 0.0, -phys.l1]
    spec.geom("link1").fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -phys.l1]

    shoulder = spec.joint("shoulder")
    elbow = spec.joint("elbow")
    shoulder.damping = [params.fv1, 0.0, 0.0]
    elbow.damping = [params.fv2, 0.0, 0.0]
    # Joint 1: symmetric frictionloss plus a constant torque gives fc1_pos moving +, fc1_neg moving -.
    shoulder.frictionloss = 0.5 * (params.fc1_pos + params.fc1_neg)
    offset = spec.actuator(_COULOMB_OFFSET)
    offset.biasprm = [0.5 * (params.fc1_neg - params.fc1_pos)] + [0.0] * 9
    elbow.frictionloss = params.fc2
    for name, limit in zip(_MOTORS, params.u_max, strict=True):
        spec.actuator(name).ctrlrange = [-limit, limit]

    if payload is not None and mass > 0.0:
        body = link2.add_body(name="payload", pos=[0.0, 0.0, -distance])
        body.explicitinertial = True
        body.mass = mass
        body.ipos = [0.0, 0.0, 0.0]
        body.inertia = [0.0, 0.0, 0.0]  # a point mass
        body.add_site(name="payload", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.03, 0, 0], group=2)
    return spec.compile()


def _link_group(model: mujoco.MjModel, data: mujoco.MjData, root: int, anchor, axis, down):
    """Mass [kg], signed COM distance along ``down`` [m] and inertia about the joint axis [kg m^2]."""
    bodies = [b for b in range(1, model.nbody) if model.body_weldid[b] == root]
    mass = 0.0
    first_moment = np.zeros(3)
    inertia = 0.0
    for b in bodies:
        m = float(model.body_mass[b])
        r = data.xipos[b] - anchor
        R = data.ximat[b].reshape(3, 3)
        inertia += float(axis @ (R @ (model.body_inertia[b] * (R.T @ axis))))
        r_perp = r - (r @ axis) * axis
        inertia += m * float(r_perp @ r_perp)
        mass += m
        first_moment += m * r_perp
    if not mass > 0.0:
        raise ConfigError(f"model: body {model.body(root).name!r} has no mass")
    com = first_moment / mass
    lc = float(com @ down)
    if np.linalg.norm(com - lc * down) > 1e-9:
        raise ConfigError(
            f"model: centre of mass of {model.body(root).name!r} is off the link line; "
            "the lumped model (33)-(36) needs it on the line through both joints"
        )
    return mass, lc, inertia


def lumped_from_model(model: mujoco.MjModel, name: str = "from_model") -> LumpedParams:
    """Lumped parameters p1..p5, friction and torque limits of a compiled arm (reverse mapping).

    Computed from the bodies' masses and inertias at q = 0 (every jointless body is lumped into
    the link it is welded to, so a payload is included), the joints' damping and frictionloss,
    the joint-1 Coulomb offset actuator and the motors' control ranges.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    shoulder = model.joint("shoulder")
    elbow = model.joint("elbow")
    a1 = data.xanchor[shoulder.id].copy()
    a2 = data.xanchor[elbow.id].copy()
    axis = data.xaxis[shoulder.id].copy()
    if not np.allclose(data.xaxis[elbow.id], axis, atol=1e-12):
        raise ConfigError("model: the shoulder and elbow hinge axes must be parallel")
    l1 = float(np.linalg.norm(a2 - a1))
    down = (a2 - a1) / l1
    g = float(np.linalg.norm(model.opt.gravity))
    if g > 0.0 and not np.allclose(model.opt.gravity / g, down, atol=1e-9):
        raise ConfigError("model: at q = 0 link 1 must hang along gravity")
    m1, lc1, J1 = _link_group(model, data, shoulder.bodyid[0], a1, axis, down)
    m2, lc2, J2 = _link_group(model, data, elbow.bodyid[0], a2, axis, down)

    def dof(joint, array):
        return float(array[joint.dofadr[0]])

    offset = 0.0
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, _COULOMB_OFFSET) >= 0:
        act = model.actuator(_COULOMB_OFFSET)
        offset = float(act.biasprm[0] * act.gear[0])
    floss1 = dof(shoulder, model.dof_frictionloss)
    u_max = tuple(float(model.actuator(n).ctrlrange[1]) for n in _MOTORS)
    return LumpedParams(
        p1=float(J1 + m2 * l1 * l1 + J2),
        p2=float(J2),
        p3=float(m2 * l1 * lc2),
        p4=float(g * (m1 * lc1 + m2 * l1)),
        p5=float(g * m2 * lc2),
        fv1=dof(shoulder, model.dof_damping),
        fv2=dof(elbow, model.dof_damping),
        fc1_pos=floss1 - offset,
        fc1_neg=floss1 + offset,
        fc2=dof(elbow, model.dof_frictionloss),
        u_max=u_max,
        name=name,
    )
