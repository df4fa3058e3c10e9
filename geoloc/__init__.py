"""geoloc: camera relocalization from image sequences.

``from geoloc import PoseGraph, Relocalizer, SeqRelocNet``. The layers, bottom to top:
``geometry`` (pose algebra, PoseGraph), ``io`` (atomic writes, TUM files), ``models``,
``data`` and ``reporting`` (figures and reports), ``engine``, ``localize`` (Relocalizer) and
``demo``, ``cli``.
Heavy submodules are imported on first use so that ``import geoloc.geometry`` stays light.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

from geoloc._openmp import bound_spin_waiting
from geoloc._version import __version__

bound_spin_waiting()  # before pypose imports torch (see geoloc/_openmp.py)

with warnings.catch_warnings():
    # pypose 0.9 calls the deprecated torch.jit.script at import time; users cannot act on it.
    warnings.filterwarnings("ignore", category=FutureWarning, module="torch.jit")
    import pypose  # noqa: F401

_LAZY = {
    "PoseGraph": "geoloc.geometry",
    "Relocalizer": "geoloc.localize",
    "SeqRelocNet": "geoloc.models",
}

__all__ = ["__version__", *sorted(_LAZY)]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'geoloc' has no attribute {name!r}")
