import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given
from scipy.spatial.transform import Rotation

from geoloc.geometry import (
    matrix_to_pose,
    pose_from_rotation_translation,
    pose_from_translation_quaternion,
    pose_to_matrix,
    pose_to_translation_quaternion,
)
from tests.geometry.strategies import poses


@given(poses())
def test_matrix_round_trip_float64(P):
    T = pose_to_matrix(P)
    assert T.shape == (4, 4)
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)).numpy(), T.numpy(), atol=1e-10)


@given(poses(dtype=torch.float32))
def test_matrix_round_trip_float32(P):
    T = pose_to_matrix(P)
    back = pose_to_matrix(matrix_to_pose(T))
    assert back.dtype == torch.float32
    np.testing.assert_allclose(back[:3, :3].numpy(), T[:3, :3].numpy(), atol=1e-5)
    np.testing.assert_allclose(back[:3, 3].numpy(), T[:3, 3].numpy(), rtol=1e-5, atol=1e-5)


@given(poses())
def test_matrix_matches_scipy(P):
    t, q = pose_to_translation_quaternion(P)
    T = pose_to_matrix(P).numpy()
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q.numpy()).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t.numpy())
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


@given(poses())
def test_q_and_minus_q_are_the_same_pose(P):
    x = P.tensor()
    flipped = pp.SE3(torch.cat([x[:3], -x[3:]]))
    np.testing.assert_allclose(
        pose_to_matrix(flipped).numpy(), pose_to_matrix(P).numpy(), atol=1e-12
    )
    t1, q1 = pose_to_translation_quaternion(P)
    t2, q2 = pose_to_translation_quaternion(flipped)
    assert torch.equal(q1, q2) and torch.equal(t1, t2)


def test_batch_shapes():
    P = pp.randn_SE3(2, 5, dtype=torch.float64)
    T = pose_to_matrix(P)
    assert T.shape == (2, 5, 4, 4)
    assert matrix_to_pose(T).shape == (2, 5, 7)


def test_wxyz_order_at_the_boundary():
    # Cambridge Landmarks / kornia write w first.
    t = torch.zeros(3, dtype=torch.float64)
    half = math.pi / 8
    q_wxyz = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=torch.float64)
    P = pose_from_translation_quaternion(t, q_wxyz, order="wxyz")
    R = pose_to_matrix(P)[:3, :3].numpy()
    np.testing.assert_allclose(
        R, Rotation.from_euler("z", 45, degrees=True).as_matrix(), atol=1e-12
    )
    _, back = pose_to_translation_quaternion(P, order="wxyz")
    np.testing.assert_allclose(back.numpy(), q_wxyz.numpy(), atol=1e-15)


def test_quaternion_is_normalized():
    P = pose_from_translation_quaternion(torch.zeros(3), torch.tensor([0.0, 0.0, 0.0, 2.0]))
    assert torch.allclose(P.tensor()[3:], torch.tensor([0.0, 0.0, 0.0, 1.0]))


@pytest.mark.parametrize(
    ("T", "message"),
    [
        (torch.eye(3), r"expected shape \(\.\.\., 4, 4\)"),
        (torch.full((4, 4), float("nan")), "NaN or infinite"),
        (torch.diag(torch.tensor([1.0, 1.0, 1.1, 1.0])), "not orthonormal"),
        (torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0])), "not orthonormal"),  # a reflection
    ],
)
def test_bad_matrices_raise(T, message):
    with pytest.raises(ValueError, match=message):
        matrix_to_pose(T)


def test_bad_bottom_row_raises():
    T = torch.eye(4)
    T[3, 0] = 0.5
    with pytest.raises(ValueError, match="bottom row"):
        matrix_to_pose(T)


def test_error_names_the_argument_and_batch_index():
    T = torch.eye(4).repeat(3, 1, 1)
    T[2, 0, 0] = 1.01
    with pytest.raises(ValueError, match=r"pose\.txt.*batch index \(2,\)"):
        matrix_to_pose(T, name="pose.txt")


def test_orthonormalize_repairs_slightly_off_rotations():
    R = torch.from_numpy(Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix())
    noisy = R + 1e-3 * torch.tensor(
        [[0.5, -0.2, 0.1], [0.3, 0.2, -0.4], [0.1, 0.1, 0.3]], dtype=R.dtype
    )
    t = torch.tensor([1.0, 2.0, 3.0], dtype=R.dtype)
    with pytest.raises(ValueError, match="orthonormalize=True"):
        pose_from_rotation_translation(noisy, t)
    P = pose_from_rotation_translation(noisy, t, orthonormalize=True)
    fixed = pose_to_matrix(P)[:3, :3]
    np.testing.assert_allclose((fixed.T @ fixed).numpy(), np.eye(3), atol=1e-12)
    assert float((fixed - R).abs().max()) < 2e-3
    with pytest.raises(ValueError, match="not orthonormal"):
        pose_from_rotation_translation(R * 1.5, t, orthonormalize=True)


def test_non_pose_input_is_rejected():
    with pytest.raises(ValueError, match="SE3 LieTensor"):
        pose_to_matrix(torch.zeros(7))
    with pytest.raises(ValueError, match="SE3 LieTensor"):
        pose_to_matrix(pp.randn_SO3(2))


def test_zero_quaternion_is_rejected():
    with pytest.raises(ValueError, match="zero norm"):
        pose_from_translation_quaternion(torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="order"):
        pose_from_translation_quaternion(torch.zeros(3), torch.tensor([0.0, 0, 0, 1]), order="zyxw")
