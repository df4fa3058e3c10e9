"""Atomic writes: the whole file or none, the old file kept and no temporary left on failure."""

from __future__ import annotations

import csv
import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from geoloc.io import (
    atomic_directory,
    atomic_open,
    remove_temporaries,
    write_bytes,
    write_json,
    write_text,
)


class Boom(Exception):
    pass


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_writers_create_folders_and_replace(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "x.json"
    write_json(path, {"b": 1, "a": [1.5, None]})
    assert path.read_text() == '{\n  "b": 1,\n  "a": [\n    1.5,\n    null\n  ]\n}\n'
    assert write_text(path, "one\r\ntwo\n") == path
    assert path.read_bytes() == b"one\r\ntwo\n"  # no newline translation
    write_bytes(path, b"\x00\xff")
    assert path.read_bytes() == b"\x00\xff"
    assert _entries(path.parent) == ["x.json"]


def test_new_files_get_the_umask_mode(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    try:
        path = write_text(tmp_path / "x.txt", "x")
    finally:
        os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


@pytest.mark.parametrize("error", [Boom, KeyboardInterrupt])
def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path, error) -> None:
    path = write_text(tmp_path / "x.txt", "old")
    with pytest.raises(error), atomic_open(path) as f:
        f.write("new, half written")
        raise error()
    assert path.read_text() == "old"
    assert _entries(tmp_path) == ["x.txt"]
    with pytest.raises(error), atomic_open(tmp_path / "y.png", "wb"):
        raise error()
    assert _entries(tmp_path) == ["x.txt"]


def test_failed_rename_leaves_no_temporary(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(IsADirectoryError):
        write_text(tmp_path / "d", "x")  # the rename over a folder fails
    assert _entries(tmp_path) == ["d"] and _entries(tmp_path / "d") == []


def test_unserializable_json_keeps_the_old_file(tmp_path: Path) -> None:
    path = write_json(tmp_path / "m.json", {"a": 1})
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}
    assert _entries(tmp_path) == ["m.json"]


def test_temporary_is_hidden_beside_the_target(tmp_path: Path) -> None:
    with atomic_open(tmp_path / "x.txt") as f:
        f.write("x")
        (tmp,) = tmp_path.iterdir()  # nothing under the name until the end
        assert tmp.name.startswith(".x.txt.") and tmp.name.endswith(".tmp")
    assert _entries(tmp_path) == ["x.txt"]


def test_other_libraries_write_through_it(tmp_path: Path) -> None:
    with atomic_open(tmp_path / "t.pt", "wb") as f:
        torch.save({"w": torch.arange(3)}, f)
    assert torch.equal(torch.load(tmp_path / "t.pt", weights_only=True)["w"], torch.arange(3))
    with atomic_open(tmp_path / "a.npz", "wb") as f:
        np.savez(f, a=np.eye(2))
    with np.load(tmp_path / "a.npz") as z:
        np.testing.assert_array_equal(z["a"], np.eye(2))
    fig = Figure()
    fig.add_subplot().plot([0, 1])
    with atomic_open(tmp_path / "f.png", "wb") as f:
        fig.savefig(f, format="png")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with atomic_open(tmp_path / "c.csv", "w", newline="") as f:
        csv.writer(f).writerows([["a", "b"], [1, 2]])
    assert (tmp_path / "c.csv").read_bytes() == b"a,b\r\n1,2\r\n"
    assert _entries(tmp_path) == ["a.npz", "c.csv", "f.png", "t.pt"]


def test_atomic_open_refuses_other_modes(tmp_path: Path) -> None:
    with (
        pytest.raises(ValueError, match="mode must be 'w' or 'wb'"),
        atomic_open(tmp_path / "x", "a"),
    ):
        pass
    assert _entries(tmp_path) == []


def test_directory_is_swapped_in_whole(tmp_path: Path) -> None:
    target = tmp_path / "scene"
    with atomic_directory(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".scene.")
        (tmp / "a.txt").write_text("first")
        assert not target.exists()
    assert _entries(target) == ["a.txt"]
    with atomic_directory(target) as tmp:
        (tmp / "b.txt").write_text("second")
    assert _entries(target) == ["b.txt"]
    assert _entries(tmp_path) == ["scene"]  # the old folder is gone too


@pytest.mark.parametrize("error", [Boom, KeyboardInterrupt])
def test_failed_directory_keeps_the_old_one(tmp_path: Path, error) -> None:
    target = tmp_path / "scene"
    target.mkdir()
    (target / "a.txt").write_text("old")
    with pytest.raises(error), atomic_directory(target) as tmp:
        (tmp / "b.txt").write_text("half")
        raise error()
    assert _entries(tmp_path) == ["scene"] and _entries(target) == ["a.txt"]


def test_directory_over_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "scene").write_text("x")
    with (
        pytest.raises(NotADirectoryError, match="not a folder"),
        atomic_directory(tmp_path / "scene"),
    ):
        pass
    assert _entries(tmp_path) == ["scene"]


def test_remove_temporaries_of_killed_writers(tmp_path: Path) -> None:
    write_text(tmp_path / "keep.txt", "x")
    (tmp_path / ".keep.txt.0123456789ab.tmp").write_text("left by a killed writer")
    (tmp_path / ".hidden").write_text("not a temporary")
    (tmp_path / ".scene.0123456789ab.tmp").mkdir()  # a folder is never deleted
    assert remove_temporaries(tmp_path) == [tmp_path / ".keep.txt.0123456789ab.tmp"]
    assert _entries(tmp_path) == [".hidden", ".scene.0123456789ab.tmp", "keep.txt"]
