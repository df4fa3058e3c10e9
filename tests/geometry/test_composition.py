import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given

from geoloc.geometry import (
    affine_translation,
    compose,
    consecutive_relative_poses,
    identity_pose,
    invert,
    logq_to_pose,
    pose_to_logq,
    pose_to_matrix,
    relative_pose,
    transform_points,
)
from tests.geometry.strategies import poses

ATOL = 1e-9  # translations up to 50 m, composed three times


def assert_same_pose(a: pp.LieTensor, b: pp.LieTensor, atol: float = ATOL) -> None:
    np.testing.assert_allclose(pose_to_matrix(a).numpy(), pose_to_matrix(b).numpy(), atol=atol)


@given(poses(), poses())
def test_compose_is_matrix_product(a, b):
    expected = pose_to_matrix(a) @ pose_to_matrix(b)
    np.testing.assert_allclose(pose_to_matrix(compose(a, b)).numpy(), expected.numpy(), atol=ATOL)


@given(poses(), poses(), poses())
def test_composition_is_associative(a, b, c):
    assert_same_pose(compose(compose(a, b), c), compose(a, compose(b, c)))


@given(poses())
def test_inverse(a):
    assert_same_pose(compose(a, invert(a)), identity_pose(dtype=torch.float64))
    np.testing.assert_allclose(
        pose_to_matrix(invert(a)).numpy(), np.linalg.inv(pose_to_matrix(a).numpy()), atol=ATOL
    )


@given(poses())
def test_relative_pose_to_itself_is_identity(a):
    assert_same_pose(relative_pose(a, a), identity_pose(dtype=torch.float64))


@given(poses(), poses())
def test_relative_pose_recovers_the_second_pose(a, b):
    assert_same_pose(compose(a, relative_pose(a, b)), b)


@given(poses(), poses(), poses())
def test_relative_pose_ignores_the_world_frame(a, b, world):
    moved = relative_pose(compose(world, a), compose(world, b))
    assert_same_pose(moved, relative_pose(a, b), atol=1e-8)


@given(poses(), poses())
def test_transform_points_matches_matrix(a, b):
    pts = b.tensor()[:3].reshape(1, 3).repeat(2, 1) * torch.tensor(
        [[1.0], [-0.5]], dtype=torch.float64
    )
    T = pose_to_matrix(a)
    expected = (T[:3, :3] @ pts.T).T + T[:3, 3]
    np.testing.assert_allclose(transform_points(a, pts).numpy(), expected.numpy(), atol=ATOL)


def test_consecutive_relative_poses_chain_back():
    P = pp.randn_SE3(3, 6, dtype=torch.float64)
    T = consecutive_relative_poses(P)
    assert T.shape == (3, 5, 7)
    rebuilt = [P[:, 0]]
    for i in range(5):
        rebuilt.append(compose(rebuilt[-1], T[:, i]))
    assert_same_pose(pp.SE3(torch.stack([r.tensor() for r in rebuilt], dim=1)), P)


def test_consecutive_relative_poses_needs_two_frames():
    with pytest.raises(ValueError, match="at least 2 poses"):
        consecutive_relative_poses(pp.randn_SE3(4, 1))


def test_composition_gradcheck():
    a = pp.randn_SE3(3, dtype=torch.float64).tensor().requires_grad_()
    b = pp.randn_SE3(3, dtype=torch.float64).tensor().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda a, b: relative_pose(pp.SE3(a), pp.SE3(b)).tensor(), (a, b)
    )


def test_broadcasting_and_dtype_device_follow_inputs():
    a = pp.randn_SE3(4, 1, dtype=torch.float32)
    b = pp.randn_SE3(1, 5, dtype=torch.float32)
    out = compose(a, b)
    assert out.shape == (4, 5, 7) and out.dtype == torch.float32


@given(poses())
def test_affine_translation_round_trips_and_keeps_rotation(a):
    mean = torch.tensor([1.0, -2.0, 3.0], dtype=torch.float64)
    std = torch.tensor([2.0, 0.5, 4.0], dtype=torch.float64)
    n = affine_translation(a, 1 / std, -mean / std)
    assert torch.equal(n.tensor()[3:], a.tensor()[3:])
    torch.testing.assert_close(n.tensor()[:3], (a.tensor()[:3] - mean) / std)
    torch.testing.assert_close(affine_translation(n, std, mean).tensor(), a.tensor())


def test_gradients_are_ordinary_derivatives_unlike_pypose_operators():
    # docs/conventions.md, "pypose's operators or geoloc's functions"
    torch.manual_seed(0)
    v = torch.randn(6, dtype=torch.float64, requires_grad=True)
    T = pp.randn_SE3(dtype=torch.float64)

    def with_geoloc(v):
        return pose_to_logq(compose(logq_to_pose(v), T)).sum()

    def with_pypose(v):
        return pose_to_logq(logq_to_pose(v) @ T).sum()

    assert torch.autograd.gradcheck(with_geoloc, (v,))
    (grad_pypose,) = torch.autograd.grad(with_pypose(v), v)
    (grad_geoloc,) = torch.autograd.grad(with_geoloc(v), v)
    torch.testing.assert_close(with_pypose(v), with_geoloc(v))  # the same value ...
    assert float((grad_pypose - grad_geoloc).abs().max()) > 0.1  # ... another gradient
