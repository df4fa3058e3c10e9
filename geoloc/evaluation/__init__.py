"""geoloc.evaluation: a trained model against ground truth, and any method's poses scored.

Conventions: translations are denormalized (``scene.denormalize``) before any error is
measured; errors are translation ``|t_pred - t_gt|`` metres and rotation
``2 arccos |<q_pred, q_gt>|`` degrees (:mod:`geoloc.evaluation.metrics`).

Which function to use:

- evaluate a run or checkpoint: :func:`evaluate` (``geoloc eval``) -> :class:`Evaluation`
  (metrics, predictions, errors); its figures and report are :mod:`geoloc.reporting`'s
- score any method's poses (TUM files, hloc pose lists) against ground truth with the same
  metrics: :func:`score` (``geoloc score``) -> :class:`Scoring`
- calibration of per-frame uncertainty: :mod:`geoloc.evaluation.calibration`
"""

from __future__ import annotations

from geoloc._lazy import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "evaluate": "geoloc.evaluation.evaluator",
        "Evaluation": "geoloc.evaluation.evaluator",
        "score": "geoloc.evaluation.scoring",
        "Scoring": "geoloc.evaluation.scoring",
    },
)
