"""Calibration metrics on constructed cases: a perfect ranking gives the oracle curve, a constant
predictor the random one, exact exponential residuals the nominal coverage."""

from __future__ import annotations

import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from geoloc.evaluation.calibration import (
    FRACTIONS,
    NOMINAL_COVERAGE,
    calibration,
    l1_residuals,
    sparsification,
    spearman,
)
from geoloc.geometry import logq_to_pose
from geoloc.runtime.scales import frame_scales


def test_a_perfect_ranking_gives_the_oracle_curve() -> None:
    rng = np.random.default_rng(0)
    error = rng.exponential(size=500)
    s = sparsification(np.log(error) * 3 + 1, error)  # any increasing function of the error
    assert s["curve"] == s["oracle"] and s["ause"] == 0
    assert s["oracle"][0] < s["oracle"][-1] == s["random"] == pytest.approx(np.median(error))
    assert s["ause_random"] > 0


def test_a_constant_predictor_gives_the_random_curve() -> None:
    error = np.random.default_rng(1).exponential(size=300)
    s = sparsification(np.full(300, 0.7), error)
    assert s["curve"] == [s["random"]] * len(FRACTIONS)
    assert s["ause"] == pytest.approx(s["ause_random"])
    assert spearman(np.full(300, 0.7), error) is None


def test_a_reversed_ranking_is_worse_than_random() -> None:
    error = np.random.default_rng(2).exponential(size=300)
    s = sparsification(-error, error)
    assert s["ause"] > s["ause_random"] and s["curve"][0] > s["random"]


def test_the_curve_keeps_the_most_confident_fraction() -> None:
    error = np.arange(1.0, 11.0)  # ten frames, scale = error: x % keeps the x/10 smallest
    s = sparsification(error, error)
    assert s["curve"] == [float(np.median(error[:k])) for k in range(1, 11)]


def test_exact_exponential_residuals_give_the_nominal_coverage() -> None:
    rng = np.random.default_rng(3)
    scale = np.exp(rng.normal(size=200_000))
    residual = rng.exponential(scale)
    c = calibration(scale, residual, residual)
    for k, nominal in NOMINAL_COVERAGE.items():
        assert c["coverage"][k] == pytest.approx(nominal, abs=0.005)
    assert NOMINAL_COVERAGE == {"1": 1 - math.exp(-1), "2": 1 - math.exp(-2)}
    assert c["spearman"] > 0.3  # larger scales, larger residuals


@given(st.lists(st.integers(0, 5), min_size=3, max_size=40), st.randoms())
def test_spearman_is_scipys(values: list[int], rnd) -> None:
    a = np.asarray(values, float)
    b = np.asarray([rnd.randint(0, 4) for _ in values], float)
    ours = spearman(a, b)
    if a.std() == 0 or b.std() == 0:
        assert ours is None
    else:
        assert ours == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)


def test_scales_in_metres_and_degrees() -> None:
    s = torch.tensor([[math.log(0.1), math.log(0.01)]])
    b_t, b_r = frame_scales(s, torch.tensor([2.0, 2.0, 2.0]))
    assert float(b_t) == pytest.approx(0.2)  # e^{s_t} normalized units, 2 m each
    assert float(b_r) == pytest.approx(2 * 0.01 * 180 / math.pi)  # rotation vector = 2 log q
    assert float(frame_scales(s)[0]) == pytest.approx(0.1)


def test_l1_residuals() -> None:
    gt = logq_to_pose(torch.zeros(1, 6, dtype=torch.float64))
    pred = logq_to_pose(torch.tensor([[0.1, -0.2, 0.05, 0.0, 0.0, 0.01]], dtype=torch.float64))
    t, r = l1_residuals(pp.SE3(pred.tensor()), gt)
    assert float(t) == pytest.approx(0.35)
    assert float(r) == pytest.approx(2 * 0.01 * 180 / math.pi)  # the rotation angle here
