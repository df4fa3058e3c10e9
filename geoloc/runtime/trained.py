"""``TrainedModel``: a run folder or checkpoint opened, with everything its model needs.

Conventions: a run folder stands for its ``best.pt``, else its ``last.pt`` (a run trained
without validation has no ``best.pt``). Opening one checks, before anything is built, that the
checkpoint is a geoloc checkpoint of this format version (read with ``weights_only=True``),
that in a run folder it belongs to the same run as ``run.json`` and ``config.yaml`` (one
``run_id``), that its config and network can be built by this version of geoloc, and that it
holds what inference needs (image statistics when the model normalizes frames, the learnt loss
weights that test-time PGO takes). Each failure is a :class:`~geoloc.runtime.checkpoint.CheckpointError`
(or :class:`RunDirError`) naming the file. Config overrides (for example the ``pgo`` section
from the command line) are merged into the saved config here, once, before anything runs.

Which function to use: :meth:`TrainedModel.load`; :func:`find_checkpoint` for ``--run`` /
``--checkpoint`` pairs of the command line.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import pypose as pp
import torch
from torch import nn

from geoloc._version import __version__
from geoloc.data import ImageStatistics
from geoloc.runtime.checkpoint import CheckpointError, load_checkpoint, load_state
from geoloc.runtime.config import (
    Config,
    ConfigError,
    config_from_dict,
    config_run_id,
    merge_overrides,
    saved_config,
)
from geoloc.runtime.inputs import poses_to_world, stats_from_state, translation_from_checkpoint
from geoloc.runtime.network import model_from_config
from geoloc.runtime.predict import Weights, pgo_weights

__all__ = ["RunDirError", "TrainedModel", "check_run_identity", "find_checkpoint"]


class RunDirError(ValueError):
    """The run folder cannot be used (not a folder, not writable, already holds a run, holds
    another run's files, or does not fit the command that resumes it)."""


def check_run_identity(folder: Path, checkpoints: dict[str, str | None]) -> None:
    """``RunDirError`` unless ``run.json``, ``config.yaml`` and the ``checkpoints`` (file name
    to run id) in ``folder`` belong to one run; files without an id are not compared."""
    ids: dict[str, str] = {}
    info = folder / "run.json"
    if info.is_file():
        try:
            run_id = json.loads(info.read_text(encoding="utf-8")).get("run_id")
        except (ValueError, AttributeError) as err:
            raise RunDirError(f"{info}: not a run.json ({err})") from None
        if run_id is not None:
            ids["run.json"] = str(run_id)
    config = folder / "config.yaml"
    if config.is_file() and (run_id := config_run_id(config)) is not None:
        ids["config.yaml"] = run_id
    ids.update({name: rid for name, rid in checkpoints.items() if rid is not None})
    if len(set(ids.values())) > 1:
        detail = ", ".join(f"{name} belongs to run {rid}" for name, rid in ids.items())
        raise RunDirError(
            f"run folder {folder} mixes the files of different runs: {detail}; resume or "
            "evaluate a folder that holds one run (two runs may have written into it at once)"
        )


def _run_checkpoint(run: Path, flag: str) -> Path:
    for name in ("best.pt", "last.pt"):
        if (run / name).is_file():
            return run / name
    raise FileNotFoundError(f"{flag} {run}: a folder without best.pt or last.pt (not a run folder)")


def find_checkpoint(run: str | os.PathLike | None, checkpoint: str | os.PathLike | None) -> Path:
    """``checkpoint`` itself, or the run's ``best.pt`` (``last.pt`` when there is no best)."""
    if (run is None) == (checkpoint is None):
        raise ValueError("give a run folder (--run) or a checkpoint file (--checkpoint), not both")
    if checkpoint is not None:
        return Path(checkpoint)
    assert run is not None  # exactly one of the two is given
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f"--run {run}: no such run folder")
    return _run_checkpoint(run, "--run")


