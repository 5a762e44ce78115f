"""The prediction model (3) behind one kernel interface: the EDDM's analytic model or any serial chain.

The MPC's kernels call these five, whatever the arm: :func:`f_into` (one Euler step),
:func:`free_into` (the free trajectory (13)-(14)), :func:`predict_into` (the nonlinear prediction
(11)-(12)), :func:`jacobians_into` (A, B of (19)-(20)) and :func:`sens_into` (outputs with their
exact sensitivities, MPC-NO). The model's constants ``P`` choose the implementation when a calling
kernel is compiled: a 1-D array is the EDDM's parameter vector
(:func:`models.fast.eddm.params_array`), a 2-D array ``(1, len)`` the constants of
:func:`models.fast.chain.chain_constants`. numba prunes the other branch (``P.ndim`` is a constant
of the argument's type), so a kernel compiled for the EDDM contains no chain code and the reverse.

States are ``x = [q; qd]`` (2n,), torques ``u`` (n,), outputs flat and sample-major (N n,).
"""

from __future__ import annotations

import numpy as np

from models.fast import chain, chain_derivatives, eddm, njit


@njit
def f_into(P, n, T, x, u, out):  # noqa: ANN001, ANN201
    """``out`` (2n,) = f(x, u) of (3), one step of period T."""
    if P.ndim == 1:
        a, b, c, d = eddm.step(P, T, x[0], x[1], x[2], x[3], u[0], u[1])
        out[0] = a
        out[1] = b
        out[2] = c
        out[3] = d
    else:
        chain.step(P[0], n, T, x, u, np.zeros(2 * n), out)


@njit
def free_into(P, n, T, x, u, v, N, out, o):  # noqa: ANN001, ANN201
    """The free trajectory (13)-(14) of N samples, ``u`` held and ``v`` added after each step: its
    outputs into ``out[o : o + n N]``."""
    if P.ndim == 1:
        eddm.free_into(P, T, x[0], x[1], x[2], x[3], u[0], u[1], v, N, out, o)
    else:
        chain.free_trajectory(P[0], n, T, x, u, v, N, out[o : o + n * N].reshape((N, n)))


@njit
def predict_into(P, n, T, x, us, v, n_var, Y):  # noqa: ANN001, ANN201
    """The prediction (11)-(12) into ``Y`` (N n,) for the torques ``us`` (N, n): ``n_var`` varying, then
    the last one held."""
    if P.ndim == 1:
        eddm.predict_into(P, T, x, us, v, n_var, Y)
    else:
        chain.predict_into(P[0], n, T, x, us, v, n_var, Y)


@njit
def jacobians_into(P, n, T, x, u, A, B):  # noqa: ANN001, ANN201
    """``A = df/dx`` (2n, 2n) and ``B = df/du`` (2n, n) of (3) at (x, u), in place (19)-(20)."""
    if P.ndim == 1:
        eddm.jacobians_into(P, T, x[0], x[1], x[2], x[3], u[0], u[1], A, B)
    else:
        chain_derivatives.jacobians(P[0], n, T, x, u, A, B)


@njit
def sens_into(P, n, T, x, us, v, d, Nu, Y, J, S):  # noqa: ANN001, ANN201
    """Outputs ``Y`` (N n,) along (11) for the torques ``us`` (N, n) and their exact sensitivity
    ``J = dY/dz`` (N n, n Nu) to the increments z, acting from sample d; ``S`` a (4 n Nu,) scratch."""
    if P.ndim == 1:
        eddm.sens_into(P, T, x, us, v, d, Nu, Y, J, S)
    else:
        chain_derivatives.rollout_sens(P[0], n, T, x, us, v, d, Nu, Y, J)
