"""Refine a prior pose (from any method) against a scene map; one frame at a time, so causal.

For one query image and its prior camera-to-world pose:

1. **features**: the image at the map's working size (its shorter side
   ``map.features.shorter_side``), keypoints and descriptors as the map's;
2. **retrieval**: the map frames nearest the prior in position and viewing direction
   (:mod:`~geoloc.mapping.retrieval`; the prior's uncertainty widens the search);
3. **matching**: the query against each retrieved frame (ratio test, mutual check), pooled
   into 2D-3D correspondences (:mod:`~geoloc.mapping.matching`);
4. **pnp**: PnP-RANSAC, an LM fit on the inliers, inliers recounted with the fitted pose
   (:mod:`~geoloc.mapping.pnp`);
5. **acceptance**, in this order: fewer than ``min_matches`` correspondences is
   ``"too few matches"``; no pose, fewer than ``min_inliers`` inliers or an inlier ratio below
   ``min_inlier_ratio`` is ``"too few inliers"``; a pose more than ``gate_m`` metres or
   ``gate_deg`` degrees from the prior (widened to ``3 sigma`` with the prior's uncertainty)
   is ``"outside the gate"``. A frame that fails keeps its prior pose and says why.

The query's intrinsics are the map's, scaled to the query's working size: the queries come
from the camera the map was built with (any resolution of the same aspect).

Which function to use: :class:`Refiner` (``Refiner(map).refine(image, prior)``) ->
:class:`FrameRefinement`; :func:`refine_frames` for many frames;
:func:`refinement_summary` for the ``refinement`` block of ``metrics.json``;
:meth:`FrameRefinement.record` for a ``frames.jsonl`` line's fields.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pypose as pp
import torch

from geoloc.data.images import read_image
from geoloc.geometry import pose_errors
from geoloc.mapping.build import scaled_intrinsics
from geoloc.mapping.features import extract, resize_to_working
from geoloc.mapping.matching import MatchOptions, match_frame
from geoloc.mapping.pnp import PnPOptions, solve_pnp
from geoloc.mapping.retrieval import RetrievalOptions, nearest_frames, viewing_geometry
from geoloc.mapping.store import SceneMap

__all__ = [
    "REASONS",
    "STAGES",
    "FrameRefinement",
    "RefineOptions",
    "Refiner",
    "refine_frames",
    "refinement_summary",
]

Reason = Literal["too few matches", "too few inliers", "outside the gate"]
REASONS: tuple[str, ...] = ("too few matches", "too few inliers", "outside the gate")
STAGES = ("features", "retrieval", "matching", "pnp")


@dataclass(frozen=True)
class RefineOptions:
    """Every knob of refinement (the defaults were chosen on the demo scene; docs/mapping.md)."""

    retrieval: RetrievalOptions = field(default_factory=RetrievalOptions)
    matching: MatchOptions = field(default_factory=MatchOptions)
    pnp: PnPOptions = field(default_factory=PnPOptions)
    min_matches: int = 12
    min_inliers: int = 12
    min_inlier_ratio: float = 0.2
    gate_m: float = 0.75
    gate_deg: float = 30.0


@dataclass(frozen=True)
class FrameRefinement:
    """One frame's outcome: ``pose`` is the refined pose, or the prior when ``refined`` is False."""

    pose: pp.LieTensor
    prior: pp.LieTensor
    refined: bool
    reason: Reason | None
    matches: int
    inliers: int
    inlier_ratio: float
    reprojection_px: float
    map_frames: tuple[int, ...]
    ms: dict[str, float]

    def record(self) -> dict[str, Any]:
        """The fields a ``frames.jsonl`` line gets (JSON values)."""

        def num(x: float) -> float | None:
            return None if not np.isfinite(x) else round(float(x), 4)

        return {
            "refined": self.refined,
            "reason": self.reason,
            "inliers": self.inliers,
            "matches": self.matches,
            "inlier_ratio": num(self.inlier_ratio),
            "reprojection_px": num(self.reprojection_px),
        }


