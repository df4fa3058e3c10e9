"""What a training run reports as it goes: the progress line, the CSV logs and ``run.json``.

Conventions: rank 0 writes; every process takes part in the averages a log row holds. The logs
of a resumed run are first cut back to its checkpoint's step (rows a killed run wrote after its
last checkpoint), so that each step appears once. ``run.json`` keeps what the run started with;
each resume appends its step and session (git revision, command, processes, device) under
``resumed``.

Which function to use: :func:`open_log_files` (rank 0), then :class:`TrainLog`
(:meth:`~TrainLog.count`, :meth:`~TrainLog.step`, :meth:`~TrainLog.validation`);
:func:`write_run_info`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch import nn

from geoloc.io import write_json
from geoloc.training.distributed import Dist
from geoloc.training.losses import loss_weights
from geoloc.training.rundir import ScalarLog
from geoloc.training.state import TrainState
from geoloc.training.step import StepOutput

__all__ = ["LogFiles", "Progress", "TrainLog", "open_log_files", "write_run_info"]


class Progress:
    """One stderr line per log step: step, epoch, loss, frames per second."""

    def __init__(self, total: int | None, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.tty = enabled and sys.stderr.isatty()

    def show(self, step: int, epoch: int, loss: float, fps: float) -> None:
        if not self.enabled:
            return
        of = f"/{self.total}" if self.total else ""
        line = f"step {step}{of}  epoch {epoch}  loss {loss:.4f}  {fps:.1f} frames/s"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


@dataclass
class LogFiles:
    """``train_log.csv`` (plus TensorBoard) and ``val_log.csv`` of a run folder."""

    train: ScalarLog
    val: ScalarLog


def open_log_files(out: Path, step: int) -> LogFiles:
    """The logs in ``out``, without the rows after ``step`` (0 for a new run)."""
    files = LogFiles(
        ScalarLog(out / "train_log.csv", out / "tensorboard"), ScalarLog(out / "val_log.csv")
    )
    files.train.truncate_after(step)
    files.val.truncate_after(step)
    return files


class TrainLog:
    """The progress line and log rows of a run; ``files`` is ``None`` except on rank 0."""

    def __init__(self, files: LogFiles | None, progress: Progress, dist: Dist) -> None:
        self.files, self.progress, self.dist = files, progress, dist
        self._tick, self._frames = time.perf_counter(), 0

    def count(self, frames: int) -> None:
        """Frames trained on since the last row (for its frames per second)."""
        self._frames += frames

    def step(self, state: TrainState, out: StepOutput, loss: nn.Module) -> None:
        """A progress line and a ``train_log.csv`` row; every process must call it."""
        now = time.perf_counter()
        fps = self._frames / max(now - self._tick, 1e-9)
        self._tick, self._frames = now, 0
        self.progress.show(state.step, state.epoch, out.loss, fps)
        part_means = {k: float(self.dist.mean(v)) for k, v in out.parts.items()}
        if self.files is None:
            return
        row = {"step": state.step, "epoch": state.epoch, "loss": out.loss, "frames_per_s": fps}
        row["lr"] = out.lr
        row.update(part_means)
        for name, w in loss_weights(loss).items():
            row[f"{name}.beta"], row[f"{name}.gamma"] = w["beta"], w["gamma"]
        self.files.train.log(row)

    def validation(self, state: TrainState, summary: dict[str, Any]) -> None:
        """A ``val_log.csv`` row of the summary's numbers (rank 0)."""
        if self.files is None:
            return
        numbers = {k: v for k, v in summary.items() if isinstance(v, int | float)}
        self.files.val.log({"step": state.step, "epoch": state.epoch, **numbers})

    def close(self) -> None:
        self.progress.close()
        if self.files is not None:
            self.files.train.close()
            self.files.val.close()


def write_run_info(
    path: Path, start: dict[str, Any], session: dict[str, Any], resumed_at: int | None
) -> None:
    """``run.json``: ``start`` and ``session`` for a new run; a resume at step ``resumed_at``
    appends ``session`` under ``resumed`` (a missing file is written anew)."""
    if resumed_at is not None and path.is_file():
        info = json.loads(path.read_text())
        if "run_id" in start:  # a run started by an older version has none yet
            info.setdefault("run_id", start["run_id"])
        info.setdefault("resumed", []).append({"step": resumed_at, **session})
    else:
        info = {**start, **session}
    write_json(path, info)
