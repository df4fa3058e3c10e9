"""Test-time PGO of a model with uncertainty: each frame's prior and each VO edge weighed by its
own predicted scales, so that a frame the network is unsure of follows its neighbours' VO."""

from __future__ import annotations

import math

import pypose as pp
import pytest
import torch

from geoloc.geometry import consecutive_relative_poses, logq_to_pose
from geoloc.runtime.config import ConfigError, PGOConfig, config_from_dict
from geoloc.runtime.predict import (
    ClipPredictions,
    per_frame_weights,
    pgo_weights,
    refine_with_pgo,
    resolve_weights,
)


def _clips(unsure: float) -> tuple[ClipPredictions, pp.LieTensor]:
    """One clip of 5 frames along x; frame 2's prior is 1 m off, with log-scale ``unsure``."""
    truth = torch.zeros(1, 5, 6, dtype=torch.float64)
    truth[0, :, 0] = torch.arange(5.0)
    gt = logq_to_pose(truth)
    noisy = truth.clone()
    noisy[0, 2, 1] += 1.0
    scales = torch.full((1, 5, 2), -3.0, dtype=torch.float64)
    scales[0, 2] = unsure
    clips = ClipPredictions(
        global_poses=logq_to_pose(noisy),
        relative_poses=consecutive_relative_poses(gt),
        global_log_scale=scales,
        relative_log_scale=torch.full((1, 4, 2), -3.0, dtype=torch.float64),
    )
    return clips, gt


def test_per_frame_weights_are_the_predicted_ones() -> None:
    clips, _ = _clips(unsure=1.0)
    prior, edge = resolve_weights(clips, None, None, per_frame=True)
    assert isinstance(prior, torch.Tensor) and prior.shape == (1, 5, 2)
    torch.testing.assert_close(prior, torch.exp(-clips.global_log_scale))
    assert isinstance(edge, torch.Tensor) and edge.shape == (1, 4, 2)
    pair, _ = resolve_weights(clips, None, None, per_frame=False)
    assert pair == pytest.approx(
        tuple(math.exp(-float(m)) for m in clips.global_log_scale.mean((0, 1)))
    )


ITERATIONS = PGOConfig(alpha=1.0, max_iterations=100)


def test_an_unsure_frame_follows_its_neighbours() -> None:
    clips, gt = _clips(unsure=2.0)  # frame 2: weight e^-2 against e^3 for the others
    refined, _ = refine_with_pgo(
        clips, ITERATIONS, prior_weights=None, edge_weights=None, per_frame=True
    )
    off = (refined.tensor()[0, :, :3] - gt.tensor()[0, :, :3]).norm(dim=-1)
    assert float(off[2]) < 0.05  # pulled back onto the chain from about 1 m
    # one pair for every frame (their mean) leaves it far off, and drags the others
    flat, _ = refine_with_pgo(
        clips, ITERATIONS, prior_weights=None, edge_weights=None, per_frame=False
    )
    flat_off = (flat.tensor()[0, :, :3] - gt.tensor()[0, :, :3]).norm(dim=-1)
    assert float(flat_off.max()) > 5 * float(off.max())


def test_the_config_switch() -> None:
    base = {"model": {"name": "lsg", "uncertainty": True}}
    assert per_frame_weights(config_from_dict(base))
    off = config_from_dict({**base, "pgo": {"per_frame_weights": False}})
    assert not per_frame_weights(off)
    assert per_frame_weights(config_from_dict({})) is False
    with pytest.raises(ConfigError, match="per_frame_weights"):
        config_from_dict({"pgo": {"per_frame_weights": True}})
    # per frame: no learnt pair is read (L_joint's is there, but the scales decide)
    state = {"joint_distance.beta": torch.tensor(0.0), "joint_distance.gamma": torch.tensor(3.0)}
    assert pgo_weights(config_from_dict(base), state) == (None, None)
    assert pgo_weights(off, state) == (None, (1.0, math.exp(-3.0)))
