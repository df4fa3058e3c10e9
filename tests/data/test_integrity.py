"""Data that must not be read as if it were fine: ambiguous frame names, a sequence in two
splits, names that are paths, text that is not UTF-8, quaternions that are not rotations."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from geoloc.data import DatasetError, open_scene, prepare_robotcar
from tests.data.fixtures import write_7scenes, write_cambridge, write_robotcar, write_tum

DATE = "2014-06-26-08-53-56"


def _append(path: Path, line: str) -> None:
    path.write_text(path.read_text() + line + "\n")


# -- frame names (7-Scenes) ----------------------------------------------------------------


def test_two_files_for_one_frame_number_are_refused(tmp_path: Path) -> None:
    write_7scenes(tmp_path, "chess", {"seq-01": 12, "seq-02": 8}, train=[1], test=[2])
    seq = tmp_path / "chess" / "seq-01"
    # Another frame copied in under the number 10, with one more zero of padding.
    for kind in ("color.png", "pose.txt"):
        shutil.copy(seq / f"frame-000003.{kind}", seq / f"frame-0000010.{kind}")
    with pytest.raises(DatasetError, match="two files for frame 10") as info:
        open_scene("7scenes", tmp_path, "chess").sequences("train")
    message = str(info.value)
    assert "frame-000010." in message and "frame-0000010." in message


def test_image_and_pose_names_that_differ_in_padding_are_refused(tmp_path: Path) -> None:
    write_7scenes(tmp_path, "chess", {"seq-01": 8, "seq-02": 8}, train=[1], test=[2])
    seq = tmp_path / "chess" / "seq-01"
    (seq / "frame-000005.pose.txt").rename(seq / "frame-5.pose.txt")
    with pytest.raises(DatasetError, match=r"frame-000005\.color\.png") as info:
        open_scene("7scenes", tmp_path, "chess").sequences("train")
    assert "frame-5.pose.txt" in str(info.value) and "padding" in str(info.value)


# -- a sequence in two splits --------------------------------------------------------------


@pytest.mark.parametrize(
    ("splits", "seq", "first", "second"),
    [
        ({"TrainSplit.txt": [1, 2], "TestSplit.txt": [2]}, "seq-02", "TrainSplit", "TestSplit"),
        (
            {"TrainSplit.txt": [1], "ValSplit.txt": [3], "TestSplit.txt": [2, 3]},
            "seq-03",
            "ValSplit",
            "TestSplit",
        ),
        (
            {"TrainSplit.txt": [1, 3], "ValSplit.txt": [3], "TestSplit.txt": [2]},
            "seq-03",
            "TrainSplit",
            "ValSplit",
        ),
    ],
)
def test_7scenes_sequence_in_two_splits(tmp_path: Path, splits, seq, first, second) -> None:
    write_7scenes(tmp_path, "chess", {"seq-01": 6, "seq-02": 6, "seq-03": 6}, train=[1], test=[2])
    for name, numbers in splits.items():
        (tmp_path / "chess" / name).write_text("".join(f"sequence{n}\n" for n in numbers))
    scene = open_scene("7scenes", tmp_path, "chess")
    for split in ("test", "train"):  # whichever split is read first
        with pytest.raises(DatasetError, match=rf"sequence '{seq}' is listed in both") as info:
            scene.sequences(split)
        message = str(info.value)
        assert str(tmp_path / "chess" / f"{first}.txt") in message
        assert str(tmp_path / "chess" / f"{second}.txt") in message


def test_cambridge_sequence_in_train_and_test(tmp_path: Path) -> None:
    write_cambridge(tmp_path, "Kings", {"seq1": 6, "seq4": 5}, {"seq2": 7})
    train_list = tmp_path / "Kings" / "dataset_train.txt"
    test_list = tmp_path / "Kings" / "dataset_test.txt"
    seq4_line = next(line for line in train_list.read_text().splitlines() if "seq4/" in line)
    _append(test_list, seq4_line)
    with pytest.raises(DatasetError, match=r"sequence 'seq4' is listed in both") as info:
        open_scene("cambridge", tmp_path, "Kings").sequences("train")
    assert str(train_list) in str(info.value) and str(test_list) in str(info.value)


def test_tum_sequence_in_train_and_test(tmp_path: Path) -> None:
    write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a", "b"], test=["b"])
    with pytest.raises(DatasetError, match=r"sequence 'b' is listed in both") as info:
        open_scene("tum", tmp_path, "office").sequences("test")
    for name in ("train.txt", "test.txt"):
        assert str(tmp_path / "office" / name) in str(info.value)


def test_robotcar_date_in_train_and_test(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=rf"{DATE} is in both train_dates and test_dates"):
        open_scene("robotcar", tmp_path, "mine", train_dates=[DATE], test_dates=[DATE])


# -- names that are paths ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("../outside", "holds a path separator"),
        ("/tmp/elsewhere", "holds a path separator"),
        ("a/b", "holds a path separator"),
        ("..", "is not a plain name"),
    ],
)
def test_tum_split_names_must_be_plain(tmp_path: Path, line: str, problem: str) -> None:
    write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a"], test=["b"])
    (tmp_path / "outside").mkdir()
    (tmp_path / "office" / "test.txt").write_text(f"b\n{line}\n")
    with pytest.raises(
        DatasetError,
        match=rf"office/test\.txt: line 2: sequence name '{re.escape(line)}' {problem}",
    ):
        open_scene("tum", tmp_path, "office").sequences("test")


@pytest.mark.parametrize("image", ["../frame00001.png", "/frame00001.png", "seq1/../x.png"])
def test_cambridge_image_paths_stay_in_the_scene(tmp_path: Path, image: str) -> None:
    write_cambridge(tmp_path, "Kings", {"seq1": 6}, {"seq2": 7})
    train_list = tmp_path / "Kings" / "dataset_train.txt"
    _append(train_list, f"{image} 1 2 3 1 0 0 0")
    lineno = len(train_list.read_text().splitlines())
    with pytest.raises(DatasetError, match=rf"dataset_train\.txt: line {lineno}: image path"):
        open_scene("cambridge", tmp_path, "Kings").sequences("train")


def test_robotcar_dates_must_be_plain(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"test_dates: '\.\./x' holds a path separator"):
        open_scene("robotcar", tmp_path, "mine", train_dates=[DATE], test_dates=["../x"])


# -- text that is not UTF-8 ----------------------------------------------------------------


def _corrupt(path: Path) -> tuple[int, int]:
    """Put a 0xff byte at the start of the file's second line; ``(line, byte offset)``."""
    data = path.read_bytes()
    offset = data.index(b"\n") + 1
    path.write_bytes(data[:offset] + b"\xff" + data[offset:])
    return 2, offset


