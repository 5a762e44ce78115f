"""Nonlinear MPC of rigid arms (§2): MPC-NO (7), MPC-NPLn (23), MPC-NPLa (24)/(31), delay model (32).

The pieces: ``config`` (MpcConfig), ``problem`` (the constant layout and one sample's problem),
``estimator`` (v(k) of (9)), ``history`` (torques for the delay), ``prediction`` (free trajectory,
linearisation, rollouts), ``dynamic_matrix`` ((21), (22), (29)), the optimisers ``npl`` and
``no``, ``fallback`` (the chain) and ``controller`` (the three controllers). ``compiled`` is the
same on the numba kernels of :mod:`models.fast` (``MpcConfig.kernel``): one kernel call per sample
for the EDDM arm, the Python optimisers as its fallback chain.
"""

from controllers.mpc.config import NPLA_GAINS, MpcConfig
from controllers.mpc.controller import MpcController, MpcNO, MpcNPLa, MpcNPLn
from controllers.mpc.dynamic_matrix import StepResponse, dynamic_matrix, step_response, step_response_recursive

__all__ = [
    "NPLA_GAINS",
    "MpcConfig",
    "MpcController",
    "MpcNO",
    "MpcNPLa",
    "MpcNPLn",
    "StepResponse",
    "dynamic_matrix",
    "step_response",
    "step_response_recursive",
]
