"""Pick the map frames to match a query against: those near its prior pose.

A map frame's distance to the prior combines the camera centres' distance ``d`` (metres) and
the angle ``a`` between their viewing directions (the cameras' ``+z`` axes, degrees):
``d / radius_m + a / angle_deg``. Frames looking more than ``max_angle_deg`` away are never
taken (they see other surfaces); of the rest the ``frames`` nearest are. With the prior's
uncertainty (``prior_scale = (sigma_t metres, sigma_r degrees)``), ``radius_m`` and
``angle_deg`` grow to ``2 sigma`` where that is larger, so that an uncertain prior looks
further.

Which function to use: :func:`nearest_frames`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloc.geometry import pose_to_matrix
from geoloc.mapping.store import SceneMap

__all__ = ["RetrievalOptions", "nearest_frames", "viewing_geometry"]


@dataclass(frozen=True)
class RetrievalOptions:
    """Which map frames a query is matched against (the module doc gives the distance).

    Attributes:
        frames: how many of the nearest map frames.
        radius_m, angle_deg: the units of distance and of viewing angle in the score.
        max_angle_deg: map frames looking further away than this are never taken.
    """

    frames: int = 5
    radius_m: float = 0.5
    angle_deg: float = 20.0
    max_angle_deg: float = 60.0


def viewing_geometry(scene_map: SceneMap) -> tuple[np.ndarray, np.ndarray]:
    """The map frames' camera centres ``(F, 3)`` and unit viewing directions ``(F, 3)``."""
    T = pose_to_matrix(scene_map.pose_tensor()).numpy()
    return T[:, :3, 3], T[:, :3, 2]


def nearest_frames(
    centres: np.ndarray,
    directions: np.ndarray,
    prior: np.ndarray,
    options: RetrievalOptions,
    prior_scale: tuple[float, float] | None = None,
) -> np.ndarray:
    """Indices of the map frames to match, nearest first; ``prior`` is its 4x4 camera-to-world."""
    radius, angle = options.radius_m, options.angle_deg
    if prior_scale is not None:
        radius = max(radius, 2.0 * float(prior_scale[0]))
        angle = max(angle, 2.0 * float(prior_scale[1]))
    d = np.linalg.norm(centres - prior[:3, 3], axis=1)
    cos = np.clip(directions @ prior[:3, 2], -1.0, 1.0)
    a = np.degrees(np.arccos(cos))
    score = d / radius + a / angle
    score[a > max(options.max_angle_deg, angle)] = np.inf
    k = min(options.frames, int(np.isfinite(score).sum()))
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    best = np.argpartition(score, k - 1)[:k]
    return best[np.argsort(score[best])]
