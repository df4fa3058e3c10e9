"""A map's round trip is exact; every damaged or foreign map is refused, naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from geoloc.mapping import MapError, SceneMap
from geoloc.mapping.store import ARRAYS
from tests.mapping.conftest import SCENE


@pytest.fixture()
def saved(depth_map: SceneMap, tmp_path: Path) -> Path:
    return depth_map.save(tmp_path / "map")


def test_round_trip_is_exact(depth_map: SceneMap, saved: Path) -> None:
    back = SceneMap.load(saved, scene=SCENE, dataset="7scenes")
    for name in ARRAYS:
        a, b = getattr(depth_map, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert back.manifest() == depth_map.manifest()
    assert back.features == depth_map.features and back.frames == depth_map.frames
    np.testing.assert_array_equal(back.intrinsics, depth_map.intrinsics)
    assert sorted(p.name for p in saved.iterdir()) == sorted(
        [*(f"{n}.npy" for n in ARRAYS), "manifest.json"]
    )


def test_size_per_frame_is_reported(depth_map: SceneMap, saved: Path) -> None:
    m = json.loads((saved / "manifest.json").read_text())
    assert m["bytes_per_frame"] == depth_map.bytes_per_frame() > 0
    assert depth_map.nbytes() == sum(a.nbytes for a in depth_map.arrays().values())
    assert m["frame_count"] == len(depth_map)


def _edit_manifest(path: Path, **changes: object) -> None:
    file = path / "manifest.json"
    m = json.loads(file.read_text())
    m.update(changes)
    file.write_text(json.dumps(m))


def test_another_scene_or_dataset_is_refused(saved: Path) -> None:
    with pytest.raises(MapError, match=r"manifest.json: a map of scene 'room', not of 'chess'"):
        SceneMap.load(saved, scene="chess")
    with pytest.raises(MapError, match="a map of dataset '7scenes', not of 'tum'"):
        SceneMap.load(saved, dataset="tum")


def test_another_version_or_format_is_refused(saved: Path) -> None:
    _edit_manifest(saved, geoloc_version="0.0.1")
    with pytest.raises(MapError, match=r"built by geoloc '0.0.1'.*rebuild it"):
        SceneMap.load(saved)
    _edit_manifest(saved, format=99)
    with pytest.raises(MapError, match="map format 99"):
        SceneMap.load(saved)


def test_truncated_file_is_named(saved: Path) -> None:
    file = saved / "descriptors.npy"
    file.write_bytes(file.read_bytes()[:-100])
    with pytest.raises(MapError, match=r"descriptors.npy: cannot read"):
        SceneMap.load(saved)


def test_altered_file_fails_the_checksum(saved: Path) -> None:
    points = np.load(saved / "points.npy")
    points[0, 0] += 1.0
    np.save(saved / "points.npy", points)
    with pytest.raises(MapError, match="checksum"):
        SceneMap.load(saved)


def test_replaced_file_of_another_shape_is_named(saved: Path) -> None:
    np.save(saved / "poses.npy", np.zeros((2, 7)))
    with pytest.raises(MapError, match=r"poses.npy: shape \[2, 7\]"):
        SceneMap.load(saved)


def test_missing_file_and_non_map_folder(saved: Path, tmp_path: Path) -> None:
    (saved / "offsets.npy").unlink()
    with pytest.raises(MapError, match=r"offsets\.npy: cannot read"):
        SceneMap.load(saved)
    with pytest.raises(MapError, match=r"not a scene map: no manifest\.json"):
        SceneMap.load(tmp_path)


def test_pickled_arrays_are_not_loaded(saved: Path) -> None:
    np.save(saved / "keypoints.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(MapError, match=r"keypoints\.npy: cannot read"):
        SceneMap.load(saved)


def test_existing_folder_needs_overwrite(depth_map: SceneMap, saved: Path) -> None:
    with pytest.raises(MapError, match="already exists"):
        depth_map.save(saved)
    depth_map.save(saved, overwrite=True)
    SceneMap.load(saved)


def test_a_failed_save_leaves_nothing(
    depth_map: SceneMap, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []

    def failing_save(*args: object, **kwargs: object) -> None:
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        np.lib.format.write_array

    monkeypatch.setattr("geoloc.mapping.store.np.save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        depth_map.save(tmp_path / "map")
    assert list(tmp_path.iterdir()) == []
