"""Learning-rate schedules as pure functions of the step, so a resumed run needs no state.

Which function to use: :func:`learning_rate` gives the rate for the step about to be taken;
the training loop sets it on every parameter group before each optimizer step.
"""

from __future__ import annotations

import math

from geoloc.runtime.config import OptimConfig

__all__ = ["learning_rate"]


def learning_rate(optim: OptimConfig, step: int, total_steps: int) -> float:
    """The rate of step ``step`` (0-based) of ``total_steps``.

    ``warmup_steps`` ramp linearly from ``lr / warmup_steps`` up to ``lr``; then "constant"
    keeps ``lr`` and "cosine" decays it to 0 at ``total_steps``.
    """
    if step < optim.warmup_steps:
        return optim.lr * (step + 1) / optim.warmup_steps
    if optim.schedule == "constant":
        return optim.lr
    span = max(total_steps - optim.warmup_steps, 1)
    done = min((step - optim.warmup_steps) / span, 1.0)
    return optim.lr * 0.5 * (1.0 + math.cos(math.pi * done))
