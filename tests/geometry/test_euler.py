"""RobotCar Euler convention: R = Rz(yaw) Ry(pitch) Rx(roll), checked against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geoloc.geometry import pose_to_matrix
from geoloc.geometry.euler import euler_to_matrix, pose_from_xyz_rpy

angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_matches_scipy_intrinsic_zyx(roll: float, pitch: float, yaw: float) -> None:
    R = euler_to_matrix(torch.tensor([roll, pitch, yaw], dtype=torch.float64))
    expected = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    np.testing.assert_allclose(R.numpy(), expected, atol=1e-12)


def test_elementary_rotations() -> None:
    a = 0.3
    c, s = math.cos(a), math.sin(a)
    Rx = euler_to_matrix(torch.tensor([a, 0.0, 0.0], dtype=torch.float64))
    Ry = euler_to_matrix(torch.tensor([0.0, a, 0.0], dtype=torch.float64))
    Rz = euler_to_matrix(torch.tensor([0.0, 0.0, a], dtype=torch.float64))
    np.testing.assert_allclose(Rx.numpy(), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(Ry.numpy(), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(Rz.numpy(), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    # Composition order: roll is applied first, yaw last.
    rpy = torch.tensor([0.2, -0.4, 1.1], dtype=torch.float64)
    Rr = euler_to_matrix(torch.tensor([0.2, 0.0, 0.0], dtype=torch.float64))
    Rp = euler_to_matrix(torch.tensor([0.0, -0.4, 0.0], dtype=torch.float64))
    Rw = euler_to_matrix(torch.tensor([0.0, 0.0, 1.1], dtype=torch.float64))
    torch.testing.assert_close(euler_to_matrix(rpy), Rw @ Rp @ Rr)


def test_pose_from_xyz_rpy_batch() -> None:
    xyz = torch.tensor([[5.7e6, 6.2e5, 1.0], [1.0, 2.0, 3.0]], dtype=torch.float64)
    rpy = torch.tensor([[0.01, 0.02, 2.5], [0.0, 0.0, 0.0]], dtype=torch.float64)
    T = pose_to_matrix(pose_from_xyz_rpy(xyz, rpy))
    torch.testing.assert_close(T[:, :3, 3], xyz)
    torch.testing.assert_close(T[:, :3, :3], euler_to_matrix(rpy))


def test_rejects_nan_and_bad_shape() -> None:
    with pytest.raises(ValueError, match="rpy"):
        euler_to_matrix(torch.tensor([0.0, float("nan"), 0.0]))
    with pytest.raises(ValueError, match="rpy"):
        euler_to_matrix(torch.zeros(2))
