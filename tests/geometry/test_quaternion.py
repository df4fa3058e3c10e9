import math

import numpy as np
import torch
from hypothesis import given
from scipy.spatial.transform import Rotation, Slerp

from geoloc.geometry.quaternion import (
    quaternion_canonical,
    quaternion_exp,
    quaternion_from_matrix,
    quaternion_log,
    quaternion_multiply,
    quaternion_rotate,
    quaternion_slerp,
    quaternion_to_matrix,
    quaternion_wxyz_to_xyzw,
    quaternion_xyzw_to_wxyz,
)
from tests.geometry.strategies import quaternions


@given(quaternions())
def test_matrix_matches_scipy(q):
    expected = Rotation.from_quat(q.numpy()).as_matrix()  # scipy is scalar-last, like geoloc
    np.testing.assert_allclose(quaternion_to_matrix(q).numpy(), expected, atol=1e-12)


@given(quaternions())
def test_from_matrix_inverts_to_matrix(q):
    back = quaternion_from_matrix(quaternion_to_matrix(q))
    np.testing.assert_allclose(back.numpy(), quaternion_canonical(q).numpy(), atol=1e-10)
    assert float(back[3]) >= 0


@given(quaternions(), quaternions())
def test_multiply_matches_scipy(a, b):
    expected = (Rotation.from_quat(a.numpy()) * Rotation.from_quat(b.numpy())).as_quat()
    got = quaternion_multiply(a, b).numpy()
    # q and -q are the same rotation; near w = 0 the two libraries may pick either sign.
    gap = min(np.abs(got - expected).max(), np.abs(got + expected).max())
    assert gap < 1e-12


@given(quaternions())
def test_rotate_matches_matrix(q):
    x = torch.tensor([0.3, -1.2, 2.5], dtype=torch.float64)
    np.testing.assert_allclose(
        quaternion_rotate(q, x).numpy(), (quaternion_to_matrix(q) @ x).numpy(), atol=1e-12
    )


@given(quaternions())
def test_log_is_half_the_rotation_vector(q):
    rotvec = Rotation.from_quat(q.numpy()).as_rotvec()
    log = quaternion_log(q).numpy()
    # At exactly 180 degrees the rotation vector's sign is a convention; compare lengths there.
    if float(q[3]) == 0.0:
        np.testing.assert_allclose(np.linalg.norm(log), math.pi / 2, atol=1e-9)
    else:
        np.testing.assert_allclose(log, rotvec / 2, atol=1e-12)


@given(quaternions())
def test_exp_inverts_log(q):
    back = quaternion_exp(quaternion_log(q))
    np.testing.assert_allclose(back.numpy(), quaternion_canonical(q).numpy(), atol=1e-12)


def test_log_exact_near_identity():
    q = torch.tensor([1e-9, -2e-9, 3e-10, 1.0], dtype=torch.float64)
    q = q / q.norm()
    np.testing.assert_allclose(quaternion_log(q).numpy(), q[:3].numpy(), rtol=1e-12)
    u = torch.tensor([1e-9, 0.0, -1e-9], dtype=torch.float64)
    np.testing.assert_allclose(quaternion_exp(u)[:3].numpy(), u.numpy(), rtol=1e-12)


def test_orders_round_trip():
    q = torch.tensor([0.1, 0.2, 0.3, 0.9])
    assert torch.equal(quaternion_xyzw_to_wxyz(q), torch.tensor([0.9, 0.1, 0.2, 0.3]))
    assert torch.equal(quaternion_wxyz_to_xyzw(quaternion_xyzw_to_wxyz(q)), q)


def test_canonical_breaks_ties_at_half_turn():
    q = torch.tensor([0.0, -1.0, 0.0, 0.0], dtype=torch.float64)
    assert torch.equal(
        quaternion_canonical(q), torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64)
    )
    assert torch.equal(quaternion_canonical(-q), quaternion_canonical(q))


@given(quaternions(), quaternions())
def test_slerp_matches_scipy(a, b):
    taus = np.array([0.0, 0.25, 0.5, 1.0])
    # scipy's Slerp also takes the shorter arc.
    key = Rotation.from_quat(np.stack([a.numpy(), b.numpy()]))
    expected = Slerp([0.0, 1.0], key)(taus)
    got = quaternion_slerp(a.expand(4, 4), b.expand(4, 4), torch.from_numpy(taus))
    angle = (Rotation.from_quat(got.numpy()).inv() * expected).magnitude()
    # At an exact half-turn the shorter arc is not unique.
    if (
        Rotation.from_quat(a.numpy()).inv() * Rotation.from_quat(b.numpy())
    ).magnitude() < math.pi - 1e-6:
        np.testing.assert_allclose(angle, 0.0, atol=1e-9)
