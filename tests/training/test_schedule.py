"""Learning-rate schedules: the paper's constant rate, cosine decay, linear warm-up."""

from __future__ import annotations

import itertools
import math

import pytest

from geoloc.runtime.config import ConfigError, OptimConfig, config_from_dict
from geoloc.training.schedule import learning_rate


def test_constant_is_the_paper_rate() -> None:
    o = OptimConfig(lr=1e-4)
    assert [learning_rate(o, s, 10) for s in (0, 5, 9)] == [1e-4] * 3


def test_cosine_decays_from_lr_to_zero() -> None:
    o = OptimConfig(lr=2e-3, schedule="cosine")
    rates = [learning_rate(o, s, 100) for s in range(100)]
    assert rates[0] == pytest.approx(2e-3)
    assert rates[50] == pytest.approx(1e-3)
    assert all(a > b for a, b in itertools.pairwise(rates))
    assert 0 < rates[-1] < 1e-6
    assert learning_rate(o, 100, 100) == pytest.approx(0.0)


def test_warmup_ramps_then_follows_the_schedule() -> None:
    o = OptimConfig(lr=1.0, schedule="cosine", warmup_steps=4)
    assert [learning_rate(o, s, 14) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert learning_rate(o, 4, 14) == pytest.approx(1.0)
    assert learning_rate(o, 9, 14) == pytest.approx(0.5 * (1 + math.cos(math.pi / 2)))


def test_bad_schedule_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"optim\.schedule"):
        config_from_dict({"optim": {"schedule": "linear"}})
    with pytest.raises(ConfigError, match=r"optim\.warmup_steps"):
        config_from_dict({"optim": {"warmup_steps": -1}})
