"""The MPC-NO optimiser over one sample's problem: (7) with the nonlinear prediction (11)-(12), Gauss-Newton SQP."""

from __future__ import annotations

import numpy as np

from controllers.mpc.prediction import Prediction
from controllers.mpc.problem import Layout, Solution, StepProblem


def solve_no(prob: StepProblem, lay: Layout, pred: Prediction, warm_plan: np.ndarray | None = None) -> Solution:
    """MPC-NO: problem (7) with prediction (11)-(12) by SQP with a Gauss-Newton Hessian.

    Each iteration linearises the prediction exactly along the current trajectory, solves the
    QP (23) for the new increments (hard torque/rate limits, soft output limits), and takes an
    Armijo backtracking step on the merit (cost + soft-limit penalty). Converged ('ok') when the
    full QP step d_k just taken, or the estimated remaining distance to the solution
    ``theta / (1 - theta) max|d_k|`` with the observed contraction ``theta = max|d_k| / max|d_(k-1)|
    < 1/2``, is at most ``tol (1 + max u_max)`` [N m] (a Gauss-Newton step vanishes exactly at
    KKT points); 'max_iter' or 'linesearch' otherwise, with the best iterate returned.
    ``iterations`` counts QP subproblems. ``warm_plan``: the previous optimum, shifted, as the
    start when ``config.warm_start`` (and feasible).
    """
    cfg = lay.config
    n, nv = lay.n, lay.nv
    up_t = prob.up_t
    Yref = prob.Yref
    z = np.zeros(nv)
    if cfg.warm_start and warm_plan is not None and len(warm_plan) == nv:
        shifted = np.concatenate([warm_plan[n:], np.zeros(n)])
        if lay.feasible(up_t, shifted):
            z = shifted
    Y, J = pred.outputs_sens(prob, z)
    phi = lay.merit(Yref, Y, z)
    psi, lam = lay.psi, lay.lam
    status = "max_iter"
    it = 0
    tol_u = cfg.tol * (1.0 + max(lay.umax))  # [N m]
    last_size = 0.0
    note = None
    while it < cfg.max_iter:
        it += 1
        Ylin = Y - J @ z  # the QP predicts Ylin + J z'
        W = J * psi[:, None]
        G = J.T @ W + lay.Lam
        zq, eps, sol = lay.qp_solve(up_t, G, W.T @ (Yref - Ylin), J, Ylin)
        note = note or sol.note
        dirn = zq - z
        size = float(np.abs(dirn).max())
        # Distance to the solution after this step: the step itself, or theta / (1 - theta) of it
        # with the observed contraction theta = |d_k| / |d_(k-1)| (Gauss-Newton converges linearly).
        theta = size / last_size if last_size > 0.0 else 1.0
        small = size <= tol_u or (theta < 0.5 and size * theta / (1.0 - theta) <= tol_u)
        last_size = size
        r = Yref - Ylin - J @ zq
        model_val = float(r @ (psi * r) + zq @ (lam * zq))
        if eps is not None:
            model_val += cfg.slack_penalty * float(eps.sum() + eps @ eps)
        decrease = phi - model_val  # >= 0 up to the QP tolerance
        Yt = pred.outputs(prob, zq)
        phit = lay.merit(Yref, Yt, zq)
        if phit <= phi - 1e-4 * decrease:
            z, Y, phi = zq, Yt, phit
            if small:  # the full step just taken was below the tolerance
                status = "ok"
                break
            Y, J = pred.outputs_sens(prob, z)
            continue
        if small:  # at a stationary point up to round-off
            status = "ok"
            break
        alpha = 0.5
        accepted = False
        while alpha > 1e-6:
            zt = z + alpha * dirn
            Yt = pred.outputs(prob, zt)
            phit = lay.merit(Yref, Yt, zt)
            if phit <= phi - 1e-4 * alpha * decrease:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            status = "ok" if decrease <= 1e-12 * (1.0 + phi) else "linesearch"
            break
        z = zt
        Y, J = pred.outputs_sens(prob, z)
        phi = phit
    up = prob.up
    u = tuple(up[j] + z[j] for j in range(n))
    return Solution(u, z, Y, status, it, lay.active(up_t, z, Y), phi, note)
