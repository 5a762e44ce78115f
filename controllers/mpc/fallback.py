"""The fallback chain: optimisers tried in order, the first finite answer wins, the last resort holds u(k-1)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from controllers.mpc.problem import Solution, StepProblem

Stage = tuple[str, Callable[[StepProblem], Solution]]
"""A named optimiser over one sample's problem."""


class FallbackChain:
    """Run ``stages`` in order on a problem; a failing or non-finite stage hands over to the next.

    Parameters
    ----------
    stages : (label, solve(problem) -> Solution) pairs, e.g. [('mpc-no', ...), ('mpc-npln', ...)].
    """

    def __init__(self, stages: Sequence[Stage]) -> None:
        self.stages = tuple(stages)

    def __call__(
        self, prob: StepProblem, start: int = 0, failures: list[str] | None = None
    ) -> tuple[Solution, str | None, bool]:
        """-> (answer, fallback/note text or None, whether a later stage or the hold answered).

        ``start`` > 0 resumes the chain after stages that already failed elsewhere (the compiled
        path's fused optimisers), ``failures`` holding their texts.
        """
        failures = [] if failures is None else list(failures)
        for i in range(start, len(self.stages)):
            label, solve = self.stages[i]
            try:
                res = solve(prob)
                if math.isfinite(sum(res.u)):
                    if res.note is not None:
                        failures.append(res.note)
                    if failures:
                        return res, f"{label}: " + "; ".join(failures), i > 0
                    return res, None, False
                failures.append(f"{label} returned a non-finite torque")
            except Exception as exc:  # any solver failure must fall back, never stop the loop
                failures.append(f"{label} failed ({type(exc).__name__}: {exc})")
        res = Solution(prob.up, None, None, "hold", 0, (), math.nan)
        return res, "hold u(k-1): " + "; ".join(failures), True
