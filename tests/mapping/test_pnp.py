"""PnP on exact correspondences, both RANSAC variants; inliers recounted with the final pose."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoloc.geometry import (
    logq_to_pose,
    pose_errors,
    pose_to_matrix,
    project_points,
    transform_points,
)
from geoloc.mapping import PnPOptions, solve_pnp
from geoloc.mapping.pnp import reprojection_errors

K = np.array([[146.25, 0.0, 80.0], [0.0, 146.25, 60.0], [0.0, 0.0, 1.0]])


def _scene(n: int = 80, seed: int = 0):
    rng = np.random.default_rng(seed)
    pose = logq_to_pose(torch.tensor([0.4, -0.2, 1.5, 0.05, 0.2, -0.03], dtype=torch.float64))
    cam = np.column_stack(
        [rng.uniform(-1.5, 1.5, n), rng.uniform(-1.0, 1.0, n), rng.uniform(2.0, 5.0, n)]
    )
    world = transform_points(pose, torch.from_numpy(cam)).numpy()
    uv, _ = project_points(torch.from_numpy(K), pose, torch.from_numpy(world))
    return pose, world, uv.numpy()


@pytest.mark.parametrize("method", ["magsac", "ransac"])
def test_exact_correspondences_give_the_pose(method: str) -> None:
    pose, world, uv = _scene()
    result = solve_pnp(world, uv, K, PnPOptions(method=method))
    assert result.pose is not None and result.inliers.all()
    np.testing.assert_allclose(
        pose_to_matrix(result.pose).numpy(), pose_to_matrix(pose).numpy(), atol=1e-6
    )
    assert result.reprojection_px < 1e-6


def test_outliers_are_recounted_with_the_refined_pose() -> None:
    pose, world, uv = _scene(100, seed=1)
    rng = np.random.default_rng(2)
    bad = rng.choice(100, 30, replace=False)
    uv = uv.copy()
    uv[bad] += rng.uniform(20, 40, (30, 2)) * rng.choice([-1, 1], (30, 2))
    uv[np.setdiff1d(np.arange(100), bad)] += rng.normal(0, 0.3, (70, 2))
    result = solve_pnp(world, uv, K, PnPOptions())
    assert result.pose is not None
    t, r = pose_errors(result.pose, pose)
    assert float(t) < 0.02 and float(r) < 0.5
    err = reprojection_errors(K, result.pose, world, uv)
    np.testing.assert_array_equal(result.inliers, err < PnPOptions().threshold_px)
    assert not result.inliers[bad].any()
    assert result.reprojection_px == pytest.approx(float(err[result.inliers].mean()))


def test_too_few_points_give_no_pose() -> None:
    _, world, uv = _scene(3)
    result = solve_pnp(world, uv, K, PnPOptions())
    assert result.pose is None and not result.inliers.any()
