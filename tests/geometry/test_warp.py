"""The depth warp on scenes whose answer is known in closed form; the clip rule."""

from __future__ import annotations

import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from geoloc.geometry import (
    compose,
    consecutive_relative_poses,
    displace_clip,
    identity_pose,
    invert,
    logq_to_pose,
    pose_errors,
    random_offsets,
    warp_to_offset,
)
from tests.geometry.strategies import poses

K = torch.tensor([[40.0, 0.0, 23.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
H, W = 32, 48


def _plane_frame(z: float = 2.0) -> tuple[torch.Tensor, torch.Tensor]:
    """A fronto-parallel plane at depth ``z`` whose colour is a linear ramp in ``u``."""
    u = torch.arange(W, dtype=torch.float64)
    image = (u / W).expand(1, 3, H, W).clone()
    return image, torch.full((1, H, W), z, dtype=torch.float64)


def _offset(t=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> pp.LieTensor:
    return logq_to_pose(torch.tensor([*t, *w], dtype=torch.float64))


@given(poses(), st.lists(poses(), min_size=2, max_size=6))
def test_a_clip_displaced_as_one_keeps_relative_poses_conjugated(delta, clip):
    P = pp.SE3(torch.stack([p.tensor() for p in clip]))
    T = consecutive_relative_poses(P)
    moved = consecutive_relative_poses(displace_clip(P, delta))
    t, r = pose_errors(moved, compose(invert(delta), compose(T, delta)))
    assert float(t.max()) < 1e-8 and float(r.max()) < 1e-4


def test_identity_offset_returns_the_frame():
    g = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, H, W, generator=g, dtype=torch.float64)
    depth = 1.0 + torch.rand(2, H, W, generator=g, dtype=torch.float64)
    view = warp_to_offset(image, depth, K, identity_pose(dtype=torch.float64))
    assert bool(view.valid.all())
    torch.testing.assert_close(view.image, image)
    torch.testing.assert_close(view.depth, depth)


@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
@example(-1e-5, 0.0)  # a hair past the border: within the warp's rounding slack
@settings(max_examples=20, deadline=None)
def test_sideways_step_shifts_a_plane_by_f_b_over_z(tx, ty):
    image, depth = _plane_frame(2.0)
    view = warp_to_offset(image, depth, K, _offset((tx, ty, 0.0)))
    shift_u, shift_v = -K[0, 0] * tx / 2.0, -K[1, 1] * ty / 2.0
    assert torch.allclose(view.depth[view.valid], torch.tensor(2.0, dtype=torch.float64))
    # Colour ramps along u: a pixel now shows what the source saw f tx / z further along.
    u = torch.arange(W, dtype=torch.float64).expand(H, W)
    # Within the rounding slack past the border the lookup reads the border pixel.
    expected = ((u - shift_u).clamp(0, W - 1) / W).expand(3, H, W)
    got = view.image[0]
    assert torch.allclose(got[:, view.valid[0]], expected[:, view.valid[0]], atol=1e-9)
    # The strip uncovered by the step is a hole, nothing else is.
    v = torch.arange(H, dtype=torch.float64)[:, None].expand(H, W)
    src_u, src_v = u - shift_u, v - shift_v
    e = 1e-3  # the warp's rounding slack at the border
    inside = (src_u >= -e) & (src_u <= W - 1 + e) & (src_v >= -e) & (src_v <= H - 1 + e)
    margin = (src_u > 0.5) & (src_u < W - 1.5) & (src_v > 0.5) & (src_v < H - 1.5)
    assert not bool((view.valid[0] & ~inside).any())
    assert bool(view.valid[0][margin].all())


def test_stepping_forward_magnifies_without_cracks():
    image, depth = _plane_frame(2.0)
    view = warp_to_offset(image, depth, K, _offset((0.0, 0.0, 0.5)))  # 2 m -> 1.5 m: 1.33x
    assert torch.allclose(view.depth[view.valid], torch.tensor(1.5, dtype=torch.float64))
    assert bool(view.valid[2:-2, 2:-2].all())


def test_rotation_about_the_centre_keeps_depth_of_the_centre_ray():
    image, depth = _plane_frame(2.0)
    view = warp_to_offset(image, depth, K, _offset(w=(0.0, math.radians(3.0) / 2, 0.0)))
    # A turned camera sees the plane slanted: the centre ray's depth grows by 1 / cos(3 deg).
    centre = view.depth[0, 15:17, 23:25]
    assert torch.allclose(centre, torch.full_like(centre, 2.0), rtol=0.02)
    assert float(view.valid_fraction()) > 0.8


def test_a_near_object_hides_what_is_behind_it_and_leaves_a_hole_beside_it():
    depth = torch.full((1, H, W), 4.0, dtype=torch.float64)
    depth[:, 10:22, 18:30] = 1.0  # a near square in front of a far wall
    image = torch.zeros(1, 3, H, W, dtype=torch.float64)
    image[:, :, 10:22, 18:30] = 1.0
    view = warp_to_offset(image, depth, K, _offset((0.2, 0.0, 0.0)))  # step right
    # The near square moves left by f b / z = 8 px, the wall by 2 px: it covers wall pixels
    # (z-buffer) and uncovers the wall it hid on its right, which no source pixel saw.
    near = view.valid & (view.depth < 2.0)
    cols = torch.nonzero(near[0].any(0)).flatten()
    assert int(cols.min()) == 10 and int(cols.max()) == 21
    assert bool((view.image[0, 0][near[0]] == 1.0).all())
    hole = ~view.valid[0, 12:20, 24:28]
    assert bool(hole.all())


def test_unknown_depth_is_never_warped():
    image, depth = _plane_frame(2.0)
    depth[:, :, :10] = 0.0
    depth[:, 0, 20] = math.nan
    view = warp_to_offset(image, depth, K, identity_pose(dtype=torch.float64))
    assert not bool(view.valid[0, :, :10].any())
    assert bool(view.valid[0, 1:, 10:].all())  # exact lookups need no neighbour
    assert not bool(view.valid[0, 0, 20])
    assert bool((view.image[0][:, ~view.valid[0]] == 0).all())


def test_bad_arguments_are_named():
    image, depth = _plane_frame()
    with pytest.raises(ValueError, match="depth: expected shape"):
        warp_to_offset(image, depth[:, :-1], K, identity_pose())
    with pytest.raises(ValueError, match="image: expected a floating-point"):
        warp_to_offset(image.to(torch.uint8), depth, K, identity_pose())
    with pytest.raises(ValueError, match="K: expected"):
        warp_to_offset(image, depth, K[:2], identity_pose())


@given(st.floats(0.0, 1.0), st.floats(0.0, 180.0), st.integers(0, 2**31 - 1))
@settings(max_examples=30, deadline=None)
def test_random_offsets_stay_within_their_bounds(max_t, max_r, seed):
    D = random_offsets(64, max_t, max_r, generator=torch.Generator().manual_seed(seed))
    t, r = pose_errors(D, pp.identity_SE3(64, dtype=torch.float64))
    assert float(t.max()) <= max_t + 1e-9
    assert float(r.max()) <= max_r + 1e-4


def test_random_offsets_fill_their_range():
    D = random_offsets(4000, 0.1, 10.0, generator=torch.Generator().manual_seed(1))
    t, r = pose_errors(D, pp.identity_SE3(4000, dtype=torch.float64))
    assert np.isclose(float(t.mean()), 0.05, atol=0.005)  # uniform length
    assert np.isclose(float(r.mean()), 5.0, atol=0.5)
    directions = D.translation() / t[:, None]
    assert float(directions.mean(0).abs().max()) < 0.06  # no preferred direction


def test_random_offsets_refuse_bad_bounds():
    with pytest.raises(ValueError, match="max_rotation_deg"):
        random_offsets(1, 0.1, 200.0)
