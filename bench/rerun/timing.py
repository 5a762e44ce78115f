"""The compute-time view's scale: warm-up samples set apart, the budget in range, log10 when needed.

A run's first controller steps can take far longer than the rest (first calls into the compiled
kernels and the solver, cold caches): on the EDDM a first step of 8 ms against a 14-150 us
signal. Those leading samples are the *warm-up*: drawn as grey markers and left out of the
scale, so the steady signal fills the view. When the budget Tc sits far above the signal the
view is drawn in log10 [us] (Rerun 0.41 has no log axis, so the drawn values are log10 of the
time; the recorded ``timing/compute_us`` keeps the measured values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WARMUP_MAX = 5
"""At most this many leading samples are warm-up."""
WARMUP_FACTOR = 5.0
"""A leading sample is warm-up when it takes more than this many times the run's median."""
LOG_RATIO = 20.0
"""Log scale when the top of the scale (signal or budget) exceeds this many times the median."""
FLOOR_US = 0.1  # [us] the smallest time drawn on the log scale (a zero would be -inf)
LOG_PAD = 0.12  # [decades] margin above and below the data on the log scale
LINEAR_PAD = 0.08  # fraction of the top added above it on the linear scale


def warmup_samples(compute_us: np.ndarray) -> int:
    """How many leading samples are warm-up: up to :data:`WARMUP_MAX`, each above
    :data:`WARMUP_FACTOR` times the median of the whole run (a sample that is not ends the warm-up)."""
    us = np.asarray(compute_us, dtype=float)
    if len(us) < 2 * WARMUP_MAX:
        return 0
    limit = WARMUP_FACTOR * float(np.median(us))
    count = 0
    while count < WARMUP_MAX and us[count] > limit:
        count += 1
    return count


def _us_text(us: float) -> str:
    """'150 us', '5 ms' (three significant digits)."""
    return f"{us / 1000:.3g} ms" if us >= 1000 else f"{us:.3g} us"


@dataclass(frozen=True)
class ComputeScale:
    """How the compute-time view draws a run's compute times [us] against its budget."""

    warmup: int
    """Leading warm-up samples: grey markers, not in the scale."""
    log: bool
    """Values drawn as log10 of the time in us."""
    range: tuple[float, float]
    """The view's y range in drawn units (us, or log10 us): the steady samples and the budget."""
    budget_us: float
    """The budget Tc [us]."""
    warmup_max_us: float = math.nan
    """The longest warm-up sample [us] (NaN without warm-up)."""
    median_us: float = math.nan
    """The steady samples' median [us]."""

    def drawn(self, us: np.ndarray) -> np.ndarray:
        """Times [us] in the view's units: the same, or log10 (floored at :data:`FLOOR_US`)."""
        us = np.asarray(us, dtype=float)
        return np.log10(np.maximum(us, FLOOR_US)) if self.log else us

    def title(self) -> str:
        """The view's title, about 80 characters (the view shares its row): scale, budget, warm-up.

        On the log scale it names two decades of the axis ('2 = 100 us, 3 = 1 ms'), the first the
        one at or below the median if it is on the axis; the warm-up is its longest sample, 'off
        scale' when above the view.
        """
        if self.log:
            lo, hi = self.range
            first = math.floor(math.log10(self.median_us)) if self.median_us > 0 else math.ceil(lo)
            first = max(min(first, math.floor(hi) - 1), math.ceil(lo))
            marks = ", ".join(f"{d} = {_us_text(10.0**d)}" for d in (first, first + 1))
            head = f"compute [log10 us: {marks}]"
        else:
            head = "compute per step [us]"
        text = f"{head}; budget {_us_text(self.budget_us)}"
        if self.warmup:
            off = self.drawn(np.array([self.warmup_max_us]))[0] > self.range[1]
            text += f"; warm-up {_us_text(self.warmup_max_us)}" + (" off scale" if off else "")
        return text


def compute_scale(compute_us: np.ndarray, budget_us: float) -> ComputeScale:
    """The scale of a run's compute-time view from its compute times [us], (n,), and budget [us]."""
    us = np.asarray(compute_us, dtype=float)
    us = us[np.isfinite(us)]
    w = warmup_samples(us)
    steady = us[w:]
    warm_max = float(us[:w].max()) if w else math.nan
    if not len(steady):
        return ComputeScale(0, False, (0.0, budget_us * (1 + LINEAR_PAD)), budget_us)
    top = max(float(steady.max()), budget_us)
    median = float(np.median(steady))
    if top / max(median, FLOOR_US) > LOG_RATIO:
        lo = math.log10(max(float(steady.min()), FLOOR_US)) - LOG_PAD
        hi = math.log10(top) + LOG_PAD
        return ComputeScale(w, True, (lo, hi), budget_us, warm_max, median)
    return ComputeScale(w, False, (0.0, top * (1 + LINEAR_PAD)), budget_us, warm_max, median)
