"""The camera pose from 2D-3D correspondences: PnP-RANSAC (OpenCV), a final LM fit, recounted inliers.

1. ``cv2.solvePnPRansac``: with ``method="magsac"`` OpenCV's USAC with the MAGSAC++ score,
   with ``"ransac"`` the classic RANSAC (``SOLVEPNP_AP3P`` minimal solver). The inlier
   threshold is ``threshold_px`` at the working size.
2. Levenberg-Marquardt on the inliers (``cv2.solvePnPRefineLM``).
3. The inliers are recounted by reprojecting every correspondence with the refined pose
   (OpenCV's RANSAC reports the best hypothesis's inliers, not the refined pose's); the fit
   and the count are repeated once on the recounted set.

The reprojection error reported is the mean over the final inliers, in working-size pixels.

Which function to use: :func:`solve_pnp`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import pypose as pp
import torch

from geoloc.geometry import pose_from_rvec_tvec, pose_to_rvec_tvec, project_points

__all__ = ["PnPOptions", "PnPResult", "reprojection_errors", "solve_pnp"]


@dataclass(frozen=True)
class PnPOptions:
    """How :func:`solve_pnp` fits a pose to 2D-3D matches.

    Attributes:
        method: ``"magsac"`` (OpenCV's USAC with the MAGSAC++ score) or ``"ransac"`` (the
            classic RANSAC with the AP3P solver).
        threshold_px: inlier threshold, in pixels of the working size.
        iterations, confidence: RANSAC's iteration cap and stopping confidence.
        refits: rounds of Levenberg-Marquardt on the inliers, each followed by a recount of
            the inliers with the fitted pose.
    """

    method: Literal["magsac", "ransac"] = "magsac"
    threshold_px: float = 2.0
    iterations: int = 1000
    confidence: float = 0.9999
    refits: int = 2


@dataclass(frozen=True)
class PnPResult:
    """``pose`` (camera-to-world SE3 float64, None when RANSAC found none), the inlier mask
    over the correspondences and their mean reprojection error (px)."""

    pose: pp.LieTensor | None
    inliers: np.ndarray
    reprojection_px: float


def reprojection_errors(
    K: np.ndarray, pose: pp.LieTensor, points: np.ndarray, pixels: np.ndarray
) -> np.ndarray:
    """Pixel distance of each point's projection from its observation (``inf`` behind the camera)."""
    uv, z = project_points(torch.from_numpy(K), pose, torch.from_numpy(points))
    err = np.linalg.norm(uv.numpy() - pixels, axis=1)
    return np.where(z.numpy() > 0, err, np.inf)


def _ransac(
    points: np.ndarray, pixels: np.ndarray, K: np.ndarray, o: PnPOptions
) -> tuple[np.ndarray, np.ndarray] | None:
    if o.method == "magsac":
        params = cv2.UsacParams()
        params.threshold = o.threshold_px
        params.confidence = o.confidence
        params.maxIterations = o.iterations
        params.score = cv2.SCORE_METHOD_MAGSAC
        params.loMethod = cv2.LOCAL_OPTIM_SIGMA
        params.sampler = cv2.SAMPLING_UNIFORM
        params.final_polisher = cv2.LSQ_POLISHER
        ok, _, rvec, tvec, inl = cv2.solvePnPRansac(points, pixels, K, None, params=params)
    else:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            points,
            pixels,
            K,
            None,
            iterationsCount=o.iterations,
            reprojectionError=o.threshold_px,
            confidence=o.confidence,
            flags=cv2.SOLVEPNP_AP3P,
        )
    if not ok or inl is None or len(inl) < 4:
        return None
    return rvec.reshape(3), tvec.reshape(3)


def solve_pnp(
    points: np.ndarray, pixels: np.ndarray, K: np.ndarray, options: PnPOptions
) -> PnPResult:
    """The pose of the camera that sees world ``points`` ``(N, 3)`` at ``pixels`` ``(N, 2)``."""
    n = len(points)
    none = PnPResult(None, np.zeros(n, bool), float("nan"))
    if n < 4:
        return none
    pts = np.ascontiguousarray(points, dtype=np.float64)
    pix = np.ascontiguousarray(pixels, dtype=np.float64)
    K = np.ascontiguousarray(K, dtype=np.float64)
    try:
        found = _ransac(pts, pix, K, options)
    except cv2.error:
        return none  # degenerate samples (all points on a line)
    if found is None:
        return none
    rvec, tvec = found
    pose = pose_from_rvec_tvec(torch.from_numpy(rvec), torch.from_numpy(tvec))
    err = reprojection_errors(K, pose, pts, pix)
    inliers = err < options.threshold_px
    for _ in range(options.refits):
        if inliers.sum() < 4:
            break
        r, t = (x.numpy().reshape(3, 1).copy() for x in pose_to_rvec_tvec(pose))
        r, t = cv2.solvePnPRefineLM(pts[inliers], pix[inliers], K, None, r, t)
        pose = pose_from_rvec_tvec(torch.from_numpy(r.reshape(3)), torch.from_numpy(t.reshape(3)))
        err = reprojection_errors(K, pose, pts, pix)
        inliers = err < options.threshold_px
    mean = float(err[inliers].mean()) if inliers.any() else float("nan")
    return PnPResult(pose, inliers, mean)
