"""geoloc.localize: where a camera is, from new frames and a trained model (no ground truth).

``from geoloc import Relocalizer``. Conventions: poses are SE3 ``[tx, ty, tz, qx, qy, qz, qw]``
float64, camera-to-world, metres, in the world frame of the scene the model was trained on.
Offline, a whole sequence at once, gives ``geoloc eval``'s poses; a stream gives each frame's
pose from that frame and earlier ones only (:mod:`geoloc.localize.stream` states exactly what
each equals).

Which to use:

- load a run folder or checkpoint: :meth:`Relocalizer.from_checkpoint`
- a whole sequence: :meth:`Relocalizer.localize` -> :class:`Trajectory` (:meth:`Trajectory.write`)
- frame by frame: :meth:`Relocalizer.stream` -> :class:`StreamSession`, ``push(frame, stamp)``
  -> :class:`FramePose`; :class:`TrajectoryWriter` writes such frames as they come
- image folders, videos, cameras and stamps files: :mod:`geoloc.localize.frames`
- the ``geoloc localize`` command: :func:`localize_to_folder`
"""

from __future__ import annotations

from geoloc.localize.command import localize_to_folder
from geoloc.localize.relocalizer import Frame, Relocalizer
from geoloc.localize.stream import MODES, StreamSession
from geoloc.localize.trajectory import FramePose, Trajectory, TrajectoryWriter

__all__ = [
    "MODES",
    "Frame",
    "FramePose",
    "Relocalizer",
    "StreamSession",
    "Trajectory",
    "TrajectoryWriter",
    "localize_to_folder",
]
