"""The constant state disturbance model (9)-(10): v(k) = x(k) - f(x(k-1), u(k-1))."""

from __future__ import annotations

from models.robot import EulerModel


class DisturbanceEstimator:
    """v(k) of (9), held constant over the horizon (10); zero at the first sample or when disabled.

    Parameters
    ----------
    model : the discrete prediction model (3).
    enabled : False sets v = 0 at every sample.
    smoothing : 0 (the paper's v(k)) or a first-order filter ``v_f(k) = s v_f(k-1) + (1 - s) v(k)``
        with ``0 <= s < 1`` (still offset-free for constant disturbances).
    """

    def __init__(self, model: EulerModel, enabled: bool = True, smoothing: float = 0.0) -> None:
        self.model = model
        self.enabled = enabled
        self.smoothing = float(smoothing)
        self._zero = (0.0,) * model.nx
        self._x_prev: tuple[float, ...] | None = None
        self._v = self._zero

    def reset(self) -> None:
        """Forget the previous state (v(0) = 0)."""
        self._x_prev = None
        self._v = self._zero

    def update(self, xs: tuple[float, ...], u_acted: tuple[float, ...]) -> tuple[float, ...]:
        """v(k) from the measured ``x(k)`` and the torque that acted over [k-1, k); remembers x(k)."""
        xp = self._x_prev
        self._x_prev = xs
        if xp is None or not self.enabled:
            return self._zero
        f = self.model.step_tuple(xp, u_acted)
        if len(f) == 4:
            v = (xs[0] - f[0], xs[1] - f[1], xs[2] - f[2], xs[3] - f[3])
        else:
            v = tuple([a - b for a, b in zip(xs, f, strict=True)])
        s = self.smoothing
        if s:
            v = tuple(s * old + (1.0 - s) * new for old, new in zip(self._v, v, strict=True))
            self._v = v
        return v
