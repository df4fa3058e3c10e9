"""``geoloc eval --map``: the headline poses are the library's refinement of eval's own
predictions (and, with ``--map-fusion``, their fusion with the network's VO), with a
``refinement`` block in metrics.json and one line per frame in refinement/SEQ.jsonl."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pypose as pp
import pytest
import torch

from geoloc import Relocalizer
from geoloc.cli import main
from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.io import read_tum
from geoloc.mapping import (
    REASONS,
    FrameRefinement,
    Refiner,
    SceneMap,
    refine_and_fuse,
    refine_frames,
)
from tests.mapping.conftest import SCENE
from tests.workflow import eval_argv


def _eval(run: Path, root: Path, out: Path, *extra: str) -> dict:
    assert main(eval_argv(run, root, out, *extra, scene=SCENE)) == 0
    return json.loads((out / "metrics.json").read_text())


def test_eval_map_refines_evals_own_predictions(
    lsg_run: Path, map_root: Path, saved_map: Path, tmp_path: Path
) -> None:
    plain = _eval(lsg_run, map_root, tmp_path / "plain")
    m = _eval(lsg_run, map_root, tmp_path / "map", "--map", str(saved_map))
    seq = open_scene("7scenes", map_root, SCENE).raw_sequences("test")[0]
    stamps, priors = read_tum(
        tmp_path / "plain" / "predictions" / f"{seq.name}.txt", stamp_unit="frame"
    )
    want = refine_frames(Refiner(SceneMap.load(saved_map)), seq.image_paths, priors)
    got_stamps, got = read_tum(
        tmp_path / "map" / "predictions" / f"{seq.name}.txt", stamp_unit="frame"
    )
    assert torch.equal(got_stamps, stamps)
    expected = torch.stack([r.pose.tensor() for r in want])
    torch.testing.assert_close(got.tensor(), expected, atol=1e-9, rtol=0)
    # headline: the refined poses; before refinement: eval's own figures
    gt = seq.poses.double()
    assert m["median_translation_m"] == pytest.approx(
        summarize({seq.name: frame_errors(pp.SE3(expected), gt)})["median_translation_m"]
    )
    for key in ("median_translation_m", "mean_rotation_deg", "frames"):
        assert m["without_map"][key] == pytest.approx(plain[key])
    block = m["refinement"]
    assert block["frames"] == len(seq) and block["refined"] == sum(r.refined for r in want)
    assert set(block["reasons"]) == set(REASONS)
    assert block["refined"] + sum(block["reasons"].values()) == len(seq)
    assert block["map"] == str(saved_map) and block["fusion"] is False
    assert block["sequences"][seq.name]["refined"] == block["refined"]
    lines = (tmp_path / "map" / "refinement" / f"{seq.name}.jsonl").read_text().splitlines()
    records = [json.loads(x) for x in lines]
    assert [x["stamp"] for x in records] == stamps.tolist()
    assert [x["reason"] for x in records] == [r.reason for r in want]
    assert [x["inliers"] for x in records] == [r.inliers for r in want]


def test_eval_map_fusion_is_the_library_fusion(
    lsg_run: Path, map_root: Path, saved_map: Path, tmp_path: Path
) -> None:
    _eval(lsg_run, map_root, tmp_path / "plain")
    m = _eval(lsg_run, map_root, tmp_path / "fused", "--map", str(saved_map), "--map-fusion")
    assert m["refinement"]["fusion"] is True and "fusion" in m["refinement"]["ms_per_frame"]
    seq = open_scene("7scenes", map_root, SCENE).raw_sequences("test")[0]
    _, priors = read_tum(tmp_path / "plain" / "predictions" / f"{seq.name}.txt", stamp_unit="frame")
    refiner = Refiner(SceneMap.load(saved_map))
    refined = refine_frames(refiner, seq.image_paths, priors)
    net = Relocalizer.from_checkpoint(lsg_run, pgo=False).network_sequence(seq.image_paths)

    def again(i: int, prior: pp.LieTensor) -> FrameRefinement:
        return refiner.refine(read_image(seq.image_paths[i]), prior)

    want = refine_and_fuse(again, refined, priors, net.chains).poses
    _, got = read_tum(tmp_path / "fused" / "predictions" / f"{seq.name}.txt", stamp_unit="frame")
    # the same graph; the network's VO from one pass over clips and bridges against two
    torch.testing.assert_close(got.tensor(), want.tensor(), atol=1e-4, rtol=0)


def test_eval_map_refusals(
    lsg_run: Path, map_root: Path, saved_map: Path, tmp_path: Path, capsys
) -> None:
    other = tmp_path / "other"
    shutil.copytree(saved_map, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["scene"]["scene"] = "chess"
    (other / "manifest.json").write_text(json.dumps(manifest))
    assert main(eval_argv(lsg_run, map_root, tmp_path / "a", "--map", str(other), scene=SCENE)) == 1
    assert "a map of scene 'chess', not of 'room'" in capsys.readouterr().err
    assert main(eval_argv(lsg_run, map_root, tmp_path / "b", "--map-fusion", scene=SCENE)) == 1
    assert "--map-fusion needs a map" in capsys.readouterr().err
