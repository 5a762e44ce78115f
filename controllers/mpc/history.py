"""The torque history of an MPC with a computational delay of d samples (ASSUMPTIONS.md §4)."""

from __future__ import annotations

from collections.abc import Sequence


class TorqueHistory:
    """The d + 1 torques the prediction needs, oldest first.

    Row 0 acted over [k-1, k) (it enters v(k)); rows 1..d are committed for [k, k+d); the last row
    is u(k-1), the last computed torque (the reference of the increments). For d = 0 the one row
    is both.

    Parameters
    ----------
    d : delay [samples] >= 0.
    u_max : torque limits [N m] (n,), to clip the initial torque.
    """

    def __init__(self, d: int, u_max: Sequence[float]) -> None:
        self.d = d
        self.u_max = tuple(float(v) for v in u_max)
        self.rows: list[tuple[float, ...]] = []

    def reset(self, u_prev: Sequence[float] | None) -> None:
        """Fill the history with ``u_prev`` clipped to the limits (zero when None)."""
        if u_prev is None:
            u = (0.0,) * len(self.u_max)
        else:
            u = tuple(min(max(float(a), -m), m) for a, m in zip(u_prev, self.u_max, strict=True))
        self.rows = [u] * (self.d + 1)

    @property
    def acted(self) -> tuple[float, ...]:
        """The torque that acted over [k-1, k) [N m]."""
        return self.rows[0]

    @property
    def last(self) -> tuple[float, ...]:
        """u(k-1), the last computed torque [N m]."""
        return self.rows[-1]

    def push(self, u: tuple[float, ...]) -> None:
        """Record the torque computed at this sample; the oldest row drops out.

        A new list: the sample's problem keeps the history it was computed with (StepProblem.committed).
        """
        self.rows = self.rows[1:] + [u]
