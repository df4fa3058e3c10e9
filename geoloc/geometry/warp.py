"""Novel views from depth: a frame warped to a displaced camera, and the displacements to draw.

Conventions: pinhole intrinsics ``K`` (3x3) with integer pixel coordinates at pixel centres
(OpenCV; pixel ``(u, v)`` sees the ray ``K^-1 [u, v, 1]``); depth is z-depth in metres along
the optical axis, ``0`` (or anything not finite and positive) where unknown. A view moves by a
body-frame offset ``Delta``: the displaced camera is ``P' = P Delta``, so a point ``X`` in the
source camera's frame is ``Delta^-1 X`` in the new one. A clip keeps its geometry when every
frame gets the same ``Delta``: its relative poses become ``Delta^-1 T_{i,i+1} Delta``
(:func:`displace_clip`), still what the frames show.

How :func:`warp_to_offset` works (forward warping with a z-buffer, then an exact lookup):

1. every source pixel with a depth is lifted to 3D, moved into the new camera and projected;
   it is splatted into its nearest pixel, each pixel keeping the nearest depth (the z-buffer:
   near surfaces hide far ones); pixels left empty (the cracks that a one-pixel splat leaves
   where the view magnifies) take the nearest depth among the points within one pixel;
2. each covered target pixel's ray is sent back into the source at that depth; the source's
   depth there (bilinear) must agree within ``depth_tolerance`` (relative), else the pixel is a
   disocclusion or an edge and is invalid; the agreeing source depth refines the target depth
   (two rounds);
3. the colour is the source image sampled bilinearly where the pixel's ray meets the surface.

Projection is written out in torch (two lines) rather than through kornia's camera functions,
whose per-call checks cost more than the arithmetic at these sizes.

Pixels that no source pixel reaches (holes, disocclusions, outside the source view) are
invalid: ``valid`` is False, ``depth`` 0, and the image there is 0. Everything is batched over
frames and runs on any device.

Which function to use: :func:`warp_to_offset` (frames, depths, intrinsics, offsets);
:func:`random_offsets` to draw ``Delta``; :func:`displace_clip` for a clip's new poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pypose as pp
import torch
import torch.nn.functional as F

from geoloc.geometry._validate import pose_data
from geoloc.geometry.composition import compose, invert
from geoloc.geometry.conversions import pose_to_matrix
from geoloc.geometry.logq import logq_to_pose

__all__ = ["WarpedView", "displace_clip", "random_offsets", "warp_to_offset"]

_NEAR = 1e-3  # metres: points closer to (or behind) the new camera are dropped
_ROUNDS = 2  # depth refinements after the z-buffer's first estimate
_EDGE = 1e-3  # pixels: rounding slack at the image border
_FOOTPRINT = ((0, 0), (1, 0), (0, 1), (1, 1))


@dataclass
class WarpedView:
    """Frames seen from the displaced cameras: ``image`` ``(N, C, H, W)`` (0 where invalid),
    ``depth`` ``(N, H, W)`` metres (0 where invalid), ``valid`` bool ``(N, H, W)``."""

    image: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor

    def valid_fraction(self) -> torch.Tensor:
        """Per frame, the fraction of pixels that are valid, ``(N,)``."""
        return self.valid.flatten(1).to(torch.float32).mean(1)


def _pixel_grid(h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """``(H * W, 2)`` pixel-centre coordinates ``(u, v)``, row by row."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=like.dtype, device=like.device),
        torch.arange(w, dtype=like.dtype, device=like.device),
        indexing="ij",
    )
    return torch.stack([u, v], -1).reshape(-1, 2)


