"""Your own scene: a COLMAP model or a ``transforms.json`` capture as a scene geoloc reads.

An import writes the 7-Scenes layout (``seq-XX/frame-XXXXXX.color.png`` and ``.pose.txt``,
``TrainSplit.txt``, ``TestSplit.txt``, ``ValSplit.txt``) plus a ``scene.json`` that records the
source, the conversion and every option, so ``open_scene("7scenes", OUT, NAME)`` and every
command (``inspect``, ``train``, ``eval``, ``localize``, ``score``) take it unchanged.

Conventions: poses become camera-to-world with the OpenCV camera (x right, y down, z forward)
through :mod:`geoloc.geometry` (COLMAP's world-to-camera inverted; transforms.json's OpenGL
camera turned), optionally gravity-aligned and scaled to metres; without a scale the scene is
in "model units" and so is every error reported on it. Frames are grouped into sequences by
folder, name prefix or gaps in their numbering and split by sequence or by contiguous blocks
(:mod:`~geoloc.data.importing.grouping`). Nothing is dropped silently: unregistered images and
sequences too short for a clip are listed in ``scene.json`` and counted in the summary.

Which function to use:

- import: :func:`import_colmap`, :func:`import_transforms`, with :class:`ImportOptions`
- the capture alone (frames, poses, intrinsics): ``colmap.read_capture``,
  ``transforms.read_capture``; then :func:`build_scene`
- read back what an import recorded: :func:`translation_unit`, :func:`read_import_record`,
  :func:`source_names`, :func:`to_scene_frame`
"""

from geoloc.data.importing.build import (
    GRAVITY_CHOICES,
    Capture,
    ImportOptions,
    ImportResult,
    build_scene,
)
from geoloc.data.importing.colmap import import_colmap
from geoloc.data.importing.record import (
    MODEL_UNITS,
    read_import_record,
    source_names,
    to_scene_frame,
    translation_unit,
)
from geoloc.data.importing.transforms import import_transforms

__all__ = [
    "GRAVITY_CHOICES",
    "MODEL_UNITS",
    "Capture",
    "ImportOptions",
    "ImportResult",
    "build_scene",
    "import_colmap",
    "import_transforms",
    "read_import_record",
    "source_names",
    "to_scene_frame",
    "translation_unit",
]
