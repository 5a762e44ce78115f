"""The EDDM two-link direct-drive arm: parameters, the paper's analytic model and the plants."""

from models.errors import EddmError
from models.eddm.params import GRAVITY, NOMINAL, P1, LumpedParams, with_payload

__all__ = ["GRAVITY", "NOMINAL", "P1", "EddmError", "LumpedParams", "with_payload"]