class TrainedModel:
    """A trained network with its config, statistics and PGO weights (see the module doc).

    ``network`` is in evaluation mode on the CPU; ``state`` is the checkpoint as read (its
    ``step``, ``loss`` weights and what the model was trained on).
    """

    def __init__(self, file: Path, state: dict[str, Any], config: Config) -> None:
        self.checkpoint = file
        self.state = state
        self.config = config
        where = self.where
        try:
            self.image_stats: ImageStatistics | None = stats_from_state(state.get("stats"))
        except TypeError as err:
            raise CheckpointError(f"{where}: image statistics of another format: {err}") from None
        if self.image_stats is None and config.data.normalization != "none":
            raise CheckpointError(
                f"{where}: holds no image statistics, but its model normalizes frames with them "
                f"(data.normalization: {config.data.normalization})"
            )
        try:
            network = model_from_config(config.model, "random")
        except (ValueError, TypeError) as err:
            raise CheckpointError(
                f"{where}: geoloc {__version__} cannot build its network: {err}"
            ) from None
        load_state(network, state["model"], "model", file)
        self.network: nn.Module = network.eval()
        self.pgo_weights: tuple[Weights | None, Weights | None] | None = None
        if config.model.name == "lsg":
            try:
                self.pgo_weights = pgo_weights(config, state["loss"])
            except (KeyError, TypeError) as err:
                raise CheckpointError(f"{where}: no learnt loss weight {err} for PGO") from None

    @classmethod
    def load(
        cls, path: str | os.PathLike, *, overrides: dict[str, Any] | None = None
    ) -> TrainedModel:
        """Open a run folder (``best.pt``, else ``last.pt``) or a checkpoint file.

        ``overrides``: config sections over the run's own (``{"pgo": {"alpha": 2.0}}``),
        validated as a config file's.
        """
        path = Path(path)
        if path.is_dir():
            file = _run_checkpoint(path, "--checkpoint")
        elif path.exists():
            file = path
        else:
            raise FileNotFoundError(f"--checkpoint {path}: no such file or run folder")
        state = load_checkpoint(file)
        check_run_identity(file.parent, {file.name: state.get("run_id")})
        where = f"checkpoint {file}"
        try:
            config = saved_config(state["config"], where)
        except ConfigError as err:
            raise CheckpointError(
                f"{where}: its config does not fit geoloc {__version__} (written by another "
                f"version?): {err}"
            ) from None
        if overrides:
            config = config_from_dict(merge_overrides(config.to_dict(), overrides), "overrides")
        return cls(file, state, config)

    @property
    def where(self) -> str:
        """How errors name the model: ``checkpoint PATH``."""
        return f"checkpoint {self.checkpoint}"

    @property
    def step(self) -> int:
        """The training step the checkpoint was written at."""
        return int(self.state["step"])

    @cached_property
    def translation_stats(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The ``(mean, std)`` float64 the run's translations were normalized with, or None.

        ``CheckpointError`` for a checkpoint too old to record it whose poses were normalized
        (evaluation on its own dataset does not need it: the scene knows).
        """
        stats = translation_from_checkpoint(self.state, self.config, self.where)
        return None if stats is None else (stats[0].double(), stats[1].double())

    def to_world(self, poses: pp.LieTensor) -> pp.LieTensor:
        """Network poses (translations normalized as in training) -> metres, float64, CPU."""
        return poses_to_world(poses, self.translation_stats)

    def trained_on(self) -> dict[str, Any]:
        """What the checkpoint says its model was trained on (``None`` where it is silent)."""
        stats = self.state.get("stats")
        sequences = self.state.get("train_sequences")
        return {
            "dataset": self.state.get("dataset"),
            "scene": self.state.get("scene"),
            "train_sequences": sequences,
            "image_statistics": None
            if stats is None
            else {"sequences": sequences, "frames": int(stats["frames"])},
            "translation_statistics": self.state.get("translation_stats"),
        }
