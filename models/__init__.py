"""The EDDM two-link direct-drive arm: parameters, the paper's analytic model and the plants."""

from models.eddm.params import GRAVITY, NOMINAL, P1, LumpedParams, with_payload
from models.errors import EddmError

__all__ = ["GRAVITY", "NOMINAL", "P1", "EddmError", "LumpedParams", "with_payload"]
