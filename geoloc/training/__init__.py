"""geoloc.training: the paper's losses and the training loop, checkpoints, resume, DDP.

Conventions: every loss is a sum of :class:`geoloc.geometry.PoseDistance` terms (paper eqs.
(3), (5)-(8)) over camera-to-world SE3 poses; a run writes into its own run folder, locked
while it runs (:mod:`geoloc.training.rundir`, :mod:`geoloc.training.runlock`).

Which function to use:

- train a model: :func:`train` (``geoloc train``) -> :class:`RunResult`
- the losses alone: :func:`build_loss`
"""

from __future__ import annotations

from geoloc._lazy import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "train": "geoloc.training.loop",
        "RunResult": "geoloc.training.loop",
        "NonFiniteLossError": "geoloc.training.loop",
        "build_loss": "geoloc.training.losses",
    },
)
