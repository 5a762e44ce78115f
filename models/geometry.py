"""The drawn kinematic chain of an MJCF arm: body and tip positions at any q (MuJoCo ``mj_kinematics``).

:func:`geometry_of` picks, from a compiled ``MjModel`` and the names of the arm's joints, the
bodies of the kinematic chain (the world, every body that carries a joint or is an ancestor of
one, then the joint-less bodies that continue the chain one child at a time, e.g. a flange) and,
when the last body has a site away from its origin, the farthest such site as the tip. Each link
is the segment from a body to its child (zero-length ones left out), tagged with the joint that
moves it. A planar arm (all hinge axes parallel, the chain in one plane) gets its common axis as
``normal``: the EDDM's hinge axes are horizontal (-y), so its chain stays in the vertical x-z
plane; link 1 has the lumped set's ``l1 = g p3 / p5`` (P1 included) and link 2 ends at the MJCF's
``tip`` site. :func:`robot_geometry` builds (and caches) the chain of a robot key's MuJoCo plant.

Used by the Rerun views (``bench.rerun``); controllers never import this module (nor MuJoCo).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class ArmGeometry:
    """The drawn kinematic chain of an arm: which MuJoCo bodies are points and which pairs are links.

    Points are the chain's bodies (``bodies``, parents before children, the world first) and, if
    ``tip_site`` is set, that site of the last body. Built once per model; :meth:`points` reuses
    one MjData (not thread-safe).
    """

    model: Any
    """The compiled ``mujoco.MjModel``."""
    data: Any
    """A ``mujoco.MjData`` of it, written by :meth:`points`."""
    qadr: np.ndarray
    """qpos addresses of the n joints, in the order of q, (n,)."""
    joint_ids: np.ndarray
    """MuJoCo ids of the n joints, (n,)."""
    bodies: tuple[int, ...]
    """Body ids of the chain's points."""
    tip_site: int | None
    """Site id of the tip (the last point), or None."""
    names: tuple[str, ...]
    """Name of each point (body names, then ``site:<name>`` for the tip)."""
    segments: np.ndarray
    """Links as (parent point, child point) indexes, (S, 2)."""
    segment_joint: np.ndarray
    """The joint (from 0) that moves each link, -1 for links of the fixed base, (S,)."""
    base: int
    """Point index of the fixed body that carries the first joint's body."""
    normal: np.ndarray | None
    """Planar arm: the common hinge axis in the world (unit), else None."""
    up: np.ndarray
    """Up in the world: against gravity (unit), (3,)."""
    reach: float
    """Sum of the link lengths [m]."""
    shared_anchor: np.ndarray
    """Whether each joint's anchor is an earlier joint's at every pose (the Panda's joints 1 and 2), (n,)."""

    @property
    def n_points(self) -> int:
        """Number of points per pose."""
        return len(self.bodies) + (self.tip_site is not None)

    @property
    def tip(self) -> int:
        """Point index of the tip (the last point)."""
        return self.n_points - 1

    def points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chain points and joint anchors for each row of joint angles ``q``.

        Parameters
        ----------
        q : joint angles [rad] (or positions [m] of slide joints), (m, n); other qpos entries stay
            at the model's ``qpos0``. Rows with a non-finite entry give NaN.

        Returns
        -------
        points : (m, n_points, 3) world positions [m]: ``data.xpos`` of ``bodies``, then the tip site.
        anchors : (m, n, 3) ``data.xanchor`` of the joints [m].
        """
        return _forward(self.model, self.data, self.qadr, self.joint_ids, self.bodies, self.tip_site, q)

    def tip_points(self, q: np.ndarray) -> np.ndarray:
        """The tip alone for each row of ``q`` (as :meth:`points`, cheaper), (m, 3) [m]."""
        import mujoco

        q = np.asarray(q, dtype=float).reshape(-1, len(self.qadr))
        m, d = self.model, self.data
        out = np.full((len(q), 3), np.nan)
        if self.tip_site is not None:
            src, row = d.site_xpos, self.tip_site
        else:
            src, row = d.xpos, self.bodies[-1]
        where = _qpos_index(self.qadr)
        kinematics, qpos, tip = mujoco.mj_kinematics, d.qpos, src[row]  # a view into MjData
        for i in np.flatnonzero(np.all(np.isfinite(q), axis=1)):
            qpos[where] = q[i]
            kinematics(m, d)
            out[i] = tip
        return out

    def strips(self, pts: np.ndarray) -> np.ndarray:
        """The links of each pose as 2-point strips, (m, S, 2, 3) [m]."""
        return pts[:, self.segments]


def _qpos_index(qadr: np.ndarray) -> Any:
    """A slice for contiguous qpos addresses (faster to assign in the per-sample loop), else the array."""
    lo = int(qadr[0]) if len(qadr) else 0
    return slice(lo, lo + len(qadr)) if np.array_equal(qadr, np.arange(lo, lo + len(qadr))) else qadr


def _forward(
    model: Any,
    data: Any,
    qadr: np.ndarray,
    joint_ids: np.ndarray,
    bodies: tuple[int, ...],
    tip_site: int | None,
    q: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``mj_kinematics`` at each row of ``q``: chain points and joint anchors (:meth:`ArmGeometry.points`)."""
    import mujoco

    q = np.asarray(q, dtype=float).reshape(-1, len(qadr))
    rows = np.flatnonzero(np.all(np.isfinite(q), axis=1))
    xpos_all = np.full((len(q), model.nbody, 3), np.nan)
    anchor_all = np.full((len(q), model.njnt, 3), np.nan)
    site_all = np.full((len(q), model.nsite, 3), np.nan)
    kinematics, qpos, xpos, xanchor, site_xpos = (
        mujoco.mj_kinematics,
        data.qpos,
        data.xpos,
        data.xanchor,
        data.site_xpos,
    )
    where = _qpos_index(qadr)
    for i in rows:  # the hot loop: whole-array copies are cheaper than picking bodies here
        qpos[where] = q[i]
        kinematics(model, data)
        xpos_all[i] = xpos
        anchor_all[i] = xanchor
        site_all[i] = site_xpos
    pts = xpos_all[:, list(bodies)]
    if tip_site is not None:
        pts = np.concatenate([pts, site_all[:, tip_site][:, None]], axis=1)
    return pts, anchor_all[:, joint_ids]


