"""model.uncertainty end to end: every model trains with per-frame scales, geoloc eval reports
their calibration and writes them per frame, and checkpoints without uncertainty still load."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from geoloc.cli import main
from geoloc.evaluation.evaluator import evaluate
from geoloc.runtime import checkpoint as ck
from geoloc.training.loop import train
from tests.workflow import SCENE, eval_argv, write_config


def _train(scene_root: Path, tmp: Path, model: str, **sections: dict) -> Path:
    data = {"steps": 1} if model == "posenet" else {}
    cfg = write_config(
        tmp / f"{model}.yaml",
        model={"name": model, "uncertainty": True},
        train={"max_steps": 2, "validate_every": 2, "checkpoint_every": 2},
        data=data,
        **sections,
    )
    train(cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp / model, progress=False)
    return tmp / model


@pytest.mark.parametrize("model", ["posenet", "mapnet", "lsg"])
def test_every_model_trains_and_reports_calibration(
    model: str, scene_root: Path, tmp_path: Path
) -> None:
    run = _train(scene_root, tmp_path, model)
    ckpt = ck.load_checkpoint(run / "last.pt")
    assert ckpt["config"]["model"]["uncertainty"] is True
    assert any(k.endswith("fc_log_scale.weight") for k in ckpt["model"])
    # the terms on the network's outputs have no learnt pair of their own
    assert "global_distance.beta" not in ckpt["loss"]
    out = tmp_path / "eval"
    assert main(eval_argv(run, scene_root, out)) == 0
    m = json.loads((out / "metrics.json").read_text())
    u = m["uncertainty"]
    for kind in ("translation", "rotation"):
        c = u[kind]
        assert c["median_scale"] > 0
        assert c["nominal_coverage"]["1"] == pytest.approx(1 - math.exp(-1))
        assert 0 <= c["coverage"]["1"] <= c["coverage"]["2"] <= 1
        assert len(c["sparsification"]["curve"]) == 10
        assert c["sparsification"]["curve"][-1] == pytest.approx(c["sparsification"]["random"])
    lines = (out / "uncertainty" / "seq-03.txt").read_text().splitlines()
    rows = [line.split() for line in lines if not line.startswith("#")]
    assert len(rows) == m["frames"] == 14
    assert all(float(r[1]) > 0 and float(r[2]) > 0 for r in rows)
    report = (out / "report.md").read_text()
    assert "## Uncertainty" in report and "plots/sparsification.png" in report
    assert (out / "plots" / "scale_vs_error.png").stat().st_size > 0
    if model == "lsg":  # PGO on (full): every frame and edge weighed by its own scales
        assert m["pgo"]["enabled"] and m["pgo"]["per_frame_weights"] is True
        assert m["pgo"]["prior_weights"] == m["pgo"]["edge_weights"] == "per frame"


def test_scales_match_the_log_scales(scene_root: Path, tmp_path: Path) -> None:
    """b_t = e^{s_t} (7-Scenes translations are not normalized), b_r = 2 e^{s_r} in degrees."""
    run = _train(scene_root, tmp_path, "posenet")
    ev = evaluate(
        dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "e", run=run, plots=False
    )
    assert ev.scales is not None
    b_t, b_r = ev.scales["seq-03"]
    s = ev.predictions["seq-03"].log_scale
    assert s is not None and s.shape == (14, 2)
    torch.testing.assert_close(b_t, torch.exp(s[:, 0]))
    torch.testing.assert_close(b_r, 2 * torch.exp(s[:, 1]) * 180 / math.pi)


def test_without_uncertainty_nothing_changes(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 1, "validate_every": 1})
    train(cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "r", progress=False)
    ckpt = ck.load_checkpoint(tmp_path / "r" / "last.pt")
    assert not any("fc_log_scale" in k for k in ckpt["model"])
    # a checkpoint saved before the key existed reads as uncertainty off
    del ckpt["config"]["model"]["uncertainty"]
    torch.save(ckpt, tmp_path / "old.pt")
    ev = evaluate(
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path / "e",
        checkpoint=tmp_path / "old.pt",
        plots=False,
    )
    assert "uncertainty" not in ev.metrics and ev.scales is None
    assert not (tmp_path / "e" / "uncertainty").exists()
