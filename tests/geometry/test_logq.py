import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from geoloc.geometry import logq_to_pose, pose_to_logq, pose_to_matrix
from tests.geometry.strategies import poses


@given(poses())
def test_round_trip_float64(P):
    v = pose_to_logq(P)
    assert v.shape == (6,)
    assert float(v[3:].norm()) <= math.pi / 2 + 1e-12
    np.testing.assert_allclose(
        pose_to_matrix(logq_to_pose(v)).numpy(), pose_to_matrix(P).numpy(), atol=1e-10
    )
    again = pose_to_logq(logq_to_pose(v))
    if abs(float(v[3:].norm()) - math.pi / 2) < 1e-9:
        # On the branch cut (a half turn, w = 0 up to rounding) log q and -log q are the same rotation.
        sign = 1.0 if float((again[3:] * v[3:]).sum()) >= 0 else -1.0
        again = torch.cat([again[:3], sign * again[3:]])
    np.testing.assert_allclose(again.numpy(), v.numpy(), atol=1e-10)


@given(poses(dtype=torch.float32))
def test_round_trip_float32(P):
    v = pose_to_logq(P)
    assert v.dtype == torch.float32
    back = pose_to_matrix(logq_to_pose(v))
    np.testing.assert_allclose(back.numpy(), pose_to_matrix(P).numpy(), rtol=1e-5, atol=1e-5)


@given(poses())
def test_q_and_minus_q_give_the_same_log(P):
    x = P.tensor()
    flipped = pp.SE3(torch.cat([x[:3], -x[3:]]))
    np.testing.assert_array_equal(pose_to_logq(flipped).numpy(), pose_to_logq(P).numpy())


@given(st.floats(0.0, 1.0), st.sampled_from([1e-12, 1e-8, 1e-6, 1e-3, math.pi / 2 - 1e-7]))
def test_log_exact_for_small_and_half_turn_angles(phase, half_angle):
    axis = torch.tensor([math.cos(phase * 6), math.sin(phase * 6), 0.3], dtype=torch.float64)
    axis = axis / axis.norm()
    q = torch.cat(
        [axis * math.sin(half_angle), torch.tensor([math.cos(half_angle)], dtype=torch.float64)]
    )
    v = pose_to_logq(pp.SE3(torch.cat([torch.zeros(3, dtype=torch.float64), q])))
    np.testing.assert_allclose(v[3:].numpy(), (axis * half_angle).numpy(), rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("half_angle", [0.0, 1e-10, 1e-5, math.pi / 2 - 1e-9, math.pi / 2])
def test_gradients_finite_near_identity_and_half_turn(half_angle):
    axis = torch.tensor([0.6, 0.0, 0.8], dtype=torch.float64)
    u = (axis * half_angle).requires_grad_()
    v = torch.cat([torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64), u])
    out = pose_to_logq(logq_to_pose(v)).sum() + pose_to_matrix(logq_to_pose(v)).sum()
    (grad,) = torch.autograd.grad(out, u)
    assert torch.isfinite(grad).all()

    x = torch.cat(
        [
            torch.zeros(3, dtype=torch.float64),
            axis * math.sin(half_angle),
            torch.tensor([math.cos(half_angle)], dtype=torch.float64),
        ]
    ).requires_grad_()
    (g2,) = torch.autograd.grad(pose_to_logq(pp.SE3(x)).sum(), x)
    assert torch.isfinite(g2).all()


def test_gradcheck_away_from_singular_points():
    v = torch.tensor(
        [[0.1, -0.2, 0.3, 0.2, -0.4, 0.5], [1.0, 0.0, 0.0, 1e-9, 0.0, 0.0]], dtype=torch.float64
    )
    v.requires_grad_()
    assert torch.autograd.gradcheck(lambda v: logq_to_pose(v).tensor(), (v,))
    x = logq_to_pose(v.detach()).tensor().clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x: pose_to_logq(pp.SE3(x)), (x,))


def test_wrong_shape_raises():
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        logq_to_pose(torch.zeros(2, 7))
