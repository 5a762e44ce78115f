"""One MPC sample in one kernel call: the prediction, the controller's chain of optimisers, the epilogue.

:func:`mpc_step` takes the measured state and the reference window and runs, on a controller's
workspace: v(k) and the reference, the free trajectory and the linearisation when the first
optimiser uses them, then the chain of optimisers in ``I[I_STAGES]`` (MPC-NO: NO, NPLn, NPLa;
MPC-NPLn: NPLn, NPLa; MPC-NPLa: NPLa): a stage that fails (its code kept in ``I[I_FAILS + i]``)
hands over to the next, and after the last the controller holds u(k-1). The epilogue clips the
torque, pushes it into the history and writes the result. With a Python QP backend (``I[I_EXT]``) a
stage stops with its QP assembled (QP_READY); :func:`mpc_resume` goes on from the backend's answer.
Phase times [ns]: ``I[I_T_FREE]`` (v(k), reference, free trajectory), ``I[I_T_LIN]``, ``I[I_T_OPT]``
(the optimisers and the epilogue, summed over the calls of the sample).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.mpc.optimisers import no_run, no_start, npla, npln, npln_result, qp_check
from controllers.mpc.prediction import free, linearise, prepare
from controllers.mpc.workspace import (
    DONE,
    F_CHK,
    F_FCHK,
    F_HIST,
    F_HISTP,
    F_PRED,
    F_QX,
    F_SCAL,
    F_U,
    F_UMAX,
    FAIL_EXT,
    I_ACT,
    I_ACT_KEY,
    I_CLOCK,
    I_D,
    I_FAILS,
    I_HAS_PLAN,
    I_ITERS,
    I_K,
    I_LIN_DONE,
    I_LIN_K,
    I_MAX_ITER,
    I_N,
    I_NACT,
    I_NJ,
    I_NPLAN,
    I_NRLIN,
    I_NSTAGES,
    I_QP_ITERS,
    I_ROWS_MAX,
    I_ROWS_MIN,
    I_STAGE,
    I_STAGES,
    I_STATUS,
    I_T_FREE,
    I_T_LIN,
    I_T_OPT,
    I_USES_NPL,
    MAX_STAGES,
    QP_READY,
    SCAL_COST,
    SCAL_T,
    ST_HOLD,
    STAGE_NO,
    STAGE_NPLN,
    field,
)  # fmt: skip
from models.fast import njit, now_ns

START = -2
"""_stages: the current stage has not run yet."""


@njit(nogil=False)  # sweeps run in processes, not threads: releasing the GIL would only add to each call
def mpc_step(P, F, I, x_in, refq, out):  # noqa: ANN001, ANN201
    """One sample (module docstring): the state ``x_in`` (2n,), the reference window ``refq`` (N + 1, n)
    -> :func:`report`'s tuple, whose code is DONE or QP_READY. When done, ``out`` (N + 1, n) holds the
    torque (row 0) and the prediction (rows 1..N; undefined after a hold)."""
    T = field(F, I, F_SCAL)[SCAL_T]
    clk = I[I_CLOCK : I_CLOCK + 2]
    t0 = now_ns(clk)
    I[I_LIN_DONE] = 0
    I[I_NACT] = 0
    for i in range(MAX_STAGES):
        I[I_FAILS + i] = 0
    prepare(P, T, F, I, x_in, refq)
    t1 = now_ns(clk)
    t2 = t1
    if I[I_USES_NPL]:
        free(P, T, F, I)
        t1 = now_ns(clk)
        if I[I_LIN_K] < 0 or I[I_K] - I[I_LIN_K] >= I[I_NRLIN]:
            linearise(P, T, F, I)
        t2 = now_ns(clk)
    I[I_T_FREE] = t1 - t0
    I[I_T_LIN] = t2 - t1
    I[I_T_OPT] = 0
    I[I_STAGE] = 0
    code = _stages(P, T, F, I, out, START)
    I[I_T_OPT] += now_ns(clk) - t2
    return report(F, I, code)


@njit(nogil=False)
def mpc_resume(P, F, I, x, ok, iterations, out):  # noqa: ANN001, ANN201
    """The sample after a Python backend answered the QP of the current stage: its answer ``x`` (nq,)
    (``ok`` false: the backend raised), with the ``iterations`` it reports -> :func:`report`'s tuple."""
    T = field(F, I, F_SCAL)[SCAL_T]
    clk = I[I_CLOCK : I_CLOCK + 2]
    t0 = now_ns(clk)
    stage = I[I_STAGES + I[I_STAGE]]
    code = FAIL_EXT
    if ok:
        qx = field(F, I, F_QX)
        for i in range(qx.shape[0]):
            qx[i] = x[i]
        I[I_QP_ITERS] = iterations
        code = qp_check(F, I)
        if code == 0:
            if stage == STAGE_NO:
                code = no_run(P, T, F, I, True)
            else:
                I[I_ITERS] = iterations
                code = npln_result(F, I)
    code = _stages(P, T, F, I, out, code)
    I[I_T_OPT] += now_ns(clk) - t0
    return report(F, I, code)


