"""Nonlinear MPC of rigid arms (§2): MPC-NO (7), MPC-NPLn (23), MPC-NPLa (24)/(31), delay model (32).

Python: ``config`` (MpcConfig), ``problem`` (the constant problem and one sample's data),
``controller`` (the three controllers) and ``engine`` (their step: one kernel call per sample).
Kernels, the only implementation of the mathematics: ``workspace`` (their packed arrays),
``prediction`` (v(k), reference, free trajectory, linearisation, dynamic matrix, rollouts),
``cost`` (the cost (7), its Hessian and gradient, soft limits, active set), ``optimisers``
(NPLa, NPLn, the SQP of NO) and ``sample`` (one sample with its chain of fallbacks).
"""

from controllers.mpc.config import NPLA_GAINS, MpcConfig
from controllers.mpc.controller import MpcController, MpcNO, MpcNPLa, MpcNPLn

__all__ = ["NPLA_GAINS", "MpcConfig", "MpcController", "MpcNO", "MpcNPLa", "MpcNPLn"]
