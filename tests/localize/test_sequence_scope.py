"""Relocalizer offline with ``pgo.scope: sequence`` (and a robust kernel) gives eval's poses,
with one pair of weights or (a model with uncertainty) per-frame weights."""

from __future__ import annotations

from pathlib import Path

import pypose as pp
import pytest
import torch

from geoloc import Relocalizer
from geoloc.evaluation.evaluator import evaluate
from geoloc.io import read_tum
from geoloc.localize.frames import list_images
from tests.localize.conftest import TEST_SEQUENCE
from tests.localize.test_offline import assert_same_poses
from tests.workflow import SCENE

OPTIONS = {"scope": "sequence", "robust": "cauchy", "robust_scale": 6.0, "max_iterations": 300}


@pytest.mark.parametrize("run_name", ["lsg_run", "skip_run", "uncertainty_run"])
def test_sequence_scope_offline_equals_eval(
    run_name: str, request, scene_root: Path, sequence_dir: Path, tmp_path: Path
) -> None:
    run = request.getfixturevalue(run_name)
    m = evaluate(
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path,
        run=run,
        pgo=True,
        overrides={"pgo": OPTIONS},
        plots=False,
    ).metrics
    stamps, want = read_tum(tmp_path / "predictions" / f"{TEST_SEQUENCE}.txt", stamp_unit="frame")
    reloc = Relocalizer.from_checkpoint(run, pgo=True, overrides={"pgo": OPTIONS})
    got = reloc.localize(list_images(sequence_dir), stamps)
    assert torch.equal(got.stamps, stamps) and len(got.frames) == m["frames"]
    assert_same_poses(got.poses, want)
    assert m["pgo"]["windows"] == reloc.skip  # one chain per interleaved subsequence
    assert m["pgo"]["per_frame_weights"] == (run_name == "uncertainty_run")
    assert all(f.pgo == "converged" for f in got.frames)
    clip = Relocalizer.from_checkpoint(run, pgo=True).localize(list_images(sequence_dir), stamps)
    assert not torch.allclose(clip.poses.tensor(), got.poses.tensor())


def test_network_sequence_gives_the_raw_poses_and_metric_vo_chains(
    skip_run: Path, posenet_run: Path, sequence_dir: Path
) -> None:
    images = list_images(sequence_dir)
    reloc = Relocalizer.from_checkpoint(skip_run, pgo=False)
    net = reloc.network_sequence(images)
    offline = reloc.localize(images)
    raw = pp.SE3(torch.stack([f.raw_pose.tensor() for f in offline.frames]))
    assert_same_poses(net.poses, raw)
    # skip 2: two interleaved chains, every frame in one, one edge per consecutive pair
    assert [c.tolist() for c, _ in net.chains] == [
        list(range(r, len(images), reloc.skip)) for r in range(reloc.skip)
    ]
    for idx, edges in net.chains:
        assert edges.tensor().shape == (len(idx) - 1, 7)
    assert net.sigmas is None
    with pytest.raises(ValueError, match="model posenet predicts no relative poses"):
        Relocalizer.from_checkpoint(posenet_run).network_sequence(images)
