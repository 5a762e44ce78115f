"""The MPC-NPL optimisers over one sample's problem: MPC-NPLa (24)/(31) with trimming (Fig. 1), MPC-NPLn (23)."""

from __future__ import annotations

import numpy as np

from controllers.mpc.prediction import Prediction
from controllers.mpc.problem import Layout, Solution, StepProblem


def solve_npla(prob: StepProblem, lay: Layout, pred: Prediction) -> Solution:
    """MPC-NPLa: unconstrained minimum of (23) by (24) or (31), trimmed as in Fig. 1.

    du(k) is trimmed to the rate limits, then u(k) = u(k-1) + du(k) to the torque limits; output
    limits are not enforced. The cost is that of the applied move held over the horizon, on the
    linearised prediction.
    """
    pred.free(prob)
    e = prob.e
    n = lay.n
    if pred.k1:
        du = (pred.K1 @ e).tolist()
    else:
        du = np.linalg.solve(pred.G, pred.MtPsi @ e)[:n].tolist()
    active: list[str] = []
    dm = lay.du_max
    up = prob.up
    umax = lay.umax
    if n == 2:  # the EDDM's hot path: the same trimming in scalars
        d1, d2 = du
        if dm is not None:
            if d1 > dm[0] or d1 < -dm[0]:
                d1 = dm[0] if d1 > 0 else -dm[0]
                active.append("du[0]")
            if d2 > dm[1] or d2 < -dm[1]:
                d2 = dm[1] if d2 > 0 else -dm[1]
                active.append("du[1]")
        lim1, lim2 = umax
        u1, u2 = up[0] + d1, up[1] + d2
        if u1 > lim1:
            u1 = lim1
            active.append("u_max[0]")
        elif u1 < -lim1:
            u1 = -lim1
            active.append("u_min[0]")
        if u2 > lim2:
            u2 = lim2
            active.append("u_max[1]")
        elif u2 < -lim2:
            u2 = -lim2
            active.append("u_min[1]")
        d1, d2 = u1 - up[0], u2 - up[1]
        dd = pred.dd_buf
        dd[0] = d1
        dd[1] = d2
        predicted = pred.M0 @ dd
        predicted += prob.Y0
        r = prob.Yref - predicted
        lam = lay.lam_j
        cost = float(np.dot(r * r, lay.psi)) + lam[0] * d1 * d1 + lam[1] * d2 * d2
        status = "trimmed" if active else "unconstrained"
        return Solution((u1, u2), (d1, d2), predicted, status, 0, tuple(active), cost)
    if dm is not None:
        for j in range(n):
            if du[j] > dm[j] or du[j] < -dm[j]:
                du[j] = dm[j] if du[j] > 0 else -dm[j]
                active.append(f"du[{j}]")
    u = [0.0] * n
    for j in range(n):
        uj = up[j] + du[j]
        lim = umax[j]
        if uj > lim:
            uj = lim
            active.append(f"u_max[{j}]")
        elif uj < -lim:
            uj = -lim
            active.append(f"u_min[{j}]")
        u[j] = uj
    dd = np.array([u[j] - up[j] for j in range(n)])
    # The linearised prediction of the applied move held over the horizon.
    predicted = pred.M0 @ dd
    predicted += prob.Y0
    r = prob.Yref - predicted
    lam = lay.lam_j
    cost = float(np.dot(r * r, lay.psi))
    for j in range(n):
        cost += lam[j] * dd[j] * dd[j]
    status = "trimmed" if active else "unconstrained"
    return Solution(tuple(u), dd, predicted, status, 0, tuple(active), cost)


def solve_npln(prob: StepProblem, lay: Layout, pred: Prediction) -> Solution:
    """MPC-NPLn: the QP (23) with the linearised model (15), hard torque/rate and soft output limits."""
    pred.free(prob)
    dU, eps, sol = lay.qp_solve_npl(prob.up_t, pred.G, pred.MtPsi, prob.e, pred.M, prob.Y0)
    if lay.compiled:  # the same sums in one kernel (in order, where numpy's BLAS may block them)
        predicted = np.empty(lay.n * lay.N)
        cost = lay._fm.npl_outputs(pred.M, dU, prob.Y0, prob.Yref, lay.psi, lay.lam, predicted)
    else:
        predicted = prob.Y0 + pred.M @ dU
        r = prob.Yref - predicted
        cost = float(r @ (lay.psi * r) + dU @ (lay.lam * dU))
    if eps is not None:
        cost += lay.config.slack_penalty * float(np.sum(eps) + eps @ eps)
    up = prob.up
    n = lay.n
    u = tuple(up[j] + dU[j] for j in range(n))
    return Solution(
        u, dU, predicted, "ok", sol.iterations, lay.active(prob.up_t, dU, predicted), cost, sol.note
    )
