"""The per-controller workspace of the MPC kernels: two packed arrays, their slots and fields.

Every kernel of one MPC sample reads and writes two arrays built once per controller by
:class:`Workspace`: ``F`` (float64) holds the weights, limits, the QP's constant structure, the
state kept between samples (previous state, filtered v(k), torque history), this sample's
trajectories, the linearisation and the optimisers' scratch; ``I`` (int64) holds sizes and flags
(set once), the sample's state and outputs, and the offsets of every field of ``F``. One call then
carries a whole sample's data in two arguments (each array argument costs numba about 0.05 us to
unbox). Field names follow the paper: ``yref`` (25), ``y0`` (26), ``M`` (21), ``G``, ``mtpsi`` and
``K1`` of (24) and (30).
"""

from __future__ import annotations

import numpy as np

from models.fast import njit

# -- the optimiser stages of a controller's chain, and what a kernel call returns ------------------------
STAGE_NO, STAGE_NPLN, STAGE_NPLA = 0, 1, 2
"""The optimisers, in the order of MPC-NO's fallback chain (NO, NPLn, NPLa); after the last a controller
holds u(k-1)."""
STAGE_LABELS = ("mpc-no", "mpc-npln", "mpc-npla")
MAX_STAGES = 3
DONE = 0
"""A kernel call finished the sample: the torque is in ``u``, the history pushed."""
QP_READY = 1
"""A kernel call stopped with a QP assembled in ``hqp``.. ``ub`` for a Python backend to solve."""
STATUSES = ("unconstrained", "trimmed", "ok", "max_iter", "linesearch", "hold")
"""Optimiser status names by code."""
ST_UNCONSTRAINED, ST_TRIMMED, ST_OK, ST_MAX_ITER, ST_LINESEARCH, ST_HOLD = range(6)
# Failure codes of one stage (kept per stage in I[I_FAILS + stage index]).
FAIL_QP = 10
"""10 + gi_solve status: the compiled QP solver failed."""
FAIL_CHECK = 20
"""20 + check_answer code: the QP answer failed the answer check."""
FAIL_NONFINITE = 30
"""The stage's torque is not finite (or its linear solve broke down)."""
FAIL_EXT = 40
"""The Python QP backend raised (the engine keeps its message)."""
ACTIVE_KINDS = ("u_max", "u_min", "du", "y_max", "y_min")
"""Active-constraint codes are kind * n + joint."""

# -- I: sizes and flags (set once), state, outputs, then the offsets of F's fields ------------------------
I_N, I_NU, I_NJ, I_D, I_NRLIN, I_K1, I_DIST, I_TREF, I_USES_NPL, I_WIDTH = range(10)
I_ROWS_MAX, I_ROWS_MIN, I_HAS_DU, I_NQ, I_NIN, I_MAX_ITER, I_WARM, I_SMOOTH, I_EXT, I_INTERIOR = range(10, 20)
I_NSTAGES = 20
I_STAGES = 21  # .. 23: the chain's stage codes
I_HAS_PREV, I_K, I_LIN_K, I_HAS_PLAN, I_STAGE = range(24, 29)
I_STATUS, I_ITERS, I_NACT, I_T_FREE, I_T_LIN, I_T_OPT, I_NPLAN, I_LIN_DONE, I_ACT_KEY = range(29, 38)
I_CLOCK = 38  # two int64 of clock scratch
I_FAILS = 40  # .. 42: each stage's failure code this sample (0: not reached or answered)
I_QP_ITERS = 43
"""Iterations a Python QP backend reported (added to I_ITERS on resuming)."""
I_ACT = 48  # active-constraint codes, up to 5 n of them
MAX_JOINTS = 64
I_OFF = I_ACT + 5 * MAX_JOINTS
"""Offsets of FIELDS in F start here (I[I_OFF + i] .. I[I_OFF + i + 1])."""
FIELDS = (
    # constants
    "psi", "lam", "umax", "du", "tpow", "ymax", "ymin", "scal",
    # state kept between samples
    "xprev", "vf", "hist", "histp",
    # this sample
    "x", "v", "yref", "y0", "e",
    # linearisation
    "M", "G", "mtpsi", "K1",
    # outputs
    "u", "plan", "pred", "fchk",
    # scratch: step response, solves
    "aaug", "baug", "pc", "pn", "flat", "chol", "bvec", "dd",
    # QP (23), its structure built once, only its vectors refreshed
    "hqp", "gqp", "cqp", "lqp", "uqp", "lb", "ub", "lbt", "ubt", "ctol", "qx", "chk",
    # SQP
    "Y", "J", "z", "ylin", "zq", "dirn", "zt", "yt", "S", "us",
    # interior answers
    "hch", "gneg",
)  # fmt: skip
(
    F_PSI, F_LAM, F_UMAX, F_DU, F_TPOW, F_YMAX, F_YMIN, F_SCAL,
    F_XPREV, F_VF, F_HIST, F_HISTP,
    F_X, F_V, F_YREF, F_Y0, F_E,
    F_M, F_G, F_MTPSI, F_K1,
    F_U, F_PLAN, F_PRED, F_FCHK,
    F_AAUG, F_BAUG, F_PC, F_PN, F_FLAT, F_CHOL, F_BVEC, F_DD,
    F_HQP, F_GQP, F_CQP, F_LQP, F_UQP, F_LB, F_UB, F_LBT, F_UBT, F_CTOL, F_QX, F_CHK,
    F_Y, F_J, F_Z, F_YLIN, F_ZQ, F_DIRN, F_ZT, F_YT, F_S, F_US,
    F_HCH, F_GNEG,
) = range(len(FIELDS))  # fmt: skip
SCAL_SMOOTH, SCAL_RHO, SCAL_TOL, SCAL_COST, SCAL_T, SCAL_MARGIN, SCAL_PHI, SCAL_LAST = range(8)
"""Slots of the field ``scal``: v(k)'s smoothing, the slack penalty, the SQP tolerance, the last cost, the
period Tc [s], the interior answer's margin, and the SQP's merit and last step size between the calls
of one sample."""


