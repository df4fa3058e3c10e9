"""Fixtures: the engine tests' tiny synthetic scene and tiny runs trained on it in a few steps.

``lsg_run``: SeqRelocNet full, clips of 3 frames, skip 1 (configs/tiny.yaml at 64x48).
``skip_run``: SeqRelocNet basic, clips of 3 frames 2 apart, translations normalized through
``data.scene_options`` (as the demo does). ``posenet_run``: PoseNet on single frames.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from geoloc.training.loop import train
from tests.workflow import SCENE, scene_root, write_config

__all__ = ["scene_root"]  # the engine tests' scene: two training sequences, one test sequence

TEST_SEQUENCE = "seq-03"


@pytest.fixture(scope="session")
def sequence_dir(scene_root: Path) -> Path:
    """The test sequence's folder: colour, depth and pose files, as 7-Scenes lays them out."""
    return scene_root / SCENE / TEST_SEQUENCE


def _train(root: Path, tmp: Path, **sections: dict) -> Path:
    cfg = write_config(tmp / "c.yaml", **sections)
    model = sections.get("model", {}).get("name", "lsg")
    train(
        cfg, dataset="7scenes", root=root, scene=SCENE, out=tmp / "run", model=model, progress=False
    )
    return tmp / "run"


@pytest.fixture(scope="session")
def lsg_run(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(
        scene_root,
        tmp_path_factory.mktemp("lsg"),
        train={"max_steps": 3, "validate_every": 3},
    )


@pytest.fixture(scope="session")
def skip_run(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(
        scene_root,
        tmp_path_factory.mktemp("skip"),
        model={"variant": "basic"},
        data={
            "skip": 2,
            "scene_options": {"translation_stats": [[0.5, 1.0, -0.2], [2.0, 2.0, 2.0]]},
        },
        train={"max_steps": 2, "validate_every": 2},
    )


@pytest.fixture(scope="session")
def posenet_run(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(
        scene_root,
        tmp_path_factory.mktemp("posenet"),
        model={"name": "posenet", "options": {}},
        data={"steps": 1},
        train={"max_steps": 2, "validate_every": 2},
    )


@pytest.fixture(scope="session")
def uncertainty_run(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """SeqRelocNet full with model.uncertainty, translations normalized (scale 2 m)."""
    return _train(
        scene_root,
        tmp_path_factory.mktemp("uncertainty"),
        model={"uncertainty": True},
        data={"scene_options": {"translation_stats": [[0.5, 1.0, -0.2], [2.0, 2.0, 2.0]]}},
        train={"max_steps": 2, "validate_every": 2},
    )
