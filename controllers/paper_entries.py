"""The registry entries of the paper's five controllers, with their per-scenario defaults."""

from __future__ import annotations

import math
from typing import Any

from controllers import defaults as D
from controllers.registry import DELAY_MODEL, INTERNAL_REFERENCE, PREDICTIVE, Context, Entry

T_REF_STEP = 0.95
"""Internal-reference parameter for step references (Table 2, Fig. 7)."""


def _is_eddm(ctx: Context) -> bool:
    return ctx.robot_key == "eddm"


def mpc_defaults(ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    """N from Tc, T_ref = 0.95 for steps, the delay modelled unless ``delay_aware`` is false, weights.

    The weights are the paper's on the EDDM and derived from the arm otherwise
    (:func:`controllers.defaults.mpc_weights`).
    """
    from models.validation import check_flag

    opts = dict(options)
    opts.setdefault("N", D.default_horizon(ctx.Tc))
    if ctx.ref == "step":
        opts.setdefault("t_ref", T_REF_STEP)
    aware = check_flag("delay_aware", opts.pop("delay_aware", True))
    opts.setdefault("delay", ctx.delay if aware else 0)
    if not _is_eddm(ctx) and ("psi" not in opts or "lam" not in opts):
        N = opts["N"] if isinstance(opts["N"], int) else D.default_horizon(ctx.Tc)
        psi, lam = D.mpc_weights(ctx.robot, ctx.Tc, N, ctx.q0)
        opts.setdefault("psi", psi)
        opts.setdefault("lam", lam)
    if not _is_eddm(ctx):
        opts.setdefault("v_smoothing", D.V_SMOOTHING)
    return opts


NO_QP = ("solver", "qp_eps_abs", "slack_penalty", "y_min", "y_max")
"""MpcConfig fields of the QP (23): MPC-NPLa has none (it trims (24) or (31), without output limits)."""
SQP_ONLY = ("tol", "max_iter", "warm_start")
"""MpcConfig fields of MPC-NO's SQP iterations only."""


def mpc_unused(algo: str):  # noqa: ANN201 - an UnusedFn
    """The options an MPC entry would not use: MPC-NPLa's QP fields, MPC-NO's SQP fields elsewhere,
    and ``delay_aware`` false when there is no loop delay to be unaware of (or ``delay`` is given)."""
    no_qp = "MPC-NPLa solves no QP (it trims (24) or (31), without output limits)"
    ignored = {"mpc-npla": dict.fromkeys(NO_QP, no_qp), "mpc-npln": {}, "mpc-no": {}}[algo]
    if algo != "mpc-no":
        ignored.update({name: f"only MPC-NO's SQP iterations use it, not {algo}" for name in SQP_ONLY})

    def unused(ctx: Context, options: dict[str, Any]) -> dict[str, str]:
        out = {k: why for k, why in ignored.items() if k in options}
        if options.get("delay_aware") is False:
            if "delay" in options:
                out["delay_aware"] = "the MPC's own delay is given (delay), which delay_aware would set"
            elif ctx.delay == 0:
                out["delay_aware"] = "the loop has no fixed delay for the MPC to be unaware of"
        return out

    return unused


def mpc_no_defaults(ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    """:func:`mpc_defaults`, and on arms other than the EDDM the SQP warm-started from the shifted previous
    optimum (the paper's constant start stays the EDDM's default): at N = 90 it converges in two QPs where
    the cold start needs three in a sixth of the samples (Panda, 1 kHz), to the same optimum."""
    opts = mpc_defaults(ctx, options)
    if not _is_eddm(ctx):
        opts.setdefault("warm_start", True)
    return opts


def _ctc_alpha(ctx: Context, opts: dict[str, Any], floor: float, two_dof: bool) -> tuple[float, ...]:
    """Per-joint poles of :func:`controllers.defaults.ctc_tuning` for the run's reference (floor without one)."""
    if ctx.reference is None:
        return (floor,) * ctx.robot.n
    from controllers.ctc import CtcPid2dofConfig

    t_f, feedforward = None, True
    if two_dof:
        t_f, feedforward = opts.get("t_f", CtcPid2dofConfig.t_f), opts.get("feedforward", True)
        if not (isinstance(t_f, (int, float)) and not isinstance(t_f, bool) and math.isfinite(t_f) and t_f > 0):
            return (floor,) * ctx.robot.n  # the config refuses it with its own message
    compensation = opts.get("coulomb_compensation", True)
    tuning = D.ctc_tuning(
        ctx.robot, ctx.Tc, tuple(a[:-1] for a in ctx.reference), floor, delay=ctx.delay,
        coulomb_compensation=compensation is not False, prefilter_t_f=None if t_f is None else float(t_f),
        feedforward=feedforward is not False, cache_key=ctx.robot_key,
    )  # fmt: skip
    return tuning.alpha


def ctc_defaults(ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    """The paper's tuning on the EDDM; on any other arm per-joint poles from ALPHA up (:func:`controllers.defaults.ctc_tuning`)."""
    opts = dict(options)
    if not _is_eddm(ctx) and "alpha" not in opts:
        opts["alpha"] = _ctc_alpha(ctx, opts, D.ALPHA, two_dof=False)
    return opts


def ctc2dof_defaults(ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    """The paper's tuning on the EDDM; on any other arm per-joint poles from ALPHA_2DOF up, for the prefiltered reference."""
    opts = dict(options)
    if not _is_eddm(ctx) and "alpha" not in opts:
        opts["alpha"] = _ctc_alpha(ctx, opts, D.ALPHA_2DOF, two_dof=True)
    return opts


def _mpc(cls_name: str):  # noqa: ANN202 - a lazy factory
    def factory(config, Tc, robot):  # noqa: ANN001, ANN202
        from controllers import mpc

        return getattr(mpc, cls_name)(config, Tc, robot)

    return factory


def _ctc(cls_name: str):  # noqa: ANN202
    def factory(config, Tc, robot):  # noqa: ANN001, ANN202
        from controllers import ctc

        return getattr(ctc, cls_name)(config, Tc, robot)

    return factory


def entries() -> list[Entry]:
    """MPC-NO, MPC-NPLn, MPC-NPLa, CTC-PID, CTC-PID2dof."""
    from controllers.ctc import CtcPid2dofConfig, CtcPidConfig
    from controllers.mpc.config import MpcConfig

    mpc_caps = frozenset({PREDICTIVE, DELAY_MODEL, INTERNAL_REFERENCE, "paper", "mpc"})
    extra = {"delay_aware": (bool,)}
    return [
        Entry("mpc-no", _mpc("MpcNO"), MpcConfig, mpc_no_defaults, mpc_caps, extra,
              "MPC-NO: nonlinear optimisation (7) by Gauss-Newton SQP", mpc_unused("mpc-no")),
        Entry("mpc-npln", _mpc("MpcNPLn"), MpcConfig, mpc_defaults, mpc_caps, extra,
              "MPC-NPLn: nonlinear prediction, linearisation, QP (23)", mpc_unused("mpc-npln")),
        Entry("mpc-npla", _mpc("MpcNPLa"), MpcConfig, mpc_defaults, mpc_caps, extra,
              "MPC-NPLa: analytic (24) or K1 (30)-(31), trimmed", mpc_unused("mpc-npla")),
        Entry("ctc-pid", _ctc("CtcPid"), CtcPidConfig, ctc_defaults, frozenset({"paper", "ctc"}), {},
              "CTC-PID (40), triple-pole tuning"),
        Entry("ctc-pid2dof", _ctc("CtcPid2dof"), CtcPid2dofConfig, ctc2dof_defaults,
              frozenset({"paper", "ctc"}), {}, "CTC-PID2dof: CTC-PID behind a first-order prefilter"),
    ]
