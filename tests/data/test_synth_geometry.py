"""Poses, depth and intrinsics of the synthetic scene agree with each other.

The strongest check: back-project one frame's written depth with its written pose and the
intrinsics, carry the points into another frame's camera and compare with that frame's
written depth. It fails if any of pose direction (camera-to-world), axis convention,
intrinsics or depth kind (z-depth vs ray length) is off.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc.data.seven_scenes import read_pose_matrix
from geoloc.data.synth import (
    Renderer,
    SynthConfig,
    build_scene,
    intrinsics_matrix,
    synthesize_scene,
)
from geoloc.data.synth.paths import FILE_FROM_SCENE, camera_path, pose_from_angles
from geoloc.data.synth.scene import FREE_HI, FREE_LO
from geoloc.geometry import invert, matrix_to_pose, pose_to_matrix, transform_points

SIZE = (48, 36)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    return synthesize_scene(
        tmp_path_factory.mktemp("synth"),
        size=SIZE,
        train_seqs=1,
        test_seqs=0,
        val_seqs=0,
        frames=40,
        texel_m=0.05,
    )


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    config = SynthConfig(size=SIZE, texel_m=0.05)
    return Renderer(build_scene(config), SIZE, intrinsics_matrix(SIZE))


def _read(scene_dir: Path, i: int) -> tuple[torch.Tensor, np.ndarray]:
    stem = scene_dir / "seq-01" / f"frame-{i:06d}"
    pose = matrix_to_pose(read_pose_matrix(Path(f"{stem}.pose.txt")))
    depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
    return pose, depth


def _look(position, yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0):
    def angle(a):
        return torch.tensor([math.radians(a)], dtype=torch.float64)

    return pose_from_angles(
        torch.tensor([position], dtype=torch.float64),
        angle(yaw_deg),
        angle(pitch_deg),
        angle(roll_deg),
    )


def test_poses_are_rotations_inside_the_free_space() -> None:
    config = SynthConfig(frames=300, train_seqs=2, train_walks=1)
    for number in (1, 2):  # a tour and a look-alike walk
        T = pose_to_matrix(camera_path(config, number))
        R = T[:, :3, :3]
        eye = torch.eye(3, dtype=T.dtype).expand_as(R)
        torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-12, rtol=0)
        torch.testing.assert_close(torch.linalg.det(R), torch.ones(300, dtype=T.dtype))
        t = T[:, :3, 3].numpy()
        assert np.all(t >= FREE_LO - 1e-9) and np.all(t <= FREE_HI + 1e-9)
        # handheld: smooth, small steps (the planner's limits plus the shake)
        step = np.linalg.norm(np.diff(t, axis=0), axis=1)
        assert step.max() < 2 * 2 * config.step_m + 0.01
        # the camera stays upright: its y axis (down) points below the horizon
        assert torch.all(R[:, 1, 1] < -0.8)


def test_camera_frame_axes() -> None:
    """Yaw 0 looks along +z with +x on the left; image y points down."""
    T = pose_to_matrix(_look([4.0, 1.5, 3.0], 0.0))[0]
    torch.testing.assert_close(T[:3, 2], torch.tensor([0.0, 0.0, 1.0], dtype=T.dtype))
    torch.testing.assert_close(T[:3, 1], torch.tensor([0.0, -1.0, 0.0], dtype=T.dtype))
    torch.testing.assert_close(T[:3, 0], torch.tensor([-1.0, 0.0, 0.0], dtype=T.dtype))
    T = pose_to_matrix(_look([4.0, 1.5, 3.0], 90.0, pitch_deg=30.0))[0]
    expected = torch.tensor([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    torch.testing.assert_close(T[:3, 2], expected.to(T.dtype))


def test_known_point_lands_where_rendered(renderer: Renderer) -> None:
    """Looking at the far wall (z = 6) from 3 m: depth is 3 m at every wall pixel, and the
    world point of the wall that the intrinsics put at a pixel is at that depth."""
    K = intrinsics_matrix(SIZE)
    pose = _look([4.0, 1.5, 3.0], 0.0)
    T = pose_to_matrix(pose)[0].numpy()
    frame = renderer.render(T[:3, :3], T[:3, 3])
    cx, cy = int(K[0, 2]), int(K[1, 2])
    assert frame.depth[cy, cx] == pytest.approx(3.0, abs=1e-5)
    # z-depth, not ray length: the whole (flat) wall is at depth 3 m
    assert frame.group_fractions["room"] > 0.3
    wall = frame.depth[np.isclose(frame.depth, 3.0, atol=1e-4)]
    assert wall.size > 0.3 * frame.depth.size
    # a known world point on the wall: project it, look up the rendered depth there
    X = torch.tensor([[4.5, 1.2, 6.0]], dtype=torch.float64)
    Xc = transform_points(invert(pose), X)[0].numpy()
    u, v = K[0, 0] * Xc[0] / Xc[2] + K[0, 2], K[1, 1] * Xc[1] / Xc[2] + K[1, 2]
    assert u < cx and v > cy  # +x is on the left, lower points lower in the image
    assert frame.depth[round(v), round(u)] == pytest.approx(Xc[2], abs=1e-4)


@pytest.mark.parametrize(("i", "j"), [(10, 13), (25, 29)])
def test_depth_pose_intrinsics_consistent_across_frames(scene_dir: Path, i: int, j: int) -> None:
    meta = json.loads((scene_dir / "scene.json").read_text())
    k = meta["intrinsics"]
    pose_i, depth_i = _read(scene_dir, i)
    pose_j, depth_j = _read(scene_dir, j)
    h, w = depth_i.shape
    vv, uu = np.mgrid[0:h, 0:w]
    rays = np.stack([(uu - k["cx"]) / k["fx"], (vv - k["cy"]) / k["fy"], np.ones_like(uu)], -1)
    Xc_i = torch.from_numpy(rays * depth_i[..., None]).reshape(-1, 3)
    Xw = transform_points(pose_i, Xc_i)
    Xc_j = transform_points(invert(pose_j), Xw).numpy()
    z = Xc_j[:, 2]
    u = np.rint(k["fx"] * Xc_j[:, 0] / z + k["cx"]).astype(int)
    v = np.rint(k["fy"] * Xc_j[:, 1] / z + k["cy"]).astype(int)
    inside = (z > 0.1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    assert inside.mean() > 0.3
    err = np.abs(depth_j[v[inside], u[inside]] - z[inside])
    # rounding to a pixel moves a point along sloped surfaces; occlusion edges are rare
    assert np.median(err) < 0.02
    assert np.mean(err < 0.05) > 0.8
    # the same pixels with the pose inverted (world-to-camera read) do not agree
    Xw_wrong = transform_points(invert(pose_i), Xc_i)
    z_wrong = transform_points(invert(pose_j), Xw_wrong).numpy()[:, 2]
    assert np.mean(np.abs(z_wrong - z) < 0.05) < 0.5


def _on_a_surface(points: np.ndarray, tol: float) -> np.ndarray:
    """Whether each world point ``(N, 3)`` lies on a face of one of the scene's boxes."""
    boxes = build_scene(SynthConfig(size=SIZE, texel_m=0.5)).boxes
    lo = np.array([b.lo for b in boxes])[:, None]  # (B, 1, 3)
    hi = np.array([b.hi for b in boxes])[:, None]
    p = points[None]
    within = (p >= lo - tol) & (p <= hi + tol)  # (B, N, 3)
    on = np.zeros(len(points), bool)
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        inside = within[..., others].all(-1)
        plane = (np.abs(p[..., axis] - lo[..., axis]) < tol) | (
            np.abs(p[..., axis] - hi[..., axis]) < tol
        )
        on |= (inside & plane).any(0)
    return on


