import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import assume, given
from scipy.spatial.transform import Rotation

from geoloc.geometry import compose, error_summary, pose_errors, pose_to_translation_quaternion
from tests.geometry.strategies import poses


@given(poses(), poses())
def test_errors_match_scipy(a, b):
    t_err, r_err = pose_errors(a, b)
    ta, qa = pose_to_translation_quaternion(a)
    tb, qb = pose_to_translation_quaternion(b)
    np.testing.assert_allclose(float(t_err), float(np.linalg.norm(ta - tb)), rtol=1e-12)
    angle = (Rotation.from_quat(qa.numpy()).inv() * Rotation.from_quat(qb.numpy())).magnitude()
    np.testing.assert_allclose(float(r_err), math.degrees(angle), atol=1e-6)


@given(poses(), poses())
def test_errors_are_symmetric(a, b):
    t1, r1 = pose_errors(a, b)
    t2, r2 = pose_errors(b, a)
    assert float(t1) == pytest.approx(float(t2), abs=1e-12)
    assert float(r1) == pytest.approx(float(r2), abs=1e-9)


@given(poses())
def test_errors_are_zero_for_equal_poses(a):
    t, r = pose_errors(a, a)
    assert float(t) == 0.0 and float(r) < 1e-12
    flipped = pp.SE3(torch.cat([a.tensor()[:3], -a.tensor()[3:]]))
    assert float(pose_errors(a, flipped)[1]) < 1e-12


@given(poses(), poses())
def test_errors_are_positive_for_different_poses(a, b):
    ta, qa = pose_to_translation_quaternion(a)
    tb, qb = pose_to_translation_quaternion(b)
    assume(float((ta - tb).norm()) > 1e-9 or float(min((qa - qb).norm(), (qa + qb).norm())) > 1e-6)
    t, r = pose_errors(a, b)
    assert float(t) > 0 or float(r) > 0


@given(poses(), poses(), poses())
def test_errors_do_not_depend_on_the_world_frame(a, b, world):
    t1, r1 = pose_errors(a, b)
    t2, r2 = pose_errors(compose(world, a), compose(world, b))
    assert float(t2) == pytest.approx(float(t1), abs=1e-8)
    assert float(r2) == pytest.approx(float(r1), abs=1e-6)


def test_error_shape_follows_batch():
    a, b = pp.randn_SE3(2, 3), pp.randn_SE3(2, 3)
    t, r = pose_errors(a, b)
    assert t.shape == (2, 3) and r.shape == (2, 3)
    with pytest.raises(ValueError, match="same batch shape"):
        pose_errors(a, pp.randn_SE3(3, 2))


def test_small_rotation_errors_are_exact():
    half = 1e-9
    a = pp.identity_SE3(dtype=torch.float64)
    b = pp.SE3(torch.tensor([0, 0, 0, math.sin(half), 0, 0, math.cos(half)], dtype=torch.float64))
    assert float(pose_errors(a, b)[1]) == pytest.approx(math.degrees(2 * half), rel=1e-12)


def test_summary_medians_means_and_recall():
    t = torch.tensor([0.01, 0.02, 0.2, 1.0])
    r = torch.tensor([1.0, 6.0, 1.0, 1.0])
    s = error_summary(t, r)
    assert s["frames"] == 4
    assert s["median_translation_m"] == pytest.approx(0.11)
    assert s["mean_rotation_deg"] == pytest.approx(2.25)
    assert s["recall"]["5cm_5deg"] == pytest.approx(0.25)
    assert s["recall"]["25cm_2deg"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no frames"):
        error_summary(torch.zeros(0), torch.zeros(0))


def test_summary_max_of_cm_and_deg() -> None:
    t = torch.tensor([0.01, 0.08, 0.02], dtype=torch.float64)  # 1, 8, 2 cm
    r = torch.tensor([3.0, 1.0, 0.5], dtype=torch.float64)
    s = error_summary(t, r)
    assert s["median_max_cm_deg"] == pytest.approx(3.0)  # max per frame: 3, 8, 2
    assert s["mean_max_cm_deg"] == pytest.approx(13 / 3)


def test_summary_counts_infinite_errors_as_failures() -> None:
    inf = math.inf
    t = torch.tensor([0.01, 0.02, inf, inf], dtype=torch.float64)
    r = torch.tensor([1.0, 1.0, inf, inf], dtype=torch.float64)
    s = error_summary(t, r)
    assert s["frames"] == 4 and s["recall"]["5cm_5deg"] == 0.5
    assert s["median_translation_m"] == inf and s["mean_rotation_deg"] == inf  # never nan
    s = error_summary(t[1:], r[1:])  # 0.02, inf, inf
    assert s["median_translation_m"] == inf
    s = error_summary(torch.tensor([0.01, 0.03, 0.04, inf]), torch.tensor([1.0, 1, 1, inf]))
    assert s["median_translation_m"] == pytest.approx(0.035)
    assert s["recall"]["5cm_5deg"] == 0.75
