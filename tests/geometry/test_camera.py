"""The pinhole camera functions against OpenCV's own projection and against each other."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings

from geoloc.geometry import (
    backproject_pixels,
    pose_from_rvec_tvec,
    pose_to_matrix,
    pose_to_rvec_tvec,
    project_points,
    transform_points,
    world_to_camera_points,
)
from tests.geometry.strategies import poses

K = torch.tensor([[120.0, 0.0, 79.5], [0.0, 110.0, 59.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


@given(poses())
@settings(max_examples=60, deadline=None)
def test_rvec_tvec_round_trip(P):
    rvec, tvec = pose_to_rvec_tvec(P)
    back = pose_from_rvec_tvec(rvec, tvec)
    assert torch.allclose(pose_to_matrix(back), pose_to_matrix(P), atol=1e-9)


@given(poses())
@settings(max_examples=40, deadline=None)
def test_rvec_tvec_is_opencvs_world_to_camera(P):
    rvec, tvec = pose_to_rvec_tvec(P)
    R, _ = cv2.Rodrigues(rvec.numpy())
    T = pose_to_matrix(P).numpy()  # camera-to-world
    np.testing.assert_allclose(R, T[:3, :3].T, atol=1e-9)
    np.testing.assert_allclose(tvec.numpy(), -T[:3, :3].T @ T[:3, 3], atol=1e-7)


@given(poses())
@settings(max_examples=40, deadline=None)
def test_project_points_matches_cv2(P):
    cam = torch.tensor([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    world = transform_points(P, cam)
    uv, z = project_points(K, P, world)
    rvec, tvec = pose_to_rvec_tvec(P)
    ref, _ = cv2.projectPoints(world.numpy(), rvec.numpy(), tvec.numpy(), K.numpy(), None)
    np.testing.assert_allclose(uv.numpy(), ref.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(z.numpy(), cam[:, 2].numpy(), atol=1e-9)
    assert torch.allclose(world_to_camera_points(P, world), cam, atol=1e-9)


def test_backproject_inverts_projection():
    uv = torch.tensor([[10.0, 20.0], [150.0, 100.0]], dtype=torch.float64)
    z = torch.tensor([0.5, 3.0], dtype=torch.float64)
    cam = backproject_pixels(K, uv, z)
    from geoloc.geometry import identity_pose

    back, depth = project_points(K, identity_pose(dtype=torch.float64), cam)
    assert torch.allclose(back, uv) and torch.allclose(depth, z)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="K: expected a 3x3"):
        backproject_pixels(torch.eye(4), torch.zeros(1, 2), torch.ones(1))
    with pytest.raises(ValueError, match="focal lengths"):
        backproject_pixels(torch.zeros(3, 3), torch.zeros(1, 2), torch.ones(1))
    with pytest.raises(ValueError, match="z: expected shape"):
        backproject_pixels(K, torch.zeros(2, 2), torch.ones(3))
    with pytest.raises(ValueError, match="rvec"):
        pose_from_rvec_tvec(torch.tensor([float("nan"), 0, 0]), torch.zeros(3))


def test_viewing_directions_and_their_angles() -> None:
    from geoloc.geometry import direction_angles_deg, logq_to_pose, viewing_directions

    # identity looks along +z; a camera turned 90 degrees about y looks along +x
    turn = torch.tensor([[0.0, 0.0, 0.0, 0.0, math.pi / 4, 0.0], [0.0] * 6], dtype=torch.float64)
    d = viewing_directions(logq_to_pose(turn))
    torch.testing.assert_close(d, torch.tensor([[1.0, 0, 0], [0, 0, 1.0]], dtype=torch.float64))
    angles = direction_angles_deg(d[:, None], d[None])
    want = torch.tensor([[0.0, 90.0], [90.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(angles, want, atol=1e-6, rtol=0)
    assert float(direction_angles_deg(d[1], -d[1])) == pytest.approx(180.0)
    with pytest.raises(ValueError, match="a: "):
        direction_angles_deg(torch.zeros(2), d[0])