@njit
def _stages(P, T, F, I, out, code):  # noqa: ANN001, ANN201
    """The chain from the current stage, whose outcome so far is ``code`` (START: not run yet, 0: it
    answered, QP_READY, or its failure code): DONE (after the epilogue) or QP_READY."""
    while True:
        if code == QP_READY:
            return QP_READY
        if code == 0:
            break
        i = I[I_STAGE]
        if code != START:  # this stage failed: the next one (or the hold) takes over
            I[I_FAILS + i] = code
            chk = field(F, I, F_CHK)
            fchk = field(F, I, F_FCHK)
            fchk[2 * i] = chk[0]
            fchk[2 * i + 1] = chk[1]
            i += 1
            I[I_STAGE] = i
        if i >= I[I_NSTAGES]:
            _hold(F, I)
            break
        code = _run(P, T, F, I, I[I_STAGES + i])
    commit(F, I)
    _results(F, I, out)
    return DONE


@njit
def _run(P, T, F, I, stage):  # noqa: ANN001, ANN201
    """Run one optimiser from its start: 0 (its torque set), a failure code or QP_READY."""
    I[I_ITERS] = 0
    I[I_NACT] = 0
    if stage == STAGE_NO:
        no_start(P, T, F, I)
        return no_run(P, T, F, I, False)
    if not I[I_USES_NPL] and I[I_LIN_DONE] == 0:  # MPC-NO's fallbacks: the NPL data of this sample
        free(P, T, F, I)
        if I[I_LIN_K] != I[I_K]:
            linearise(P, T, F, I)
        I[I_LIN_DONE] = 1
    if stage == STAGE_NPLN:
        return npln(F, I)
    return npla(F, I)


@njit
def _hold(F, I):  # noqa: ANN001, ANN201
    """The last resort: u(k) = u(k-1), no plan, no prediction."""
    n, d = I[I_NJ], I[I_D]
    up = field(F, I, F_HIST)[n * d : n * d + n]
    u = field(F, I, F_U)
    for j in range(n):
        u[j] = up[j]
    I[I_STATUS] = ST_HOLD
    I[I_ITERS] = 0
    I[I_NACT] = 0
    I[I_NPLAN] = 0
    field(F, I, F_SCAL)[SCAL_COST] = math.nan


@njit
def commit(F, I):  # noqa: ANN001, ANN201
    """The epilogue: clip u(k) to the limits, keep the plan (unless the sample fell back), push u(k)
    into the torque history, k += 1."""
    n, d = I[I_NJ], I[I_D]
    u = field(F, I, F_U)
    umax = field(F, I, F_UMAX)
    hist = field(F, I, F_HIST)
    histp = field(F, I, F_HISTP)
    for i in range(n * (d + 1)):
        histp[i] = hist[i]
    for j in range(n):
        u[j] = min(max(u[j], -umax[j]), umax[j])
    for i in range(n * d):
        hist[i] = hist[i + n]
    for j in range(n):
        hist[n * d + j] = u[j]
    I[I_HAS_PLAN] = 1 if I[I_STAGE] == 0 and I[I_STATUS] != ST_HOLD else 0
    I[I_K] += 1


@njit
def _results(F, I, out):  # noqa: ANN001, ANN201
    """The torque (row 0) and the prediction (rows 1..N) into ``out`` (N + 1, n); I[I_ACT_KEY] gets a key
    of the active set (its codes as bits)."""
    n, N = I[I_NJ], I[I_N]
    u = field(F, I, F_U)
    pred = field(F, I, F_PRED)
    for j in range(n):
        out[0, j] = u[j]
    for p in range(N):
        for j in range(n):
            out[1 + p, j] = pred[p * n + j]
    key = 0
    for i in range(I[I_NACT]):
        key |= 1 << I[I_ACT + i]
    I[I_ACT_KEY] = key


@njit
def report(F, I, code):  # noqa: ANN001, ANN201
    """What the step's record needs, by value: ``(code, stage, status, iterations, active key, t_free_us,
    t_lin_us, t_opt_us, cost)``; the times are I's nanoseconds times 1e-3."""
    return (
        code,
        I[I_STAGE],
        I[I_STATUS],
        I[I_ITERS],
        I[I_ACT_KEY],
        I[I_T_FREE] * 1e-3,
        I[I_T_LIN] * 1e-3,
        I[I_T_OPT] * 1e-3,
        field(F, I, F_SCAL)[SCAL_COST],
    )


def warm_up(P: np.ndarray) -> None:
    """Compile (or load) :func:`mpc_step` and :func:`mpc_resume` for the model ``P`` (its kind: the EDDM's
    1-D constants or a chain's 2-D ones) on a two-sample problem."""
    from controllers.mpc.workspace import Workspace

    n = 2 if P.ndim == 1 else (P.shape[1] - 3) // 24  # models.fast.chain.STRIDE constants per joint
    N, Nu = 3, 2
    nv = n * Nu
    lay = Workspace(n, N, Nu, 0, nv, nv)
    F, I = lay.F, lay.I
    lay.view("scal")[SCAL_T] = 0.005
    for name, value in (("psi", 1.0), ("lam", 1.0), ("umax", 10.0), ("du", np.inf), ("lb", -np.inf),
                        ("ub", np.inf), ("lbt", -np.inf), ("ubt", np.inf), ("ctol", 1.0)):  # fmt: skip
        lay.view(name)[:] = value
    lay.view("cqp", (nv, nv))[:] = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(n))
    I[I_NRLIN], I[I_USES_NPL], I[I_MAX_ITER], I[I_ROWS_MAX], I[I_ROWS_MIN] = 1, 1, 5, -1, -1
    I[I_NSTAGES] = 3
    I[I_STAGES : I_STAGES + 3] = (STAGE_NO, STAGE_NPLN, 2)
    out = np.empty((N + 1, n))
    mpc_step(P, F, I, np.zeros(2 * n), np.zeros((N + 1, n)), out)
    mpc_resume(P, F, I, np.zeros(nv), False, 0, out)