@njit
def field(F, I, k):  # noqa: ANN001, ANN201
    """The 1-D view of field ``k`` of F."""
    return F[I[I_OFF + k] : I[I_OFF + k + 1]]


class Workspace:
    """The packed arrays ``F`` and ``I`` of one MPC controller (see the module docstring).

    Parameters
    ----------
    n, N, Nu, d : joints, horizons, delay [samples].
    nq, n_in : variables and rows of C of the QP (23).
    """

    def __init__(self, n: int, N: int, Nu: int, d: int, nq: int, n_in: int) -> None:
        if n > MAX_JOINTS:
            raise ValueError(f"Workspace: at most {MAX_JOINTS} joints")
        nN, nv, nx = n * N, n * Nu, 2 * n
        nxa = nx + n * d
        w = n if n <= 4 else 4 * ((n + 3) // 4)  # the step response's columns, whole 4-wide vectors
        sizes = {
            "psi": nN, "lam": nv, "umax": n, "du": n, "tpow": N, "ymax": n, "ymin": n, "scal": 8,
            "xprev": nx, "vf": nx, "hist": n * (d + 1), "histp": n * (d + 1),
            "x": nx, "v": nx, "yref": nN, "y0": nN, "e": nN,
            "M": nN * nv, "G": nv * nv, "mtpsi": nv * nN, "K1": n * nN,
            "u": n, "plan": nv, "pred": nN, "fchk": 2 * MAX_STAGES,
            "aaug": nxa * nxa, "baug": nxa * w, "pc": nxa * w, "pn": nxa * w, "flat": nN * n,
            "chol": nv * nv, "bvec": nv, "dd": n,
            "hqp": nq * nq, "gqp": nq, "cqp": n_in * nq, "lqp": n_in, "uqp": n_in, "lb": nq, "ub": nq,
            "lbt": nq, "ubt": nq, "ctol": n_in, "qx": nq, "chk": 2,
            "Y": nN, "J": nN * nv, "z": nv, "ylin": nN, "zq": nv, "dirn": nv, "zt": nv, "yt": nN,
            "S": 2 * nx * nv, "us": N * n,
            "hch": nq * nq, "gneg": nq,
        }  # fmt: skip
        offsets = [0]
        for name in FIELDS:
            offsets.append(offsets[-1] + sizes[name])
        self.F = np.zeros(offsets[-1])
        self.I = np.zeros(I_OFF + len(FIELDS) + 1, dtype=np.int64)
        self.I[I_OFF:] = offsets
        self._off = dict(zip(FIELDS, offsets, strict=False))
        self._size = sizes
        I = self.I
        I[I_N], I[I_NU], I[I_NJ], I[I_D] = N, Nu, n, d
        I[I_NQ], I[I_NIN], I[I_WIDTH] = nq, n_in, w
        I[I_LIN_K] = -1

    def view(self, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
        """A view of one field of F (shared memory), optionally reshaped."""
        o = self._off[name]
        v = self.F[o : o + self._size[name]]
        return v if shape is None else v.reshape(shape)
