"""Per-frame scales leave geoloc with every pose: offline (as geoloc eval's), in a stream, in
frames.jsonl; fixed-lag PGO of such a model weighs the window by its predicted scales."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from geoloc import Relocalizer
from geoloc.evaluation.evaluator import evaluate
from geoloc.localize.frames import list_images
from tests.localize.conftest import TEST_SEQUENCE
from tests.workflow import SCENE


def test_offline_scales_are_evals(
    uncertainty_run: Path, scene_root: Path, sequence_dir: Path, tmp_path: Path
) -> None:
    ev = evaluate(
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path / "e",
        run=uncertainty_run,
        plots=False,
    )
    assert ev.scales is not None
    b_t, b_r = ev.scales[TEST_SEQUENCE]
    reloc = Relocalizer.from_checkpoint(uncertainty_run)
    traj = reloc.localize(list_images(sequence_dir))
    np.testing.assert_allclose([f.translation_scale_m for f in traj.frames], b_t.numpy(), rtol=1e-5)
    np.testing.assert_allclose([f.rotation_scale_deg for f in traj.frames], b_r.numpy(), rtol=1e-5)
    traj.write(tmp_path / "out", plot=False)
    rows = [
        json.loads(line) for line in (tmp_path / "out" / "frames.jsonl").read_text().splitlines()
    ]
    assert all(r["translation_scale_m"] > 0 and r["rotation_scale_deg"] > 0 for r in rows)


def test_stream_gives_scales_and_weighted_pgo(uncertainty_run: Path, sequence_dir: Path) -> None:
    reloc = Relocalizer.from_checkpoint(uncertainty_run, pgo=True)
    images = list_images(sequence_dir)
    offline = reloc.localize(images)
    session = reloc.stream(mode="window", pgo=True)
    frames = [session.push(p) for p in images]
    assert all(f.ok and f.translation_scale_m is not None for f in frames)
    assert frames[-1].pgo not in ("off", "")
    # a frame whose window is the offline tiling's clip end gets the same network scale
    last = offline.frames[-1]
    np.testing.assert_allclose(frames[-1].translation_scale_m, last.translation_scale_m, rtol=1e-4)


def test_without_uncertainty_the_scales_are_null(lsg_run: Path, sequence_dir: Path) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frame = reloc.stream().push(list_images(sequence_dir)[0])
    assert frame.translation_scale_m is None and frame.to_json()["rotation_scale_deg"] is None
