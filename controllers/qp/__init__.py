"""Dense QPs for the MPC controllers: the shared definitions (``base``), the compiled kernels (``kernels``:
the Goldfarb-Idnani solver, the answer check, the polish's system) and the Python backends (``backends``)."""

from controllers.qp.backends import (
    DaqpDirect,
    GoldfarbIdnani,
    ProxsuiteDense,
    QpsolversBackend,
    make_backend,
    polish,
)
from controllers.qp.base import (
    DAQP,
    GOLDFARB_IDNANI,
    INTERIOR_MARGIN,
    PROXSUITE,
    QpSolution,
    QpSolveError,
    check_solver,
    installed_solvers,
)  # fmt: skip

__all__ = [
    "DAQP", "GOLDFARB_IDNANI", "INTERIOR_MARGIN", "PROXSUITE", "DaqpDirect", "GoldfarbIdnani", "ProxsuiteDense",
    "QpSolution", "QpSolveError", "QpsolversBackend", "check_solver", "installed_solvers", "make_backend",
    "polish",
]  # fmt: skip
