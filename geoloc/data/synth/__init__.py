"""Synthetic room-scale scenes in the 7-Scenes on-disk format, with the paper's hard cases.

Conventions: poses are camera-to-world, metres; camera frame x right, y down, z forward;
the files' world frame is x and z horizontal, y down, floor at y = 0 (the scene is built y up
and turned by ``FILE_FROM_SCENE`` when written, so level cameras have near-identity rotations,
as in 7-Scenes). Intrinsics are 7-Scenes' scaled to the
image width (``fx = fy = 585 W / 640``, ``cx = W / 2``, ``cy = H / 2``). Depth is z-depth
in millimetres (16-bit PNG, 65535 invalid). The same :class:`SynthConfig` (seed included)
gives bit-identical files.

The room has the hard cases the paper names, each with a switch and a strength:
texture-less surfaces, highly repetitive textures (bricks, stairs) and two look-alike
alcoves that render the same image from corresponding spots but are reached along
different paths (``scene.json`` lists the frames that look into one). Sequences are tours
of the room or, as many as asked for, look-alike walks that glance into the alcoves again
and again.

Which function to use:

- write a scene (what ``geoloc synth`` and ``geoloc demo`` call): :func:`synthesize_scene`
- its options: :class:`SynthConfig`; intrinsics: :func:`intrinsics_matrix`
- which frames look into a look-alike alcove (to score them apart): :func:`read_lookalike_frames`;
  which sequences are tours and which look-alike walks: :func:`read_sequence_plans`
- render single views (tests, notebooks): :func:`build_scene`, :class:`Renderer`,
  :func:`camera_path`
"""

from geoloc.data.synth.config import SynthConfig, intrinsics_matrix
from geoloc.data.synth.metadata import read_lookalike_frames, read_sequence_plans
from geoloc.data.synth.paths import camera_path
from geoloc.data.synth.render import Frame, Renderer
from geoloc.data.synth.scene import Room, build_scene
from geoloc.data.synth.writer import DEPTH_INVALID, format_pose, synthesize_scene

__all__ = [
    "DEPTH_INVALID",
    "Frame",
    "Renderer",
    "Room",
    "SynthConfig",
    "build_scene",
    "camera_path",
    "format_pose",
    "intrinsics_matrix",
    "read_lookalike_frames",
    "read_sequence_plans",
    "synthesize_scene",
]
