"""geoloc.data: datasets on disk, clips, image statistics and transforms.

Conventions: every loader returns :class:`Sequence` objects whose poses are camera-to-world
pypose SE3 (``[t, qx qy qz qw]``), converted at the file boundary (7-Scenes 4x4 matrices,
Cambridge's w-first world-to-camera NVM quaternions, RobotCar INS Euler angles, TUM
x-y-z-w lines); translations are normalized with the training split's statistics when
``scene.translation_stats`` is set, and ``scene.denormalize`` undoes it. Bad data raises
:class:`DatasetError` (a ``ValueError``) naming the file and the problem; no frame is ever
skipped silently. docs/datasets.md has the long form.

Which function to use:

- open a dataset: :func:`open_scene` (the names of :data:`DATASETS`: ``"7scenes"``,
  ``"cambridge"``, ``"robotcar"``, ``"tum"``)
- clips for training or evaluation: :class:`ClipDataset`; which clip predicts each test
  frame: :meth:`ClipDataset.eval_assignment`
- normalization statistics of the training split: :func:`compute_statistics`
- the image pipeline: :func:`make_transform`; over a batch of clips on the training device:
  :class:`BatchTransform`
- frames decoded and resized once (``geoloc prepare``): :func:`prepare_frames`, read back by
  :func:`open_frame_cache` as a :class:`FrameStore` for :class:`ClipDataset`; held in
  memory for one run instead (nothing written, nothing rounded): :func:`preload_frames`, and
  kept for the next runs of the process in a :class:`FramePool`
- validate and summarize a scene: :func:`inspect_scene`; RobotCar preprocessing:
  :func:`prepare_robotcar`
"""

from geoloc.data.clips import ClipDataset, eval_windows, train_starts
from geoloc.data.errors import DatasetError
from geoloc.data.framecache import FrameStore, open_frame_cache, prepare_frames
from geoloc.data.inspection import inspect_scene
from geoloc.data.memframes import FramePool, MemoryFrames, preload_frames
from geoloc.data.registry import DATASETS, open_scene
from geoloc.data.robotcar_prepare import prepare_robotcar
from geoloc.data.scene import Scene, isotropic_std
from geoloc.data.sequence import Sequence
from geoloc.data.statistics import ImageStatistics, compute_statistics
from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.data.transforms import BatchTransform, ClipTransform, make_transform

__all__ = [
    "DATASETS",
    "BatchTransform",
    "ClipDataset",
    "ClipTransform",
    "DatasetError",
    "FramePool",
    "FrameStore",
    "ImageStatistics",
    "MemoryFrames",
    "Scene",
    "Sequence",
    "SynthConfig",
    "compute_statistics",
    "eval_windows",
    "inspect_scene",
    "isotropic_std",
    "make_transform",
    "open_frame_cache",
    "open_scene",
    "preload_frames",
    "prepare_frames",
    "prepare_robotcar",
    "synthesize_scene",
    "train_starts",
]
