"""geoloc.mapping: a scene's map and the geometric refinement of poses against it.

A map holds, for every ``K``-th training frame of a scene, its pose and its local features
(SIFT by default, ORB optionally) with each keypoint's 3D point in the scene's world, from
depth or from an imported COLMAP model's points. A query frame's prior pose (from any
method) picks the map frames near it; the query's features are matched with theirs and
PnP-RANSAC turns the 2D-3D matches into a pose, kept when enough inliers agree and it lies
within a gate around the prior.

Conventions: poses are camera-to-world SE3 (metres, OpenCV camera); every pose computation
goes through :mod:`geoloc.geometry`; images are RGB ``uint8``; features, intrinsics and
pixel thresholds are at the working size (shorter side 120 pixels by default). A map is plain
``.npy`` arrays with a ``manifest.json`` (:mod:`~geoloc.mapping.store`). docs/mapping.md is
the user's guide.

Which function to use:

- build a map: :meth:`SceneMap.build` (``geoloc map build``); :meth:`SceneMap.save`,
  :meth:`SceneMap.load`
- refine a frame: ``Refiner(map, RefineOptions()).refine(image, prior)`` ->
  :class:`FrameRefinement` (a frame at a time: causal, for streams); many frames:
  :func:`refine_frames`; their ``metrics.json`` block: :func:`refinement_summary`
- a sequence: the refined poses fused with the network's poses and VO edges in one pose
  graph, the frames left unrefined refined again from their fused poses, in passes:
  :func:`refine_and_fuse` (one graph: :func:`fuse_sequence`; :mod:`~geoloc.mapping.fusion`)
- the steps alone: :mod:`~geoloc.mapping.features`, :mod:`~geoloc.mapping.retrieval`,
  :mod:`~geoloc.mapping.matching`, :mod:`~geoloc.mapping.pnp`
"""

from geoloc.mapping.features import FEATURE_KINDS, FeatureOptions
from geoloc.mapping.fusion import (
    FusedSequence,
    FusionOptions,
    SequenceRefinement,
    fuse_sequence,
    refine_and_fuse,
)
from geoloc.mapping.matching import MatchOptions
from geoloc.mapping.pnp import PnPOptions, PnPResult, solve_pnp
from geoloc.mapping.refine import (
    REASONS,
    STAGES,
    FrameRefinement,
    RefineOptions,
    Refiner,
    refine_frames,
    refinement_summary,
)
from geoloc.mapping.retrieval import RetrievalOptions
from geoloc.mapping.store import MapError, SceneMap

__all__ = [
    "FEATURE_KINDS",
    "REASONS",
    "STAGES",
    "FeatureOptions",
    "FrameRefinement",
    "FusedSequence",
    "FusionOptions",
    "MapError",
    "MatchOptions",
    "PnPOptions",
    "PnPResult",
    "RefineOptions",
    "Refiner",
    "RetrievalOptions",
    "SceneMap",
    "SequenceRefinement",
    "fuse_sequence",
    "refine_and_fuse",
    "refine_frames",
    "refinement_summary",
    "solve_pnp",
]
