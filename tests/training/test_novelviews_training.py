"""Training with data.novel_views on a synthetic scene, and the refusal for scenes without depth."""

from __future__ import annotations

from pathlib import Path

import pytest

from geoloc.cli import main
from geoloc.training.loop import train
from tests.data.fixtures import write_cambridge
from tests.workflow import SCENE, train_argv, write_config

NOVEL_VIEWS = {
    "probability": 1.0,
    "max_translation_m": 0.1,
    "max_rotation_deg": 5.0,
    "min_valid_fraction": 0.5,
}


def test_training_with_novel_views_runs_and_records_the_option(scene_root: Path, tmp_path: Path):
    cfg = write_config(tmp_path / "nv.yaml", train={"max_steps": 3, "validate_every": 3})
    text = cfg.read_text().replace("data:\n", f"data:\n  novel_views: {NOVEL_VIEWS}\n", 1)
    cfg.write_text(text)
    r = train(
        cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "run", progress=False
    )
    assert r.step == 3
    assert r.config.data.novel_views.probability == 1.0


def test_a_scene_without_depth_refuses_novel_views_by_dataset(tmp_path: Path, capsys):
    write_cambridge(tmp_path / "data", "court", {"seq1": 6, "seq3": 6}, {"seq2": 6})
    cfg = write_config(tmp_path / "nv.yaml")
    cfg.write_text(cfg.read_text().replace("data:\n", f"data:\n  novel_views: {NOVEL_VIEWS}\n", 1))
    argv = train_argv(tmp_path / "data", cfg, tmp_path / "run", scene="court", dataset="cambridge")
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "the cambridge dataset has no depth maps" in err and "data.novel_views" in err


@pytest.mark.parametrize("key,value", [("probability", 2.0), ("min_valid_fraction", 1.0)])
def test_out_of_range_options_are_named(tmp_path: Path, key: str, value: float):
    cfg = write_config(tmp_path / "nv.yaml")
    cfg.write_text(
        cfg.read_text().replace("data:\n", f"data:\n  novel_views: {{{key}: {value}}}\n", 1)
    )
    from geoloc.runtime.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=f"data.novel_views.{key}"):
        load_config(cfg)
