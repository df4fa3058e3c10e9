"""World-to-camera, OpenGL and gravity conversions against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given
from scipy.spatial.transform import Rotation

from geoloc.geometry import (
    compose,
    gravity_alignment,
    identity_pose,
    matrix_to_pose,
    mean_camera_up,
    opengl_to_opencv,
    pose_from_translation_quaternion,
    pose_from_world_to_camera,
    pose_to_matrix,
    pose_to_world_to_camera,
    transform_points,
)
from tests.geometry.strategies import poses

S = math.sqrt(0.5)


def _f64(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)


def test_world_to_camera_without_rotation_puts_the_centre_at_minus_t() -> None:
    P = pose_from_world_to_camera(_f64(1, 0, 0, 0), _f64(1, 2, 3))
    np.testing.assert_array_equal(pose_to_matrix(P).numpy()[:3, 3], [-1, -2, -3])
    np.testing.assert_array_equal(pose_to_matrix(P).numpy()[:3, :3], np.eye(3))


def test_world_to_camera_quarter_turn_by_hand() -> None:
    # q = (cos 45, 0, 0, sin 45): R_cw = Rz(90) = [[0, -1, 0], [1, 0, 0], [0, 0, 1]], t = (1, 0, 0).
    # Camera-to-world: R = R_cw^T = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], C = -R_cw^T t = (0, 1, 0).
    P = pose_from_world_to_camera(_f64(S, 0, 0, S), _f64(1, 0, 0))
    T = pose_to_matrix(P).numpy()
    np.testing.assert_allclose(T[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(P.tensor().numpy()[3:], [0, 0, -S, S], atol=1e-15)


def test_world_to_camera_half_turn_about_x_by_hand() -> None:
    # q = (0, 1, 0, 0): R_cw = diag(1, -1, -1), t = (0, 0, 2): the camera sits at (0, 0, 2)
    # and looks back at the origin along -z.
    P = pose_from_world_to_camera(_f64(0, 1, 0, 0), _f64(0, 0, 2))
    T = pose_to_matrix(P).numpy()
    np.testing.assert_allclose(T[:3, :3], np.diag([1, -1, -1]), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0, 0, 2], atol=1e-15)


@given(poses())
def test_world_to_camera_round_trip_and_scipy(P: pp.LieTensor) -> None:
    q_wxyz, t = pose_to_world_to_camera(P)
    assert float(q_wxyz[0]) >= 0
    # Independent reference: invert the 4x4 matrix with numpy, quaternion by scipy.
    T = pose_to_matrix(P).numpy()
    W = np.linalg.inv(T)
    np.testing.assert_allclose(t.numpy(), W[:3, 3], atol=1e-9)
    x, y, z, w = Rotation.from_matrix(W[:3, :3]).as_quat()
    ref = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
    assert min(np.abs(q_wxyz.numpy() - ref).max(), np.abs(q_wxyz.numpy() + ref).max()) < 1e-9
    back = pose_from_world_to_camera(q_wxyz, t)
    np.testing.assert_allclose(pose_to_matrix(back).numpy(), T, atol=1e-9)


def test_world_to_camera_projects_the_centre_to_the_camera_origin() -> None:
    q = _f64(0.3, -0.5, 0.7, 0.1)
    q = q / q.norm()
    P = pose_from_world_to_camera(q, _f64(0.4, -1.0, 2.5))
    centre = P.tensor()[:3]
    R_cw = torch.from_numpy(Rotation.from_quat([*q[1:].tolist(), float(q[0])]).as_matrix())
    np.testing.assert_allclose((R_cw @ centre + _f64(0.4, -1.0, 2.5)).numpy(), 0, atol=1e-14)


def test_world_to_camera_batches_and_rejects_bad_quaternions() -> None:
    q = torch.tensor([[1.0, 0, 0, 0], [0, 1, 0, 0]], dtype=torch.float64)
    assert pose_from_world_to_camera(q, _f64(0, 0, 1)).shape == (2, 7)
    with pytest.raises(
        ValueError, match=r"not a unit quaternion: .* \(first at batch index \(1,\)\)"
    ):
        pose_from_world_to_camera(torch.tensor([[1.0, 0, 0, 0], [0.9, 0, 0, 0]]), _f64(0, 0, 0))
    with pytest.raises(ValueError, match="NaN or infinite"):
        pose_from_world_to_camera(_f64(math.nan, 0, 0, 0), _f64(0, 0, 0))
    # Six significant digits (older COLMAP text files) are still a rotation.
    six = torch.tensor([0.851773, 0.0165051, 0.503764, -0.142941], dtype=torch.float64)
    P = pose_from_world_to_camera(six, _f64(0, 0, 0))
    assert abs(float(P.tensor()[3:].norm()) - 1) < 1e-15


def test_opengl_to_opencv_by_hand() -> None:
    # An OpenGL camera turned 90 degrees about world y looks along -x (its -z axis).
    M = torch.eye(4, dtype=torch.float64)
    M[:3, :3] = torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64)
    M[:3, 3] = _f64(1, 2, 3)
    T = pose_to_matrix(opengl_to_opencv(matrix_to_pose(M))).numpy()
    # x stays, y and z flip: forward (OpenCV z) is world -x, down (OpenCV y) is world -y.
    np.testing.assert_allclose(T[:3, :3], [[0, 0, -1], [0, -1, 0], [-1, 0, 0]], atol=1e-15)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])


@given(poses())
def test_opengl_to_opencv_is_its_own_inverse_and_right_multiplies(P: pp.LieTensor) -> None:
    T = pose_to_matrix(P).numpy()
    np.testing.assert_allclose(
        pose_to_matrix(opengl_to_opencv(P)).numpy(), T @ np.diag([1, -1, -1, 1]), atol=1e-12
    )
    np.testing.assert_allclose(pose_to_matrix(opengl_to_opencv(opengl_to_opencv(P))), T, atol=1e-12)


@pytest.mark.parametrize(
    ("up", "expected"),
    [
        ((0, -1, 0), np.eye(3)),
        ((0, 1, 0), np.diag([1, -1, -1])),  # OpenGL / ARKit world (y up): half a turn about x
        ((0, 0, 1), [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),  # z up: a quarter turn about x
        ((1, 0, 0), [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]),  # x up: a quarter turn about z
    ],
)
def test_gravity_alignment_by_hand(up: tuple[float, ...], expected: object) -> None:
    G = gravity_alignment(_f64(*up))
    R = pose_to_matrix(G).numpy()
    np.testing.assert_allclose(R[:3, :3], expected, atol=1e-15)
    np.testing.assert_array_equal(R[:3, 3], 0)
    np.testing.assert_allclose(transform_points(G, _f64(*up)).numpy(), [0, -1, 0], atol=1e-15)


def test_gravity_alignment_of_any_direction_and_bad_input() -> None:
    up = _f64(0.3, 0.5, -0.2)
    G = gravity_alignment(up)
    np.testing.assert_allclose(transform_points(G, up / up.norm()).numpy(), [0, -1, 0], atol=1e-15)
    with pytest.raises(ValueError, match="zero length"):
        gravity_alignment(_f64(0, 0, 0))


def test_mean_camera_up_of_level_handheld_cameras() -> None:
    # Cameras looking around horizontally in a y-up world (OpenGL converted to OpenCV).
    yaws = torch.linspace(0, 2 * math.pi, 9, dtype=torch.float64)[:-1]
    q = torch.stack(
        [torch.zeros_like(yaws), torch.sin(yaws / 2), torch.zeros_like(yaws), torch.cos(yaws / 2)],
        -1,
    )
    gl = pose_from_translation_quaternion(torch.zeros(8, 3, dtype=torch.float64), q)
    cv = opengl_to_opencv(gl)
    np.testing.assert_allclose(mean_camera_up(cv).numpy(), [0, 1, 0], atol=1e-15)
    level = compose(gravity_alignment(mean_camera_up(cv)), cv)
    np.testing.assert_allclose(mean_camera_up(level).numpy(), [0, -1, 0], atol=1e-15)
    upside = opengl_to_opencv(identity_pose(1, dtype=torch.float64))
    with pytest.raises(ValueError, match="disagree"):
        mean_camera_up(pp.SE3(torch.cat([identity_pose(1).double().tensor(), upside.tensor()])))