class Refiner:
    """Refines poses against ``scene_map``; holds no state between frames (safe for streams)."""

    def __init__(self, scene_map: SceneMap, options: RefineOptions | None = None) -> None:
        self.map = scene_map
        self.options = options or RefineOptions()
        self._centres, self._directions = viewing_geometry(scene_map)
        self._K: dict[tuple[int, int], np.ndarray] = {}

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """``K`` at the working size of a ``width x height`` query image."""
        key = (width, height)
        if key not in self._K:
            mw, mh = self.map.image_size
            if abs(width / height - mw / mh) > 0.01:
                raise ValueError(
                    f"query image {width}x{height}: not of the map's aspect ({mw}x{mh}); the "
                    "queries must come from the camera the map was built with"
                )
            side = self.map.features.shorter_side
            s = side / min(width, height)
            self._K[key] = scaled_intrinsics(
                self.map.intrinsics, (mw, mh), (max(1, round(width * s)), max(1, round(height * s)))
            )
        return self._K[key]

    def refine(
        self,
        image: np.ndarray,
        prior: pp.LieTensor,
        prior_scale: tuple[float, float] | None = None,
    ) -> FrameRefinement:
        """Refine ``prior`` (SE3, one camera-to-world pose) for the RGB ``uint8`` ``image``.

        ``prior_scale``: the prior's uncertainty ``(sigma_t metres, sigma_r degrees)``, if known.
        """
        o, m = self.options, self.map
        prior = pp.SE3(prior.tensor().detach().to(torch.float64).reshape(7))
        ms: dict[str, float] = {}
        t0 = time.perf_counter()
        grey = resize_to_working(image, m.features.shorter_side)
        K = self.intrinsics(image.shape[1], image.shape[0])
        f = extract(grey, m.features)
        t1 = time.perf_counter()
        ms["features"] = (t1 - t0) * 1e3
        frames = nearest_frames(
            self._centres,
            self._directions,
            prior,
            o.retrieval,
            prior_scale,
        )
        t2 = time.perf_counter()
        ms["retrieval"] = (t2 - t1) * 1e3
        qi_all, row_all = [], []
        for j in frames:
            rows = m.frame(int(j))
            qi, ri = match_frame(f.descriptors, m.descriptors[rows], m.features.norm, o.matching)
            qi_all.append(qi)
            row_all.append(ri + rows.start)
        qi = np.concatenate(qi_all) if qi_all else np.zeros(0, np.int64)
        rows_3d = np.concatenate(row_all) if row_all else np.zeros(0, np.int64)
        t3 = time.perf_counter()
        ms["matching"] = (t3 - t2) * 1e3
        n = len(qi)

        def keep(reason: Reason, inliers: int = 0, ratio: float = 0.0, px: float = float("nan")):
            return FrameRefinement(
                prior, prior, False, reason, n, inliers, ratio, px, tuple(map(int, frames)), ms
            )

        if n < o.min_matches:
            ms["pnp"] = 0.0
            return keep("too few matches")
        result = solve_pnp(m.points[rows_3d], f.keypoints[qi], K, o.pnp)
        ms["pnp"] = (time.perf_counter() - t3) * 1e3
        inliers = int(result.inliers.sum())
        ratio = inliers / n
        if result.pose is None or inliers < o.min_inliers or ratio < o.min_inlier_ratio:
            return keep("too few inliers", inliers, ratio, result.reprojection_px)
        gate_m, gate_deg = o.gate_m, o.gate_deg
        if prior_scale is not None:
            gate_m = max(gate_m, 3.0 * float(prior_scale[0]))
            gate_deg = max(gate_deg, 3.0 * float(prior_scale[1]))
        dt, dr = pose_errors(result.pose, prior)
        if float(dt) > gate_m or float(dr) > gate_deg:
            return keep("outside the gate", inliers, ratio, result.reprojection_px)
        return FrameRefinement(
            result.pose,
            prior,
            True,
            None,
            n,
            inliers,
            ratio,
            result.reprojection_px,
            tuple(map(int, frames)),
            ms,
        )


def refine_frames(
    refiner: Refiner,
    images: Iterable[np.ndarray | str | Path],
    priors: pp.LieTensor,
    prior_scales: Sequence[tuple[float, float]] | np.ndarray | None = None,
) -> list[FrameRefinement]:
    """Refine ``priors`` (SE3 ``(M,)``) of ``images`` (RGB arrays or paths), frame by frame."""
    out = []
    for k, image in enumerate(images):
        if k >= len(priors):
            raise ValueError(f"images: more images than the {len(priors)} priors")
        rgb = read_image(Path(image)) if isinstance(image, str | Path) else image
        scale = None if prior_scales is None else tuple(map(float, prior_scales[k]))
        out.append(refiner.refine(rgb, priors[k], scale))  # type: ignore[arg-type]
    if len(out) != len(priors):
        raise ValueError(f"images: {len(out)} images for {len(priors)} priors")
    return out


def refinement_summary(results: Sequence[FrameRefinement]) -> dict[str, Any]:
    """The ``refinement`` block of ``metrics.json``: how many frames were refined, why the
    others were not, inlier statistics of the refined frames and milliseconds per frame."""
    n = len(results)
    refined = [r for r in results if r.refined]
    reasons = Counter(str(r.reason) for r in results if not r.refined)

    def stats(values: list[float]) -> dict[str, float | None]:
        if not values:
            return {"median": None, "mean": None, "min": None}
        a = np.asarray(values, dtype=np.float64)
        return {"median": float(np.median(a)), "mean": float(a.mean()), "min": float(a.min())}

    ms = {s: float(np.mean([r.ms.get(s, 0.0) for r in results])) if n else 0.0 for s in STAGES}
    ms["total"] = sum(ms.values())
    return {
        "frames": n,
        "refined": len(refined),
        "refined_fraction": len(refined) / n if n else 0.0,
        "reasons": {reason: reasons.get(reason, 0) for reason in REASONS},
        "inliers": stats([float(r.inliers) for r in refined]),
        "inlier_ratio": stats([r.inlier_ratio for r in refined]),
        "reprojection_px": stats([r.reprojection_px for r in refined]),
        "ms_per_frame": ms,
    }
