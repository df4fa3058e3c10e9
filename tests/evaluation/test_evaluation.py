"""geoloc eval: every test frame once, PGO on and off, TUM files that evo reads to the same numbers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from evo.core import metrics as evo_metrics
from evo.tools import file_interface

from geoloc.cli import main
from geoloc.data import open_scene
from geoloc.evaluation.evaluator import evaluate
from geoloc.io import read_tum
from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import load_config
from geoloc.runtime.predict import pgo_weights as _pgo_weights
from geoloc.training.loop import train
from tests.workflow import SCENE, eval_argv, write_config

KEYS = ("median_translation_m", "median_rotation_deg", "mean_translation_m", "mean_rotation_deg")


@pytest.fixture(scope="module")
def run_dir(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("evalrun")
    cfg = write_config(tmp / "c.yaml", train={"max_steps": 3, "validate_every": 3})
    train(cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp / "run", progress=False)
    return tmp / "run"


def _eval(run_dir: Path, scene_root: Path, out: Path, *extra: str) -> dict:
    assert main(eval_argv(run_dir, scene_root, out, *extra)) == 0
    return json.loads((out / "metrics.json").read_text())


def test_outputs_and_evo_agreement(run_dir: Path, scene_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    m = _eval(run_dir, scene_root, out, "--pgo", "--attention")
    test = open_scene("7scenes", scene_root, SCENE).sequences("test")
    assert m["frames"] == sum(len(s) for s in test) == 14
    assert set(m["sequences"]) == {"seq-03"} and m["pgo"]["enabled"] is True
    assert m["run"]["checkpoint"].endswith("best.pt")
    assert {"5cm_5deg", "10cm_10deg"} <= set(m["recall"]) and "without_pgo" in m
    lines = (out / "predictions" / "seq-03.txt").read_text().splitlines()
    assert [int(line.split()[0]) for line in lines] == test[0].stamps.tolist()
    for name in (
        "report.md",
        "plots/cdf.png",
        "plots/trajectory_seq-03.png",
        "plots/errors_seq-03.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert len(list((out / "attention").glob("*.png"))) == 2
    report = (out / "report.md").read_text()
    assert "with PGO" in report and "without PGO" in report and "seq-03" in report

    ref = file_interface.read_tum_trajectory_file(str(out / "ground_truth" / "seq-03.txt"))
    est = file_interface.read_tum_trajectory_file(str(out / "predictions" / "seq-03.txt"))
    for relation, unit in (
        (evo_metrics.PoseRelation.translation_part, "translation_m"),
        (evo_metrics.PoseRelation.rotation_angle_deg, "rotation_deg"),
    ):
        ape = evo_metrics.APE(relation)
        ape.process_data((ref, est))
        stats = ape.get_all_statistics()
        for where in (m, m["sequences"]["seq-03"]):
            assert abs(stats["median"] - where[f"median_{unit}"]) < 1e-6
            assert abs(stats["mean"] - where[f"mean_{unit}"]) < 1e-6
    # The ground truth written is the dataset's, in metres.
    gt = np.loadtxt(out / "ground_truth" / "seq-03.txt")[:, 1:4]
    np.testing.assert_allclose(gt, test[0].poses.tensor()[:, :3].numpy(), atol=1e-12)


def test_pgo_off_and_alpha_sweep(run_dir: Path, scene_root: Path, tmp_path: Path) -> None:
    off = _eval(run_dir, scene_root, tmp_path / "off", "--no-pgo")
    assert off["pgo"] == {"enabled": False} and "without_pgo" not in off
    sweep = _eval(run_dir, scene_root, tmp_path / "sweep", "--pgo-alpha", "0", "4")
    # alpha = 0 leaves only the priors: PGO returns the network's poses.
    for k in KEYS:
        assert abs(sweep[k] - off[k]) < 1e-6, k
        assert abs(sweep["without_pgo"][k] - off[k]) < 1e-12
    assert [s["alpha"] for s in sweep["pgo_sweep"]] == [0.0, 4.0]
    strong = sweep["pgo_sweep"][1]
    assert any(abs(strong[k] - off[k]) > 1e-6 for k in KEYS)  # VO edges do move the poses


def test_validation_split(run_dir: Path, scene_root: Path, tmp_path: Path) -> None:
    # The tiny scene has no val split of its own: training held out its last train sequence.
    m = _eval(run_dir, scene_root, tmp_path / "val", "--split", "val", "--no-pgo")
    assert m["run"]["split"] == "val" and m["run"]["test_sequences"] == ["seq-02"]
    assert set(m["sequences"]) == {"seq-02"} and m["frames"] == 14
    seen = _eval(run_dir, scene_root, tmp_path / "train", "--split", "train", "--no-pgo")
    assert seen["run"]["test_sequences"] == ["seq-01"]
    with pytest.raises(ValueError, match="--split: must be 'test', 'val' or 'train', got 'all'"):
        evaluate(
            dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path, run=run_dir, split="all"
        )


def test_eval_errors(run_dir: Path, scene_root: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="not both"):
        evaluate(
            dataset="7scenes",
            root=scene_root,
            scene=SCENE,
            out=tmp_path,
            run=run_dir,
            checkpoint=run_dir / "last.pt",
        )
    with pytest.raises(FileNotFoundError, match="no such run folder"):
        evaluate(dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path, run=tmp_path / "x")
    rc = main(
        [
            "eval",
            "--checkpoint",
            str(run_dir / "last.pt"),
            "--dataset",
            "7scenes",
            "--root",
            str(scene_root),
            "--scene",
            "nope",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 1 and "nope" in capsys.readouterr().err


def test_baseline_eval_refuses_pgo(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(
        tmp_path / "c.yaml", model={"name": "posenet", "options": {}}, train={"max_steps": 1}
    )
    train(
        cfg,
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path / "run",
        model="posenet",
        progress=False,
    )
    with pytest.raises(ValueError, match="no VO head"):
        evaluate(
            dataset="7scenes",
            root=scene_root,
            scene=SCENE,
            out=tmp_path / "e",
            run=tmp_path / "run",
            pgo=True,
        )
    ev = evaluate(
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path / "e",
        run=tmp_path / "run",
        attention=True,
    )
    m = ev.metrics
    assert m["pgo"]["enabled"] is False and m["frames"] == 14
    assert list((tmp_path / "e" / "attention").glob("*.png"))
    assert "![seq-03_frame" in (tmp_path / "e" / "report.md").read_text()
    # What evaluate hands back is what it wrote.
    assert json.loads((tmp_path / "e" / "metrics.json").read_text()) == m
    stamps, poses = read_tum(tmp_path / "e" / "predictions" / "seq-03.txt", stamp_unit="frame")
    seq = ev.sequence_errors()["seq-03"]
    assert np.array_equal(stamps.numpy(), seq.stamps)
    assert np.array_equal(poses.tensor()[:, :3].numpy(), seq.predicted)
    median = m["sequences"]["seq-03"]["median_translation_m"]
    assert float(np.median(seq.translation_m)) == pytest.approx(median, rel=1e-12)


def test_checkpoint_that_does_not_fit_its_config(
    run_dir: Path, scene_root: Path, tmp_path: Path
) -> None:
    state = ck.load_checkpoint(run_dir / "last.pt")
    state["config"]["model"]["width"] = 0.125
    bad = ck.save_checkpoint(
        tmp_path / "bad.pt", {k: v for k, v in state.items() if k not in ("format", "version")}
    )
    with pytest.raises(ck.CheckpointError, match=r"bad\.pt: its model does not fit.*another shape"):
        evaluate(
            dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "e", checkpoint=bad
        )


def test_pgo_edge_weights_follow_the_loss_terms() -> None:
    cfg = load_config()
    full = {
        f"{n}.{p}": torch.tensor(v)
        for n in ("global_distance", "vo_distance", "joint_distance")
        for p, v in (("beta", 1.0), ("gamma", 2.0))
    }
    full["joint_distance.beta"] = torch.tensor(0.0)
    prior, edge = _pgo_weights(cfg, full)
    assert prior == pytest.approx((math.exp(-1), math.exp(-2))) and edge == pytest.approx(
        (1.0, math.exp(-2))
    )
    content = {k: v for k, v in full.items() if not k.startswith("joint")}
    assert _pgo_weights(cfg, content)[1] == pytest.approx((math.exp(-1), math.exp(-2)))
    given = load_config(overrides={"pgo": {"prior_weights": [2, 3], "edge_weights": [4, 5]}})
    assert _pgo_weights(given, full) == ((2.0, 3.0), (4.0, 5.0))