@pytest.mark.parametrize("i", [0, 17, 39])
def test_back_projected_depth_lies_on_scene_surfaces(scene_dir: Path, i: int) -> None:
    """Depth (z, mm), pose (camera-to-world) and intrinsics as written put every pixel's
    point on a surface of the scene; a 3% focal error, a ray-length reading of the depth or a
    world-to-camera reading of the pose does not."""
    k = json.loads((scene_dir / "scene.json").read_text())["intrinsics"]
    pose, depth = _read(scene_dir, i)
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w]

    def fraction_on(fscale: float = 1.0, ray_length: bool = False, inverted: bool = False):
        fx, fy = k["fx"] * fscale, k["fy"] * fscale
        rays = np.stack([(uu - k["cx"]) / fx, (vv - k["cy"]) / fy, np.ones_like(uu)], -1)
        d = depth / np.linalg.norm(rays, axis=-1) if ray_length else depth
        Xc = torch.from_numpy(rays * d[..., None]).reshape(-1, 3)
        Xw = transform_points(invert(pose) if inverted else pose, Xc)
        # The files' world is the scene's turned by FILE_FROM_SCENE; the surfaces are the scene's.
        Xs = transform_points(invert(FILE_FROM_SCENE), Xw).numpy()
        return _on_a_surface(Xs, tol=0.002).mean()

    assert fraction_on() > 0.99
    assert fraction_on(fscale=1.03) < 0.9
    assert fraction_on(ray_length=True) < 0.9
    assert fraction_on(inverted=True) < 0.5
