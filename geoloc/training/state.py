"""Where a training run stands (:class:`TrainState`): the part of a checkpoint that is not weights.

Conventions: ``step`` counts the optimizer steps taken; ``(epoch, batch)`` is the sampler
position, the next batch of that epoch to train on; ``best`` is the best validation so far
(``{"metric", "value", "step"}``, lower is better) or ``None``. A run is done after
``train.max_steps`` steps when that is set, else after ``train.epochs`` epochs.

Which function to use: :meth:`TrainState.from_checkpoint` / :meth:`TrainState.to_checkpoint`
(the ``step``, ``epoch``, ``batch`` and ``best`` entries of a checkpoint,
:mod:`geoloc.runtime.checkpoint`), :meth:`TrainState.done`, :meth:`TrainState.advance`,
:meth:`TrainState.record_validation`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geoloc.runtime.config import TrainConfig

__all__ = ["TrainState"]


@dataclass
class TrainState:
    """Step, sampler position and best validation of a run; changed in place as it trains."""

    step: int = 0
    epoch: int = 0
    batch: int = 0
    best: dict[str, Any] | None = None
    # The checkpoint holding this state as of its last save or restore, for error messages;
    # where the state lives, not part of it: never saved, not compared.
    last_good: Path | None = field(default=None, compare=False)

    @classmethod
    def from_checkpoint(cls, ckpt: dict[str, Any], path: Path) -> TrainState:
        """The state saved in ``ckpt``, read from ``path``."""
        return cls(
            step=ckpt["step"],
            epoch=ckpt["epoch"],
            batch=ckpt["batch"],
            best=ckpt["best"],
            last_good=path,
        )

    def to_checkpoint(self) -> dict[str, Any]:
        """The checkpoint entries :meth:`from_checkpoint` reads back."""
        return {"step": self.step, "epoch": self.epoch, "batch": self.batch, "best": self.best}

    def done(self, t: TrainConfig) -> bool:
        """Whether training is over: the one stop condition of the loop."""
        if t.max_steps is not None:
            return self.step >= t.max_steps
        return self.epoch >= t.epochs

    def advance(self, steps_per_epoch: int) -> None:
        """Count one optimizer step; after the epoch's last batch, move to the next epoch."""
        self.step += 1
        self.batch += 1
        if self.batch == steps_per_epoch:
            self.epoch, self.batch = self.epoch + 1, 0

    def at_epoch_start(self) -> bool:
        """Whether the next batch opens an epoch (after a step: the step ended one)."""
        return self.batch == 0

    def record_validation(self, metric: str, value: float) -> bool:
        """Keep ``value`` of ``metric`` at this step as the best if it is lower; whether it was.

        A NaN never replaces a best value (the first validation sets it, whatever it is).
        """
        improved = self.best is None or value < self.best["value"]
        if improved:
            self.best = {"metric": metric, "value": value, "step": self.step}
        return improved
