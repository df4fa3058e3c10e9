"""geoloc.engine: losses, the training loop, evaluation (with test-time PGO), metrics.

Conventions: poses are camera-to-world SE3 throughout; every loss is a sum of
:class:`geoloc.geometry.PoseDistance` terms (paper eqs. (3), (5)-(8)); translations are
denormalized (``scene.denormalize``) before any error is measured; errors are translation
``|t_pred - t_gt|`` metres and rotation ``2 arccos |<q_pred, q_gt>|`` degrees.

Which function to use:

- train a model: :func:`train` (``geoloc train``) -> :class:`RunResult`
- evaluate a run or checkpoint: :func:`evaluate` (``geoloc eval``) -> :class:`Evaluation`
  (metrics, predictions, errors); its figures and report are :mod:`geoloc.reporting`'s
- score any method's poses (TUM files, hloc pose lists) against ground truth with the same
  metrics: :func:`score` (``geoloc score``) -> :class:`Scoring`
- the losses alone: :func:`build_loss`; configs: :func:`load_config`
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "train": "geoloc.engine.training",
    "RunResult": "geoloc.engine.training",
    "NonFiniteLossError": "geoloc.engine.training",
    "evaluate": "geoloc.engine.evaluation",
    "Evaluation": "geoloc.engine.evaluation",
    "score": "geoloc.engine.scoring",
    "Scoring": "geoloc.engine.scoring",
    "build_loss": "geoloc.engine.losses",
    "load_config": "geoloc.engine.config",
    "Config": "geoloc.engine.config",
    "ConfigError": "geoloc.engine.config",
    "CheckpointError": "geoloc.engine.checkpoint",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    # Lazy, so that importing one engine module does not import torch's data stack and models.
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'geoloc.engine' has no attribute {name!r}")
