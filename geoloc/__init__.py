"""geoloc: camera relocalization from image sequences.

``from geoloc import PoseGraph, Relocalizer, SeqRelocNet``. The layers, bottom to top:
``geometry`` (pose algebra, PoseGraph), ``io`` (atomic writes, TUM files), ``models``,
``data`` and ``reporting`` (figures and reports), ``runtime`` (a trained model in use),
``training``, ``evaluation``, ``localize`` (Relocalizer), ``paper`` (reproduction, the demo),
``cli``. Heavy submodules are imported on first use: ``import geoloc`` loads no torch and
changes nothing in the process (the ``geoloc`` command tunes OpenMP: :mod:`geoloc.openmp`).
"""

from __future__ import annotations

import warnings

from geoloc._lazy import lazy_exports
from geoloc._version import __version__

# pypose 0.9 calls the deprecated torch.jit.script when it is imported; users cannot act on it.
# Only that one message is hidden; importing geoloc loads neither torch nor pypose.
warnings.filterwarnings(
    "ignore",
    message=r"`torch\.jit\.script` is deprecated",
    category=FutureWarning,
    module=r"torch\.jit",
)

_all, __getattr__ = lazy_exports(
    __name__,
    {
        "PoseGraph": "geoloc.geometry",
        "Relocalizer": "geoloc.localize",
        "SeqRelocNet": "geoloc.models",
    },
)
__all__ = ["__version__", *_all]
