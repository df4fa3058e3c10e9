"""geoloc.geometry.lie: SE(3) exp/log/adjoint/Jacobians against pypose, GTSAM and autograd."""

import math

import gtsam
import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geoloc.geometry import pose_to_matrix
from geoloc.geometry.lie import (
    hat,
    retract,
    se3_adjoint,
    se3_compose,
    se3_exp,
    se3_inverse,
    se3_log,
    se3_right_jacobian_inverse,
    so3_right_jacobian_inverse,
    tangent_from_gtsam,
    tangent_to_gtsam,
)
from tests.geometry.strategies import poses

F64 = torch.float64
# Rotation angles from exactly zero through the series/closed-form switch (0.1 rad) to near pi.
ANGLES = [0.0, 1e-9, 1e-4, 0.0999, 0.1001, 0.5, 2.0, 3.1]


def tangent(angle: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    axis = torch.randn(3, generator=g, dtype=F64)
    rho = torch.randn(3, generator=g, dtype=F64) * 2
    return torch.cat([rho, axis / axis.norm() * angle])


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_matches_gtsam_expmap_and_pypose(angle):
    xi = tangent(angle, 0)
    T = se3_exp(xi)
    expected = gtsam.Pose3.Expmap(tangent_to_gtsam(xi).numpy()).matrix()
    np.testing.assert_allclose(pose_to_matrix(pp.SE3(T)).numpy(), expected, atol=1e-13)
    np.testing.assert_allclose(T.numpy(), pp.se3(xi).Exp().tensor().numpy(), atol=1e-13)


@pytest.mark.parametrize("angle", ANGLES)
def test_log_inverts_exp_and_matches_gtsam_logmap(angle):
    xi = tangent(angle, 1)
    T = se3_exp(xi)
    np.testing.assert_allclose(se3_log(T).numpy(), xi.numpy(), atol=1e-12)
    g = gtsam.Pose3.Logmap(gtsam.Pose3(pose_to_matrix(pp.SE3(T)).numpy()))
    np.testing.assert_allclose(tangent_to_gtsam(se3_log(T)).numpy(), g, atol=1e-12)


def test_gtsam_pip_build_uses_full_expmap_for_retract_and_local():
    # The convention PoseGraph's "se3" model relies on: retract = T Exp(v), local = Log(T^-1 U).
    rng = np.random.default_rng(0)
    T = gtsam.Pose3.Expmap(rng.normal(size=6))
    v = rng.normal(size=6) * 0.7
    np.testing.assert_allclose(
        T.retract(v).matrix(), T.compose(gtsam.Pose3.Expmap(v)).matrix(), atol=1e-14
    )
    U = T.retract(v)
    np.testing.assert_allclose(T.localCoordinates(U), gtsam.Pose3.Logmap(T.between(U)), atol=1e-12)
    np.testing.assert_allclose(T.localCoordinates(U), v, atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_right_jacobian_inverse_matches_autograd(angle):
    xi = tangent(angle, 2)
    T = se3_exp(xi)

    def log_of_perturbed(d):
        return se3_log(se3_compose(T, se3_exp(d)))

    J = torch.autograd.functional.jacobian(log_of_perturbed, torch.zeros(6, dtype=F64))
    np.testing.assert_allclose(se3_right_jacobian_inverse(xi).numpy(), J.numpy(), atol=1e-10)


@pytest.mark.parametrize("angle", ANGLES)
def test_so3_right_jacobian_inverse_is_the_rotation_block(angle):
    xi = tangent(angle, 3)
    np.testing.assert_allclose(
        so3_right_jacobian_inverse(xi[3:]).numpy(),
        se3_right_jacobian_inverse(xi)[3:, 3:].numpy(),
        atol=1e-14,
    )


@settings(max_examples=50)
@given(poses(), st.integers(0, 2**16))
def test_adjoint_moves_perturbations_across(T, seed):
    Tt = T.tensor()
    d = tangent(0.3, seed) * 0.2
    lhs = se3_compose(se3_compose(Tt, se3_exp(d)), se3_inverse(Tt))
    rhs = se3_exp(se3_adjoint(Tt) @ d)
    np.testing.assert_allclose(
        pose_to_matrix(pp.SE3(lhs)).numpy(), pose_to_matrix(pp.SE3(rhs)).numpy(), atol=1e-9
    )


def test_exp_and_log_gradients_are_finite_at_identity():
    xi = torch.zeros(6, dtype=F64, requires_grad=True)
    se3_exp(xi).sum().backward()
    assert torch.isfinite(xi.grad).all()
    T = se3_exp(torch.zeros(6, dtype=F64)).requires_grad_(True)
    se3_log(T).sum().backward()
    assert torch.isfinite(T.grad).all()


def test_gradcheck_exp_log():
    xi = tangent(0.7, 4).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_exp, (xi,))
    T = se3_exp(tangent(0.7, 5)).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_log, (T,))


def test_retract_is_right_multiplication():
    T = se3_exp(tangent(1.0, 6))
    d = tangent(0.2, 7) * 0.1
    np.testing.assert_allclose(
        retract(T, d).numpy(), se3_compose(T, se3_exp(d)).numpy(), atol=1e-15
    )


def test_hat_and_tangent_reordering():
    a, b = torch.randn(2, 3, dtype=F64)
    np.testing.assert_allclose((hat(a) @ b).numpy(), torch.linalg.cross(a, b).numpy(), atol=1e-15)
    xi = torch.arange(6, dtype=F64)
    assert tangent_to_gtsam(xi).tolist() == [3.0, 4.0, 5.0, 0.0, 1.0, 2.0]
    assert tangent_from_gtsam(tangent_to_gtsam(xi)).tolist() == xi.tolist()


def test_float32_exp_log_roundtrip():
    xi = tangent(1.2, 8).float()
    np.testing.assert_allclose(se3_log(se3_exp(xi)).numpy(), xi.numpy(), atol=1e-5)
    assert se3_exp(xi).dtype == torch.float32
    assert math.isclose(float(se3_exp(xi)[3:].norm()), 1.0, rel_tol=1e-6)
