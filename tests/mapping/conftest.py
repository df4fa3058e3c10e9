"""Fixtures: a small synthetic scene at 160x120 (SIFT finds too little at the engine's 64x48),
its depth map (in memory and saved) and a tiny SeqRelocNet trained on it in two steps, built
once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.mapping import SceneMap
from geoloc.training.loop import train
from tests.workflow import write_config

SCENE = "room"
CONFIG = SynthConfig(
    name=SCENE, seed=3, size=(160, 120), train_seqs=1, test_seqs=1, val_seqs=0, frames=60
)


@pytest.fixture(scope="session")
def map_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("mapscene")
    synthesize_scene(root, CONFIG)
    return root


@pytest.fixture(scope="session")
def depth_map(map_root: Path) -> SceneMap:
    return SceneMap.build("7scenes", map_root, SCENE, every=1)


@pytest.fixture(scope="session")
def saved_map(depth_map: SceneMap, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return depth_map.save(tmp_path_factory.mktemp("savedmap") / "map")


@pytest.fixture(scope="session")
def lsg_run(map_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """SeqRelocNet full (configs/tiny.yaml, clips of 3) on the scene at 160x120, two steps."""
    tmp = tmp_path_factory.mktemp("maprun")
    cfg = write_config(tmp / "c.yaml", train={"max_steps": 2, "validate_every": 2})
    text = cfg.read_text().replace("shorter_side: 48", "shorter_side: 120")
    cfg.write_text(text.replace("validation: holdout", "validation: none"))
    train(cfg, dataset="7scenes", root=map_root, scene=SCENE, out=tmp / "run", progress=False)
    return tmp / "run"