def _sample(x: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``x`` ``(N, C, H, W)`` at pixel coordinates ``uv`` ``(N, M, 2)``:
    ``(N, C, M)``; coordinates outside the image read its border."""
    h, w = x.shape[-2:]
    scale = torch.tensor(
        [2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device
    )
    grid = (uv * scale - 1.0)[:, :, None, :].to(x.dtype)
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out[..., 0]


def _lift(K: torch.Tensor, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Points ``(N, M, 3)`` at z-depths ``z`` ``(N, M)`` on the rays of pixels ``uv``."""
    f, c = K[:, None, [0, 1], [0, 1]], K[:, None, [0, 1], [2, 2]]
    return torch.cat([(uv - c) / f * z[..., None], z[..., None]], -1)


def _project(K: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates ``(N, M, 2)`` of points ``(N, M, 3)`` (in front of the camera)."""
    f, c = K[:, None, [0, 1], [0, 1]], K[:, None, [0, 1], [2, 2]]
    return points[..., :2] / points[..., 2:].clamp_min(_NEAR) * f + c


def _move(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Points ``(N, M, 3)`` through the rigid motions ``T`` ``(N, 4, 4)``: ``R x + t``."""
    return points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


def _splat_depth(
    points: torch.Tensor, K: torch.Tensor, ok: torch.Tensor, h: int, w: int
) -> torch.Tensor:
    """The z-buffer ``(N, H * W)`` of points ``(N, M, 3)`` in the new camera (``inf``: none).

    Each point goes to its nearest pixel; pixels that none reaches (cracks) take the nearest
    of the points that land within one pixel of them (the 2x2 pixels around each point)."""
    n = points.shape[0]
    z = points[..., 2]
    ok = ok & (z > _NEAR)
    uv = _project(K, points)
    frame = torch.arange(n, device=points.device)[:, None] * (h * w)

    def splat(iu: torch.Tensor, iv: torch.Tensor, zbuf: torch.Tensor) -> None:
        inside = ok & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        index = (frame + iv.clamp(0, h - 1) * w + iu.clamp(0, w - 1))[inside]
        zbuf.scatter_reduce_(0, index, z[inside], reduce="amin")

    nearest = torch.full((n * h * w,), math.inf, dtype=z.dtype, device=z.device)
    rounded = torch.round(uv).to(torch.int64)
    splat(rounded[..., 0], rounded[..., 1], nearest)
    around = torch.full_like(nearest, math.inf)
    base = torch.floor(uv).to(torch.int64)
    for du, dv in _FOOTPRINT:
        splat(base[..., 0] + du, base[..., 1] + dv, around)
    return torch.where(torch.isfinite(nearest), nearest, around).reshape(n, h * w)


def warp_to_offset(
    image: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    offset: pp.LieTensor,
    *,
    depth_tolerance: float = 0.05,
) -> WarpedView:
    """Frames ``image`` ``(N, C, H, W)`` (float) with z-depths ``depth`` ``(N, H, W)`` (metres)
    and intrinsics ``K`` (``(3, 3)`` or ``(N, 3, 3)``), seen from their cameras moved by the
    body-frame ``offset`` (SE3, batch ``()`` or ``(N,)``): ``P' = P Delta``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import identity_pose
        >>> K = torch.tensor([[50.0, 0, 16], [0, 50, 12], [0, 0, 1]])
        >>> frame, depth = torch.rand(1, 3, 24, 32), torch.full((1, 24, 32), 2.0)
        >>> view = warp_to_offset(frame, depth, K, identity_pose())
        >>> bool(view.valid.all()), bool(torch.allclose(view.image, frame, atol=1e-5))
        (True, True)
    """
    if image.dim() != 4:
        raise ValueError(f"image: expected (N, C, H, W), got shape {tuple(image.shape)}")
    n, _, h, w = image.shape
    if tuple(depth.shape) != (n, h, w):
        raise ValueError(f"depth: expected shape {(n, h, w)}, got {tuple(depth.shape)}")
    if not torch.is_floating_point(image):
        raise ValueError(f"image: expected a floating-point tensor, got {image.dtype}")
    if K.shape[-2:] != (3, 3) or K.dim() not in (2, 3):
        raise ValueError(f"K: expected (3, 3) or (N, 3, 3), got shape {tuple(K.shape)}")
    if not depth_tolerance > 0:
        raise ValueError(f"depth_tolerance: must be > 0, got {depth_tolerance!r}")
    dtype = depth.dtype if torch.is_floating_point(depth) else torch.float32
    z_src = depth.to(dtype)
    Ks = K.to(dtype=dtype, device=depth.device).expand(n, 3, 3)
    delta = pp.SE3(pose_data(offset, "offset").to(dtype=dtype, device=depth.device).expand(n, 7))
    # Matrices, not quaternions: one 3x3 product per point is the cheapest way to move many.
    to_src, to_new = pose_to_matrix(delta), pose_to_matrix(invert(delta))

    pixels = _pixel_grid(h, w, z_src).expand(n, -1, -1)
    flat = z_src.reshape(n, -1)
    src_ok = torch.isfinite(flat) & (flat > 0)
    lifted = _lift(Ks, pixels, torch.where(src_ok, flat, 0.0))
    z = _splat_depth(_move(to_new, lifted), Ks, src_ok, h, w)

    # Depth and "has a depth" are looked up together; in the last round, the colour with them.
    src = torch.stack([torch.where(src_ok, flat, 0.0), src_ok.to(dtype)], 1).reshape(n, 2, h, w)
    valid = torch.isfinite(z)
    for last in [False] * _ROUNDS + [True]:
        seen = _move(to_src, _lift(Ks, pixels, torch.where(valid, z, 1.0)))  # in the source
        uv = _project(Ks, seen)
        inside = (
            (seen[..., 2] > _NEAR)
            & (uv[..., 0] >= -_EDGE)
            & (uv[..., 0] <= w - 1 + _EDGE)
            & (uv[..., 1] >= -_EDGE)
            & (uv[..., 1] <= h - 1 + _EDGE)
        )
        looked = _sample(torch.cat([src, image.to(dtype)], 1) if last else src, uv)
        d = looked[:, 0]
        known = looked[:, 1] > 1.0 - 1e-4  # all four neighbours have a depth
        agree = (d - seen[..., 2]).abs() <= depth_tolerance * seen[..., 2]
        valid = valid & inside & known & agree
        z = torch.where(valid, _move(to_new, _lift(Ks, uv, d))[..., 2], math.inf)
    colour = looked[:, 2:].to(image.dtype)
    keep = valid[:, None]
    return WarpedView(
        image=torch.where(keep, colour, 0.0).reshape(image.shape),
        depth=torch.where(valid, z, 0.0).reshape(n, h, w).to(dtype),
        valid=valid.reshape(n, h, w),
    )


def random_offsets(
    n: int,
    max_translation_m: float,
    max_rotation_deg: float,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> pp.LieTensor:
    """``n`` body-frame offsets: a translation of uniform length in ``[0, max_translation_m]``
    and a rotation of uniform angle in ``[0, max_rotation_deg]``, each about a direction
    uniform on the sphere (SE3, batch ``(n,)``).

    Examples:
        >>> import torch
        >>> from geoloc.geometry import pose_errors
        >>> D = random_offsets(100, 0.1, 5.0, generator=torch.Generator().manual_seed(0))
        >>> t, r = pose_errors(D, pp.identity_SE3(100, dtype=torch.float64))
        >>> bool(t.max() <= 0.1 and r.max() <= 5.0 + 1e-6)
        True
    """
    if max_translation_m < 0 or max_rotation_deg < 0 or max_rotation_deg > 180:
        raise ValueError(
            "random_offsets: need max_translation_m >= 0 and 0 <= max_rotation_deg <= 180, got "
            f"{max_translation_m!r}, {max_rotation_deg!r}"
        )
    draws = torch.rand(n, 2, generator=generator, dtype=dtype)
    dirs = F.normalize(torch.randn(n, 2, 3, generator=generator, dtype=dtype), dim=-1)
    t = dirs[:, 0] * (draws[:, :1] * max_translation_m)
    half_angle = draws[:, 1:] * math.radians(max_rotation_deg) / 2.0  # log q: half the angle
    return logq_to_pose(torch.cat([t, dirs[:, 1] * half_angle], -1))


def displace_clip(poses: pp.LieTensor, offset: pp.LieTensor) -> pp.LieTensor:
    """A clip's poses ``(..., N)`` with every camera moved by the same ``offset``: ``P_i Delta``.

    Its relative poses are then ``Delta^-1 T_{i,i+1} Delta``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import consecutive_relative_poses, pose_errors
        >>> P, D = pp.randn_SE3(7, dtype=torch.float64), pp.randn_SE3(dtype=torch.float64)
        >>> T = consecutive_relative_poses(P)
        >>> moved = consecutive_relative_poses(displace_clip(P, D))
        >>> t, r = pose_errors(moved, compose(invert(D), compose(T, D)))
        >>> bool(t.max() < 1e-9 and r.max() < 1e-5)
        True
    """
    return compose(poses, offset)