def geometry_of(model: Any, joint_names: Iterable[str]) -> ArmGeometry:
    """The drawn chain of the joints ``joint_names`` of a compiled MjModel (see :class:`ArmGeometry`)."""
    import mujoco

    joints = [model.joint(name) for name in joint_names]
    joint_ids = np.array([j.id for j in joints], dtype=int)
    qadr = np.array([int(j.qposadr[0]) for j in joints], dtype=int)
    parent = np.asarray(model.body_parentid, dtype=int)
    jbody = [int(b) for b in model.jnt_bodyid[joint_ids]]
    chain = {0}
    for b in jbody:
        while b != 0 and b not in chain:
            chain.add(b)
            b = int(parent[b])
    last = max(jbody)
    while True:  # joint-less bodies that continue the chain (a flange, an attachment frame)
        children = [c for c in range(1, model.nbody) if parent[c] == last]
        if len(children) != 1:
            break
        last = children[0]
        chain.add(last)
    bodies = tuple(sorted(chain))
    index = {b: i for i, b in enumerate(bodies)}
    sites = [s for s in range(model.nsite) if model.site_bodyid[s] == last]
    dist = [float(np.linalg.norm(model.site_pos[s])) for s in sites]
    tip_site = sites[int(np.argmax(dist))] if sites and max(dist) > 1e-6 else None
    names = tuple(model.body(b).name or f"body{b}" for b in bodies)
    if tip_site is not None:
        names += (f"site:{model.site(tip_site).name or tip_site}",)

    moved_by = {b: j for j, b in enumerate(jbody)}  # the last joint of a body wins

    def link_joint(b: int) -> int:
        while b not in moved_by and b != 0:
            b = int(parent[b])
        return moved_by.get(b, -1)

    segs = [(index[int(parent[b])], index[b], link_joint(int(parent[b]))) for b in bodies[1:]]
    if tip_site is not None:
        segs.append((index[last], len(bodies), link_joint(last)))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    q0 = np.asarray(model.qpos0)[qadr]
    probes = np.vstack([q0, q0 + rng.uniform(-1.0, 1.0, (3, len(qadr)))])  # link lengths may depend on q
    pts, anchors = _forward(model, data, qadr, joint_ids, bodies, tip_site, probes)
    seg = np.array([(a, b) for a, b, _ in segs], dtype=int).reshape(-1, 2)
    lengths = np.linalg.norm(pts[:, seg[:, 1]] - pts[:, seg[:, 0]], axis=-1).max(axis=0)
    keep = lengths > 1e-9
    gaps = np.linalg.norm(anchors[:, :, None] - anchors[:, None, :], axis=-1).max(axis=0)  # (n, n) [m]
    shared = np.array([bool(np.any(gaps[i, :i] < 1e-9)) for i in range(len(qadr))], dtype=bool)
    _forward(model, data, qadr, joint_ids, bodies, tip_site, q0[None])  # the rest pose, for the axes
    axes = np.array(data.xaxis[joint_ids])
    normal = None
    hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
    if all(int(model.jnt_type[j]) == hinge for j in joint_ids):
        a0 = axes[0] / np.linalg.norm(axes[0])
        parallel = all(np.linalg.norm(np.cross(a0, a / np.linalg.norm(a))) < 1e-9 for a in axes)
        spread = np.ptp(pts[0] @ a0)
        if parallel and spread < 1e-9:
            normal = a0
    g = np.asarray(model.opt.gravity, dtype=float)
    up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, 1.0])
    first = min(jbody)
    return ArmGeometry(
        model=model,
        data=data,
        qadr=qadr,
        joint_ids=joint_ids,
        bodies=bodies,
        tip_site=tip_site,
        names=names,
        segments=seg[keep],
        segment_joint=np.array([j for (_, _, j), k in zip(segs, keep, strict=True) if k], dtype=int),
        base=index[int(parent[first])],
        normal=normal,
        up=up,
        reach=float(lengths[keep].sum()),
        shared_anchor=shared,
    )


@functools.lru_cache(maxsize=16)
def robot_geometry(robot_key: str, lumped: Any = None) -> ArmGeometry:
    """The drawn chain of a robot's MuJoCo plant (``models.robots.load_robot(robot_key)``), cached.

    ``lumped`` is the EDDM's lumped parameter set (P1 changes l1), None for the nominal one; a
    payload and added friction are left out (they do not move bodies). The MuJoCo model is built
    even when a run uses the Euler plant.
    """
    from models.robots import PlantSpec, load_robot

    robot = load_robot(robot_key)
    plant = robot.make_plant(PlantSpec(kind="mujoco", lumped=lumped))
    return geometry_of(plant.model, plant.joint_names)
