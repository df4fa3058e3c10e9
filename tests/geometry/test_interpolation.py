"""Pose interpolation: endpoints, midpoints against scipy's Slerp, errors."""

from __future__ import annotations

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from geoloc.geometry import pose_errors
from geoloc.geometry.interpolation import bracket, interpolate_poses


def _poses(n: int, seed: int) -> pp.LieTensor:
    rng = np.random.default_rng(seed)
    q = Rotation.random(n, random_state=seed).as_quat()  # scipy is x, y, z, w like pypose
    t = rng.normal(size=(n, 3)) * 10
    return pp.SE3(torch.tensor(np.concatenate([t, q], axis=1), dtype=torch.float64))


def test_endpoints_are_exact() -> None:
    stamps = torch.tensor([100, 250, 400], dtype=torch.int64)
    poses = _poses(3, 0)
    out = interpolate_poses(stamps, poses, stamps)
    t_err, r_err = pose_errors(out, poses)
    assert float(t_err.max()) < 1e-9
    assert float(r_err.max()) < 1e-6


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 1.0))
def test_matches_scipy_slerp(seed: int, tau: float) -> None:
    stamps = torch.tensor([0, 1_000_000, 3_000_000], dtype=torch.int64)
    poses = _poses(3, seed)
    query = torch.tensor([round(tau * 3_000_000)], dtype=torch.int64)
    out = interpolate_poses(stamps, poses, query)
    x = poses.tensor().numpy()
    ref = Slerp(stamps.numpy().astype(float), Rotation.from_quat(x[:, 3:]))(
        query.numpy().astype(float)
    )
    angle = (Rotation.from_quat(out.tensor()[:, 3:].numpy()) * ref.inv()).magnitude()
    assert float(angle.max()) < 1e-6
    expected_t = np.stack([np.interp(query.numpy(), stamps.numpy(), x[:, k]) for k in range(3)], 1)
    np.testing.assert_allclose(out.tensor()[:, :3].numpy(), expected_t, atol=1e-9)


def test_midpoint_takes_shorter_arc() -> None:
    # q and -q are the same rotation: the midpoint must be halfway along the short way round.
    q0 = Rotation.from_euler("z", 10, degrees=True).as_quat()
    q1 = -Rotation.from_euler("z", 30, degrees=True).as_quat()
    poses = pp.SE3(torch.tensor([[0, 0, 0, *q0], [2, 0, 0, *q1]], dtype=torch.float64))
    out = interpolate_poses(torch.tensor([0, 10]), poses, torch.tensor([5]))
    yaw = Rotation.from_quat(out.tensor()[0, 3:].numpy()).as_euler("zyx", degrees=True)[0]
    assert yaw == pytest.approx(20.0, abs=1e-9)
    assert float(out.tensor()[0, 0]) == pytest.approx(1.0)


def test_large_microsecond_stamps_keep_precision() -> None:
    base = 1_403_774_000_000_000
    stamps = torch.tensor([base, base + 20_000], dtype=torch.int64)
    lower, tau, gap = bracket(stamps, torch.tensor([base + 5_000]))
    assert int(lower[0]) == 0 and int(gap[0]) == 20_000
    assert float(tau[0]) == 0.25


def test_errors() -> None:
    poses = _poses(3, 1)
    with pytest.raises(ValueError, match="outside"):
        interpolate_poses(torch.tensor([0, 1, 2]), poses, torch.tensor([3]))
    with pytest.raises(ValueError, match="strictly increasing"):
        interpolate_poses(torch.tensor([0, 1, 1]), poses, torch.tensor([0]))
    with pytest.raises(ValueError, match="at least 2"):
        bracket(torch.tensor([0]), torch.tensor([0]))
    with pytest.raises(ValueError, match="batch shape"):
        interpolate_poses(torch.tensor([0, 1]), poses, torch.tensor([0]))
