"""What every QP backend shares: the backends' names, the answer record, the error, the installed solvers.

Every backend solves

    min_x  1/2 x' H x + g' x   s.t.   l <= C x <= u,   lb <= x <= ub

with infinite bounds allowed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.errors import ConfigError

PROXSUITE = "proxsuite"
"""The name of the built-in proxsuite dense backend (distinct from qpsolvers' 'proxqp')."""
DAQP = "daqp"
"""DAQP called directly (its Python module), not through qpsolvers: the same solver, less overhead."""
GOLDFARB_IDNANI = "goldfarb-idnani"
"""The compiled dual active-set solver of :mod:`controllers.qp.kernels` (needs numba; exact on its active set)."""
INTERIOR_MARGIN = 1e-8
"""The MPC kernels take the unconstrained minimiser as the QP's answer, without calling a Python backend,
when it misses every finite bound b by more than INTERIOR_MARGIN (1 + |b|)."""


def installed_solvers() -> tuple[str, ...]:
    """Names accepted as ``MpcConfig.solver``: 'proxsuite', 'goldfarb-idnani' (with numba), plus qpsolvers'
    solvers.

    'daqp' (when installed) is called directly, not through qpsolvers.
    """
    from models.fast import AVAILABLE

    own = (PROXSUITE, GOLDFARB_IDNANI) if AVAILABLE else (PROXSUITE,)
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - qpsolvers is a declared dependency
        return own
    return (*own, *sorted(qpsolvers.available_solvers))


def check_solver(name: str) -> None:
    """Raise a ConfigError naming ``solver`` unless ``name`` is an installed backend.

    The built-in backends are accepted without importing qpsolvers (and scipy, about 0.2 s in every
    fresh process): proxsuite is a declared dependency, goldfarb-idnani needs numba.
    """
    if name == PROXSUITE:
        return
    if name == GOLDFARB_IDNANI:
        from models.fast import AVAILABLE

        if AVAILABLE:
            return
    names = installed_solvers()
    if not isinstance(name, str) or name not in names:
        raise ConfigError(f"solver: {name!r} is not an installed QP solver; installed: {', '.join(names)}")


class QpSolveError(RuntimeError):
    """A QP backend did not return a finite solution (the message says why)."""


@dataclass(slots=True)
class QpSolution:
    """A QP backend's answer."""

    x: np.ndarray
    """Primal solution in the original (unscaled) variables, (n,)."""
    status: str
    """Backend status, e.g. 'PROXQP_SOLVED' or 'found'."""
    iterations: int
    """Backend iterations (0 when the backend does not report them)."""
    note: str | None = None
    """What a backend had to do beyond its normal solve (a retry, another solver), or None."""
