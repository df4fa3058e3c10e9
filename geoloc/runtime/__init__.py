"""geoloc.runtime: a trained model in use.

A run folder (or a checkpoint file) holds everything needed to use its model: the config,
the network's weights, the image statistics, the translation normalization and the learnt
weights of test-time PGO (eq. 4). :class:`TrainedModel` is the one way to open it; training,
evaluation, the Relocalizer and the benchmarks all go through it.

Conventions: poses are camera-to-world SE3 throughout; network poses have their translations
normalized as in training until :meth:`TrainedModel.to_world` (or ``scene.denormalize``) maps
them to metres.

Which function to use:

- open a run or checkpoint: :meth:`TrainedModel.load` (a run folder's ``best.pt``, else
  ``last.pt``) -> :class:`TrainedModel`
- configs: :func:`load_config` (a YAML file over the defaults) -> :class:`Config`
- a network's predictions on clips: :func:`geoloc.runtime.predict.predict_clips`; test-time
  PGO per clip: :func:`geoloc.runtime.predict.refine_with_pgo`; over whole sequences:
  :mod:`geoloc.runtime.sequence_pgo`
"""

from __future__ import annotations

from geoloc._lazy import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "TrainedModel": "geoloc.runtime.trained",
        "find_checkpoint": "geoloc.runtime.trained",
        "load_config": "geoloc.runtime.config",
        "Config": "geoloc.runtime.config",
        "ConfigError": "geoloc.runtime.config",
        "CheckpointError": "geoloc.runtime.checkpoint",
    },
)
