"""The MPC's prediction: free trajectory (13)-(14), linearisation (19)-(20) with the delay (32), dynamic matrix (21).

Built on a :class:`models.robot.EulerModel` (any arm). With a computational delay of ``d``
samples the inputs acting over ``[k+p, k+p+1)`` for ``p < d`` are the torques already committed.
"""

from __future__ import annotations

import numpy as np

from controllers.mpc.dynamic_matrix import StepResponse
from controllers.mpc.problem import Layout, StepProblem
from models.robot import EulerModel, augment_delay


class Prediction:
    """Free trajectory, linearisation and nonlinear rollouts of one MPC controller.

    The linearisation (``M``, ``G = M' Psi M + Lam``, ``MtPsi = M' Psi`` and, for the K1
    realisation, ``K1``, the first n rows of (30)) is kept between samples and refreshed every
    ``nrlin`` samples.

    Parameters
    ----------
    model : the discrete prediction model (3) at the controller's Tc.
    layout : the problem's sizes and weights.
    k1 : whether to compute K1 (30) with each linearisation.
    """

    def __init__(self, model: EulerModel, layout: Layout, k1: bool) -> None:
        self.model = model
        self.layout = layout
        n, N, Nu, d = layout.n, layout.N, layout.Nu, layout.d
        self.k1 = k1
        self.M = np.zeros((n * N, n * Nu))
        self.M0 = self.M[:, :n]  # first block column, a view
        self.dd_buf = np.zeros(n)
        self.G: np.ndarray | None = None
        self.MtPsi: np.ndarray | None = None
        self.K1: np.ndarray | None = None
        self._sr = StepResponse(2 * n + n * d, n, N, n)
        self.lin_k = -1
        """Sample of the last linearisation (-1: none since reset)."""

    def reset(self) -> None:
        """Forget the linearisation."""
        self.lin_k = -1

    # -- free trajectory ---------------------------------------------------------------------------
    def free(self, prob: StepProblem) -> None:
        """Y0 (13)-(14) from U0 = (committed torques, then u(k-1) held), and e = Yref - Y0, into ``prob``."""
        if prob.Y0 is not None:
            return
        lay = self.layout
        d, N = lay.d, lay.N
        hist = prob.committed
        xs, v = prob.xs, prob.v
        model = self.model
        if d <= 1:
            # For d = 1 the one committed torque is u(k-1) itself.
            Y0 = model.free_trajectory(xs, hist[-1], v, N).ravel()
        else:
            x = xs
            head: list[float] = []
            n = lay.n
            for p in range(d - 1):
                x = model.step_tuple(x, hist[p + 1])
                x = tuple(a + b for a, b in zip(x, v, strict=True))
                head += x[:n]
            tail = model.free_trajectory(x, hist[-1], v, N - d + 1).ravel()
            Y0 = np.concatenate([head, tail])
        prob.Y0 = Y0
        prob.e = prob.Yref - Y0

    # -- linearisation -----------------------------------------------------------------------------
    def due(self, k: int) -> bool:
        """Whether the linearisation must be refreshed at sample k."""
        return self.lin_k < 0 or k - self.lin_k >= self.layout.config.nrlin

    def linearise(self, prob: StepProblem) -> None:
        """A, B (19)-(20) at (x(k), torque acting now), augmented by the delay (32); M (21) via (22)/(29)."""
        lay = self.layout
        d, n = lay.d, lay.n
        hist = prob.committed
        A, B = self.model.jacobians(prob.xs, hist[1] if d else hist[0])
        if d:
            A, B = augment_delay(A, B, d)
        flat = self._sr(A, B)
        M = self.M
        nN = n * lay.N
        for j in range(lay.Nu):
            M[n * j :, n * j : n * j + n] = flat[: nN - n * j]
        W = M * lay.psi_col
        self.MtPsi = W.T
        G = M.T @ W
        G += lay.Lam
        self.G = G
        if self.k1:
            self.K1 = np.linalg.solve(G, self.MtPsi)[:n]
        self.lin_k = prob.k

    def ensure(self, prob: StepProblem) -> None:
        """Free trajectory and a linearisation for this sample (when MPC-NO falls back)."""
        self.free(prob)
        if self.lin_k != prob.k:
            self.linearise(prob)

    # -- nonlinear rollouts (MPC-NO) ---------------------------------------------------------------
    def inputs(self, prob: StepProblem, z: np.ndarray) -> list[tuple[float, ...]]:
        """Torques acting over [k+p, k+p+1), p = 0..N-1, for increments z (n Nu,) [N m]."""
        lay = self.layout
        d, N, Nu, n = lay.d, lay.N, lay.Nu, lay.n
        hist = prob.committed
        zl = z.tolist()
        dec = []
        if n == 2:
            c1, c2 = prob.up
            for i in range(Nu):
                c1 += zl[2 * i]
                c2 += zl[2 * i + 1]
                dec.append((c1, c2))
        else:
            c = list(prob.up)
            for i in range(Nu):
                for j in range(n):
                    c[j] += zl[n * i + j]
                dec.append(tuple(c))
        if d == 0:
            last = dec[-1]
            return dec + [last] * (N - Nu)
        return [hist[p + 1] if p < d else dec[min(p - d, Nu - 1)] for p in range(N)]

    def outputs(self, prob: StepProblem, z: np.ndarray) -> np.ndarray:
        """Nonlinear prediction (11)-(12) for increments z: Y (nN,) [rad]."""
        lay = self.layout
        n_var = min(lay.N, lay.d + lay.Nu - 1)  # after this the input is held: use the free trajectory
        return self.model.predict(prob.xs, self.inputs(prob, z), prob.v, n_var)

    def outputs_sens(self, prob: StepProblem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Y (nN,) and its exact sensitivity J = dY/dz (nN, n Nu) along the predicted trajectory (11)."""
        lay = self.layout
        return self.model.rollout_sens(prob.xs, self.inputs(prob, z), prob.v, lay.d, lay.Nu)
