"""Refinement of a prior against a depth map: accuracy, the failure reasons, the summary,
and that a frame's result depends on that frame alone (what a stream needs)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pypose as pp
import pytest
import torch

from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.geometry import compose, logq_to_pose, pose_errors
from geoloc.mapping import (
    REASONS,
    STAGES,
    RefineOptions,
    Refiner,
    RetrievalOptions,
    refine_frames,
    refinement_summary,
)
from tests.mapping.conftest import SCENE

# Frame 53 of the test sequence sees the room's corner (depths vary): PnP is well posed. A
# view of one flat wall at 160x120 leaves a rotation-translation ambiguity of a few cm.
FRAME = 53
OPTIONS = RefineOptions(retrieval=RetrievalOptions(frames=8))


def _offset(metres: float, degrees: float) -> pp.LieTensor:
    half = math.radians(degrees) / 2  # a log quaternion is half the rotation vector
    return logq_to_pose(torch.tensor([metres, 0, 0, 0, half, 0], dtype=torch.float64))


@pytest.fixture(scope="module")
def test_seq(map_root: Path):
    return open_scene("7scenes", map_root, SCENE).raw_sequences("test")[0]


def test_a_prior_30cm_10deg_off_is_refined_to_2cm_half_a_degree(depth_map, test_seq) -> None:
    gt = test_seq.poses.double()[FRAME]
    prior = compose(gt, _offset(0.3, 10.0))
    t0, r0 = pose_errors(prior, gt)
    assert float(t0) == pytest.approx(0.3) and float(r0) == pytest.approx(10.0)
    fr = Refiner(depth_map, OPTIONS).refine(read_image(test_seq.image_paths[FRAME]), prior)
    t, r = pose_errors(fr.pose, gt)
    assert fr.refined and fr.reason is None
    assert float(t) < 0.02 and float(r) < 0.5
    assert fr.inliers >= OPTIONS.min_inliers and 0 < fr.inlier_ratio <= 1
    assert fr.reprojection_px < OPTIONS.pnp.threshold_px
    assert set(fr.ms) == set(STAGES)


def test_failures_keep_the_prior_and_say_why(depth_map, test_seq) -> None:
    gt = test_seq.poses.double()[FRAME]
    image = read_image(test_seq.image_paths[FRAME])
    prior = compose(gt, _offset(0.3, 10.0))
    cases = {
        "too few matches": (np.full_like(image, 128), RefineOptions()),
        "too few inliers": (image, RefineOptions(min_inliers=10_000)),
        "outside the gate": (image, RefineOptions(gate_m=0.1)),
    }
    for reason, (img, options) in cases.items():
        fr = Refiner(depth_map, options).refine(img, prior)
        assert not fr.refined and fr.reason == reason
        assert torch.equal(fr.pose.tensor(), prior.tensor())
        assert fr.record()["reason"] == reason and fr.record()["refined"] is False


def test_the_gate_widens_with_the_priors_uncertainty(depth_map, test_seq) -> None:
    gt = test_seq.poses.double()[FRAME]
    image = read_image(test_seq.image_paths[FRAME])
    prior = compose(gt, _offset(0.3, 10.0))
    refiner = Refiner(depth_map, RefineOptions(gate_m=0.1, retrieval=OPTIONS.retrieval))
    assert refiner.refine(image, prior).reason == "outside the gate"
    assert refiner.refine(image, prior, prior_scale=(0.2, 5.0)).refined


def test_a_query_of_another_aspect_is_refused(depth_map) -> None:
    with pytest.raises(ValueError, match="query image 100x100: not of the map's aspect"):
        Refiner(depth_map).refine(np.zeros((100, 100, 3), np.uint8), depth_map.pose_tensor()[0])


def test_each_frame_depends_on_itself_alone(depth_map, test_seq) -> None:
    """A stream refines frame t as it arrives: the result must not depend on other frames."""
    refiner = Refiner(depth_map, OPTIONS)
    priors = compose(test_seq.poses.double()[40:46], _offset(0.1, 3.0))
    paths = test_seq.image_paths[40:46]
    forward = refine_frames(refiner, paths, priors)
    alone = Refiner(depth_map, OPTIONS).refine(read_image(paths[3]), priors[3])
    backward = refine_frames(refiner, paths[::-1], priors[range(5, -1, -1)])[::-1]
    for a, b in zip(forward, backward, strict=True):
        assert torch.equal(a.pose.tensor(), b.pose.tensor()) and a.inliers == b.inliers
    assert torch.equal(forward[3].pose.tensor(), alone.pose.tensor())
    with pytest.raises(ValueError, match=r"6 images for 5 priors|more images than the 5 priors"):
        refine_frames(refiner, paths, priors[:5])


def test_summary_counts_reasons_and_stages(depth_map, test_seq) -> None:
    refiner = Refiner(depth_map, OPTIONS)
    gt = test_seq.poses.double()
    images = [read_image(p) for p in test_seq.image_paths[50:56]]
    results = refine_frames(refiner, images, compose(gt[50:56], _offset(0.05, 1.0)))
    results.append(refiner.refine(np.full_like(images[0], 128), gt[50]))
    s = refinement_summary(results)
    assert s["frames"] == 7 and s["refined"] == sum(r.refined for r in results)
    assert s["refined_fraction"] == pytest.approx(s["refined"] / 7)
    assert set(s["reasons"]) == set(REASONS) and s["reasons"]["too few matches"] >= 1
    assert sum(s["reasons"].values()) == 7 - s["refined"]
    assert set(s["ms_per_frame"]) == {*STAGES, "total"}
    assert s["ms_per_frame"]["total"] == pytest.approx(sum(s["ms_per_frame"][k] for k in STAGES))
    assert s["inliers"]["min"] >= OPTIONS.min_inliers
