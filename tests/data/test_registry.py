"""The dataset registry: exactly the four loaders, each under its own name, opened by name."""

from __future__ import annotations

from pathlib import Path

import pytest

import geoloc.data
from geoloc.data import DATASETS, Scene, open_scene
from geoloc.data.cambridge import Cambridge
from geoloc.data.robotcar import RobotCar
from geoloc.data.seven_scenes import SevenScenes
from geoloc.data.tum import TumScene
from tests.data.fixtures import write_7scenes, write_cambridge, write_tum


def _subclasses(cls: type) -> set[type]:
    return {s for c in cls.__subclasses__() for s in {c, *_subclasses(c)}}


def test_registry_lists_exactly_the_loaders() -> None:
    assert DATASETS == {
        "7scenes": SevenScenes,
        "cambridge": Cambridge,
        "robotcar": RobotCar,
        "tum": TumScene,
    }
    assert all(cls.dataset == name for name, cls in DATASETS.items())
    loaders = {c for c in _subclasses(Scene) if c.__module__.startswith(geoloc.data.__name__)}
    assert loaders == set(DATASETS.values())


@pytest.mark.parametrize(
    ("name", "write"),
    [
        (
            "7scenes",
            lambda root: write_7scenes(root, "s", {"seq-01": 3, "seq-02": 3}, train=[1], test=[2]),
        ),
        ("cambridge", lambda root: write_cambridge(root, "s", {"seq1": 3}, {"seq2": 3})),
        ("tum", lambda root: write_tum(root, "s", {"a": 3, "b": 3}, train=["a"], test=["b"])),
    ],
)
def test_open_scene_builds_the_registered_class(tmp_path: Path, name: str, write) -> None:
    write(tmp_path)
    scene = open_scene(name, tmp_path, "s")
    assert type(scene) is DATASETS[name]
    assert scene.sequences("train")


def test_unknown_dataset_lists_the_registered_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected one of 7scenes, cambridge, robotcar, tum"):
        open_scene("scannet", tmp_path, "office")
