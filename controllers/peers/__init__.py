"""Peer implementations of MPC-NO: the same problem (7) solved by CasADi (IPOPT, SQP, RTI) and do-mpc.

They exist to check our MPC-NO against independent solvers (:mod:`controllers.peers.lockstep`)
and to compare speed. Registered as ``casadi-ipopt``, ``casadi-sqp``, ``casadi-rti`` and
``do-mpc`` through :func:`entries`; CasADi and do-mpc are optional (``pip install -e ".[peers]"``):
without them the entries still exist and their factories raise a ConfigError with the install
hint, so the registry never breaks.

The Crocoddyl and mim-solvers peers ``crocoddyl-fddp``, ``crocoddyl-boxfddp``, ``mim-sqp`` and
``mim-csqp`` (:mod:`controllers.peers.crocoddyl_mpc`, ``pip install -e ".[croc]"``) solve the same
task as our MPCs, not problem (7); their entries come from the same :func:`entries`.

Modules: ``casadi_model`` (the Euler model (3) as a CasADi function, for the EDDM and any
Pinocchio model), ``problem`` (common options, problem (7), the MPC bookkeeping),
``casadi_mpc`` (the four controllers), ``lockstep`` (the comparison with a reference controller),
``crocoddyl_mpc`` (the same-task peers and the one import point of crocoddyl and mim_solvers).
"""

from __future__ import annotations

from typing import Any

from controllers.peers.casadi_model import INSTALL_HINT
from controllers.peers.casadi_mpc import (
    CasadiIpopt,
    CasadiRti,
    CasadiSqp,
    DoMpc,
    DoMpcConfig,
    IpoptConfig,
    RtiConfig,
    SqpConfig,
)
from controllers.peers.crocoddyl_mpc import CROC_PEERS, SAME_TASK
from controllers.peers.problem import PeerConfig

__all__ = [
    "INSTALL_HINT",
    "PEERS",
    "CasadiIpopt",
    "CasadiRti",
    "CasadiSqp",
    "DoMpc",
    "DoMpcConfig",
    "IpoptConfig",
    "PeerConfig",
    "RtiConfig",
    "SqpConfig",
    "defaults",
    "entries",
]

T_REF_STEP = 0.95
"""Internal-reference parameter for step references (the paper's, as for our MPCs)."""

PEERS = {
    "casadi-ipopt": (CasadiIpopt, "MPC-NO's problem (7) by IPOPT through CasADi nlpsol"),
    "casadi-sqp": (
        CasadiSqp,
        "MPC-NO's problem (7) by CasADi sqpmethod + qrqp (exact or Gauss-Newton Hessian)",
    ),
    "casadi-rti": (
        CasadiRti,
        "MPC-NO's problem (7) by a real-time iteration: one Gauss-Newton QP per sample",
    ),
    "do-mpc": (DoMpc, "MPC-NO's problem (7) as a do-mpc discrete model and MPC (IPOPT)"),
}
"""Registry name -> (controller class, description)."""


def _default_horizon(Tc: float) -> int:
    try:
        from controllers.defaults import default_horizon
    except ImportError:  # older layout
        from bench.scenarios import default_horizon
    return default_horizon(Tc)


def defaults(ctx: Any, options: dict[str, Any]) -> dict[str, Any]:
    """Per-scenario defaults, the same as our MPCs' (``controllers.paper_entries.mpc_defaults``).

    N from Tc, t_ref = 0.95 for steps, ``delay = ctx.delay`` unless the extra option
    ``delay_aware`` is False (then 0). On an arm other than the EDDM, psi and lam from
    :func:`controllers.defaults.mpc_weights` at ``ctx.q0`` and ``v_smoothing =
    controllers.defaults.V_SMOOTHING``, as for our MPCs there. Given options are never overridden.
    """
    from models.errors import ConfigError

    opts = dict(options)
    opts.setdefault("N", _default_horizon(ctx.Tc))
    if ctx.ref == "step":
        opts.setdefault("t_ref", T_REF_STEP)
    aware = opts.pop("delay_aware", True)
    if not isinstance(aware, bool):
        raise ConfigError(f"delay_aware: must be True or False, got {aware!r}")
    opts.setdefault("delay", ctx.delay if aware else 0)
    if getattr(ctx, "robot_key", "eddm") != "eddm":
        try:
            from controllers import defaults as arm_defaults
        except ImportError:  # older layout: no arm defaults
            return opts
        if "psi" not in opts or "lam" not in opts:
            N = opts["N"] if isinstance(opts["N"], int) else _default_horizon(ctx.Tc)
            q0 = getattr(ctx, "q0", None)
            psi, lam = (
                arm_defaults.mpc_weights(ctx.robot, ctx.Tc, N, q0)
                if q0 is not None
                else arm_defaults.mpc_weights(ctx.robot, ctx.Tc, N)
            )
            opts.setdefault("psi", psi)
            opts.setdefault("lam", lam)
        if hasattr(arm_defaults, "V_SMOOTHING"):
            opts.setdefault("v_smoothing", arm_defaults.V_SMOOTHING)
    return opts


def entries() -> list[Any]:
    """The registry entries of the peers (``controllers.registry.Entry``), CasADi's and Crocoddyl's.

    Never raises for missing optional packages: CasADi and do-mpc are imported when a peer is
    built, and a missing one is a ConfigError naming ``pip install -e ".[peers]"``.
    """
    from controllers.registry import DELAY_MODEL, INTERNAL_REFERENCE, PREDICTIVE, Entry

    caps = frozenset({PREDICTIVE, DELAY_MODEL, INTERNAL_REFERENCE, "peer", "mpc"})
    extra = {"delay_aware": (bool,)}
    same_task = caps | {SAME_TASK}
    return [
        Entry(name, cls, cls.config_cls, defaults, caps, extra, description)
        for name, (cls, description) in PEERS.items()
    ] + [
        Entry(name, cls, cls.config_cls, defaults, same_task, extra, description)
        for name, (cls, description) in CROC_PEERS.items()
    ]
