"""Fixtures: a small synthetic scene at 160x120 (SIFT finds too little at the engine's 64x48)
and its depth map, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.mapping import SceneMap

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
