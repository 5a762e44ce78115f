"""CTC-PID (40) and CTC-PID2dof (§3.3): ``config`` (settings, triple-pole tuning), ``kernels`` (the law and
the prefilter, the only implementation) and ``controller`` (the two controllers)."""

from controllers.ctc.config import CtcPid2dofConfig, CtcPidConfig, triple_pole_gains
from controllers.ctc.controller import CtcPid, CtcPid2dof

__all__ = ["CtcPid", "CtcPid2dof", "CtcPid2dofConfig", "CtcPidConfig", "triple_pole_gains"]