@pytest.mark.parametrize(
    ("dataset", "relative"),
    [
        ("7scenes", "TrainSplit.txt"),
        ("7scenes", "seq-01/frame-000002.pose.txt"),
        ("cambridge", "dataset_train.txt"),
        ("tum", "train.txt"),
        ("tum", "a/poses.txt"),
        ("robotcar", "stereo.timestamps"),
        ("robotcar", "gps/ins.csv"),
    ],
)
def test_non_utf8_files_name_the_file_and_byte(tmp_path: Path, dataset: str, relative: str) -> None:
    if dataset == "7scenes":
        write_7scenes(tmp_path, "chess", {"seq-01": 6, "seq-02": 6}, train=[1], test=[2])
        (tmp_path / "chess" / "TrainSplit.txt").write_text("sequence1\nsequence1\n")
        path = tmp_path / "chess" / relative
        if relative.endswith("pose.txt"):
            (tmp_path / "chess" / "TrainSplit.txt").write_text("sequence1\n")

        def read():
            return open_scene("7scenes", tmp_path, "chess").sequences("train")
    elif dataset == "cambridge":
        write_cambridge(tmp_path, "Kings", {"seq1": 6}, {"seq2": 7})
        path = tmp_path / "Kings" / relative

        def read():
            return open_scene("cambridge", tmp_path, "Kings").sequences("train")
    elif dataset == "tum":
        write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a", "a"], test=["b"])
        path = tmp_path / "office" / relative
        if relative == "a/poses.txt":
            (tmp_path / "office" / "train.txt").write_text("a\n")

        def read():
            return open_scene("tum", tmp_path, "office").sequences("train")
    else:
        write_robotcar(tmp_path, DATE, 4)
        path = tmp_path / DATE / relative

        def read():
            return prepare_robotcar(tmp_path, [DATE], size=32)

    line, offset = _corrupt(path)
    with pytest.raises(DatasetError) as info:
        read()
    assert str(info.value) == (
        f"{path}: line {line}: not UTF-8 text: byte 0xff at byte offset {offset}"
    )


# -- quaternions that are not rotations ----------------------------------------------------


def test_cambridge_quaternion_of_norm_two_is_refused(tmp_path: Path) -> None:
    write_cambridge(tmp_path, "Kings", {"seq1": 6}, {"seq2": 7})
    path = tmp_path / "Kings" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    fields = lines[5].split()
    fields[4:] = [str(2 * float(v)) for v in fields[4:]]
    lines[5] = " ".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DatasetError,
        match=r"dataset_train\.txt: line 6 \(seq1/frame00003\.png\): the quaternion's norm is 2,",
    ):
        open_scene("cambridge", tmp_path, "Kings").sequences("train")


def test_tum_quaternion_of_norm_two_is_refused(tmp_path: Path) -> None:
    write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a"], test=["b"])
    path = tmp_path / "office" / "a" / "poses.txt"
    lines = path.read_text().splitlines()
    fields = lines[3].split()
    fields[4:] = [str(2 * float(v)) for v in fields[4:]]
    lines[3] = " ".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"a/poses\.txt: line 4: the quaternion's norm is 2,"):
        open_scene("tum", tmp_path, "office").sequences("train")
