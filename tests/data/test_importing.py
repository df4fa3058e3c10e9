"""geoloc import: a synthetic scene exported to COLMAP (text, binary) and transforms.json comes
back with the same poses, grouped and split as asked; every bad input is a clear error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geoloc.cli import main
from geoloc.data import open_scene
from geoloc.data.importing import ImportOptions, import_colmap, read_import_record, source_names
from geoloc.data.importing.grouping import (
    CaptureFrame,
    group_frames,
    split_by_blocks,
    split_by_sequence,
)
from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.geometry import pose_to_matrix
from tests.io.captures import (
    Camera,
    Export,
    export_synth,
    images_bin,
    images_from_poses,
    write_colmap_binary,
    write_colmap_text,
    write_transforms,
)
from tests.workflow import deny_writes_in

SYNTH = SynthConfig(name="room", size=(64, 48), train_seqs=2, test_seqs=1, val_seqs=0, frames=14)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    synthesize_scene(root, SYNTH)
    return root


@pytest.fixture(scope="module")
def export(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Export:
    return export_synth(synth_root, "room", tmp_path_factory.mktemp("capture"))


def camera(size: tuple[int, int], model: str = "PINHOLE") -> Camera:
    """The synthetic intrinsics (OpenCV cx = W / 2) in COLMAP's pixel convention (+0.5)."""
    w, h = size
    f = 585 * w / 640
    params = (
        [f, f, w / 2 + 0.5, h / 2 + 0.5] if model == "PINHOLE" else [f, w / 2 + 0.5, h / 2 + 0.5]
    )
    return Camera(1, model, w, h, params)


def _matrices(poses: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(poses[:, 3:]).as_matrix()
    T[:, :3, 3] = poses[:, :3]
    return T


def _imported(root: Path, name: str) -> dict[str, np.ndarray]:
    """Source name -> the imported 4x4 pose, through every split the scene has."""
    scene = open_scene("7scenes", root, name)
    by_image = {}
    for split in ("train", "val", "test"):
        if scene.has_split(split):
            for seq in scene.sequences(split):
                T = pose_to_matrix(seq.poses).numpy()
                for path, m in zip(seq.image_paths, T, strict=True):
                    by_image[path.relative_to(root / name).as_posix()] = m
    return {src: by_image[img] for src, img in source_names(root / name).items()}


def _check_poses(root: Path, name: str, export: Export, transform=None) -> dict[str, np.ndarray]:
    got = _imported(root, name)
    want = dict(zip(export.names, _matrices(export.poses), strict=True))
    for src, T in got.items():
        expected = want[src] if transform is None else transform @ want[src]
        np.testing.assert_allclose(T, expected, rtol=0, atol=1e-9, err_msg=src)
    return got


def _colmap(export: Export, folder: Path, kind: str, names: list[str] | None = None) -> Path:
    names = export.names if names is None else names
    rows = export.poses[[export.names.index(n) for n in names]]
    write = write_colmap_text if kind == "text" else write_colmap_binary
    return write(folder, [camera(export.size)], images_from_poses(names, rows))


def _colmap_cli(model: Path, images: Path, out: Path, name: str, *extra: str) -> int:
    argv = ["import", "colmap", "--model", model, "--images", images, "--out", out, "--name", name]
    return main([str(a) for a in (*argv, *extra)])


def _transforms_cli(file: Path, out: Path, name: str, *extra: str) -> int:
    argv = ["import", "transforms", "--file", file, "--out", out, "--name", name, *extra]
    return main([str(a) for a in argv])


@pytest.mark.parametrize("kind", ["text", "binary"])
def test_colmap_model_imports_back_with_the_same_poses(
    export: Export, tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _colmap(export, tmp_path / "sparse", kind)
    extra = export.images / "seq9" / "000000.png"  # an image COLMAP did not register
    extra.parent.mkdir(exist_ok=True)
    shutil.copyfile(export.images / export.names[0], extra)
    try:
        rc = _colmap_cli(model, export.images, tmp_path / "out", "mine", "--test-seqs", "seq3")
    finally:
        shutil.rmtree(extra.parent)
    assert rc == 0
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["frames"] == {"train": 28, "test": 14}
    assert summary["left_out"] == {"unregistered": 1} and "left out 1 image(s): unregistered" in err
    assert summary["translation_unit"] == "model units" and summary["scale_m_per_unit"] is None
    got = _check_poses(tmp_path / "out", "mine", export)
    assert len(got) == 42
    scene_dir = tmp_path / "out" / "mine"
    assert (scene_dir / "TrainSplit.txt").read_text() == "sequence1\nsequence2\n"
    assert (scene_dir / "TestSplit.txt").read_text() == "sequence3\n"
    record = read_import_record(scene_dir)
    assert record is not None
    assert record["source"]["format"] == kind and record["source"]["points3D"] == 2
    assert record["left_out"]["unregistered"] == {"count": 1, "names": ["seq9/000000.png"]}
    assert (
        record["sequences"]["seq-03"]["source"] == "seq3"
        and record["sequences"]["seq-03"]["split"] == "test"
    )
    assert record["cameras"]["1"]["pinhole"] == pytest.approx(
        {"fx": 58.5, "fy": 58.5, "cx": 32.0, "cy": 24.0}
    )
    assert (
        record["options"]["test_seqs"] == ["seq3"] and record["translation_unit"] == "model units"
    )
    # PNG sources are copied byte for byte.
    first = scene_dir / "seq-01" / "frame-000000.color.png"
    assert first.read_bytes() == (export.images / "seq1" / "000000.png").read_bytes()
    assert not list((tmp_path / "out").glob(".*"))  # no temporary folder left


def test_transforms_json_opengl_poses_import_back(export: Export, tmp_path: Path) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    paths = [f"images/{n}" for n in export.names]
    file = write_transforms(capture / "transforms.json", paths, export.poses, export.size)
    rc = _transforms_cli(
        file, tmp_path / "out", "phone", "--test-seqs", "images/seq3", "--val-seqs", "images/seq2"
    )
    assert rc == 0
    got = _imported(tmp_path / "out", "phone")
    want = _matrices(export.poses)
    data = json.loads(file.read_text())
    for k, name in enumerate(paths):
        np.testing.assert_allclose(got[name], want[k], rtol=0, atol=1e-9)
        # The OpenGL flip: the file's camera y and z axes are the imported ones negated.
        gl = np.array(data["frames"][k]["transform_matrix"])
        np.testing.assert_allclose(got[name] @ np.diag([1, -1, -1, 1]), gl, atol=1e-9)
    scene_dir = tmp_path / "out" / "phone"
    assert (scene_dir / "ValSplit.txt").read_text() == "sequence2\n"
    record = read_import_record(scene_dir)
    assert record is not None and record["source"]["kind"] == "transforms"
    assert record["cameras"]["shared"]["source"]["camera_model"] == "OPENCV"
    assert record["cameras"]["shared"]["pinhole"] == pytest.approx(
        {"fx": 57.6, "fy": 57.6, "cx": 31.5, "cy": 23.5}
    )
    assert record["splits"] == {"train": ["seq-01"], "test": ["seq-03"], "val": ["seq-02"]}


def test_jpeg_frames_are_written_as_png_and_resized(synth_root: Path, tmp_path: Path) -> None:
    export = export_synth(synth_root, "room", tmp_path / "jpeg", suffix=".jpg")
    model = _colmap(export, tmp_path / "sparse", "text")
    for side, name in ((None, "full"), (32, "small")):
        options = ImportOptions(test_seqs=("seq3",), shorter_side=side)
        result = import_colmap(model, export.images, tmp_path / "out", name, options)
        written = cv2.imread(str(result.scene_dir / "seq-02" / "frame-000005.color.png"))
        decoded = cv2.imread(str(export.images / "seq2" / "000005.jpg"))
        if side is None:
            np.testing.assert_array_equal(written, decoded)  # no second lossy step
        else:
            assert written.shape == (32, 42, 3)  # the shorter side 32, the longer one truncated
            resized = cv2.resize(decoded, (42, 32), interpolation=cv2.INTER_AREA)
            np.testing.assert_array_equal(written, resized)
            record = read_import_record(result.scene_dir)
            assert record is not None and record["image_size"] == {"width": 42, "height": 32}
            sx, sy = 42 / 64, 32 / 48  # pixel centres: cx' = (cx + 0.5) sx - 0.5
            assert record["cameras"]["1"]["pinhole"] == pytest.approx(
                {"fx": 58.5 * sx, "fy": 58.5 * sy, "cx": 32.5 * sx - 0.5, "cy": 24.5 * sy - 0.5}
            )
            assert "resized from 64x48 to 42x32" in record["conversion"]["images"]
    _check_poses(tmp_path / "out", "small", export)


def _frames(names: list[str]) -> list[CaptureFrame]:
    return [
        CaptureFrame(n, Path(n), i, "1", None, Path("images.txt"), f"line {i + 1}")
        for i, n in enumerate(names)
    ]


def test_grouping_by_folder_prefix_and_gaps() -> None:
    names = ["b/f10.png", "b/f2.png", "a/x_0001.jpg", "a/y_0001.jpg", "a/x_0002.jpg", "top.png"]
    folder = group_frames(_frames(names), "folder")
    assert [(s.name, [f.name for f in s.frames]) for s in folder] == [
        (".", ["top.png"]),
        ("a", ["a/x_0001.jpg", "a/x_0002.jpg", "a/y_0001.jpg"]),
        ("b", ["b/f2.png", "b/f10.png"]),  # natural order
    ]
    prefix = group_frames(_frames(names), "prefix")
    assert [s.name for s in prefix] == ["a/x", "a/y", "b/f", "top"]
    assert [s.name for s in group_frames(_frames(names), "none")] == ["all"]
    gaps = group_frames(
        _frames([f"s/{i:04d}.png" for i in (1, 2, 3, 7, 8, 20)]), "folder", max_gap=3
    )
    assert [(s.name, len(s.frames)) for s in gaps] == [("s#1", 3), ("s#2", 2), ("s#3", 1)]
    with pytest.raises(
        ValueError, match=r"images\.txt: line 1: --max-gap: image s/first\.png has no frame number"
    ):
        group_frames(_frames(["s/first.png"]), max_gap=2)


def test_splits_by_sequence_and_by_blocks() -> None:
    seqs = group_frames(_frames([f"s{k}/{i:03d}.png" for k in (1, 2, 3) for i in range(10)]))
    splits = split_by_sequence(seqs, ["s3"], ["s2"])
    assert [(s.split, s.source) for s in splits.sequences] == [
        ("train", "s1"),
        ("val", "s2"),
        ("test", "s3"),
    ]
    with pytest.raises(
        ValueError, match=r"--test-seqs: no sequence 's4'; the capture's sequences are: s1, s2, s3"
    ):
        split_by_sequence(seqs, ["s4"])
    with pytest.raises(ValueError, match="are test sequences too"):
        split_by_sequence(seqs, ["s3"], ["s3"])
    short = split_by_sequence(seqs, ["s3"], min_frames=11)
    assert not short.sequences and len(short.short) == 3

    one = group_frames(_frames([f"{i:04d}.png" for i in range(103)]))
    blocks = split_by_blocks(one, 0.2, 10)
    # Blocks 0-9 (the last takes the 3-frame remainder); the 5th and 10th go to test.
    assert [(s.split, s.source, len(s.frames)) for s in blocks.sequences] == [
        ("train", ".[0:40]", 40),
        ("test", ".[40:50]", 10),
        ("train", ".[50:90]", 40),
        ("test", ".[90:103]", 13),
    ]
    test = {f.name for s in blocks.sequences if s.split == "test" for f in s.frames}
    train = {f.name for s in blocks.sequences if s.split == "train" for f in s.frames}
    assert not test & train and len(test | train) == 103
    # Blocks are numbered across sequences: two captures of 30 frames, blocks of 10, the
    # fourth block to test.
    two = group_frames(_frames([f"s{k}/{i:03d}.png" for k in (1, 2) for i in range(30)]))
    assert [(s.split, s.source) for s in split_by_blocks(two, 0.25, 10).sequences] == [
        ("train", "s1[0:30]"),
        ("test", "s2[0:10]"),
        ("train", "s2[10:30]"),
    ]
    with pytest.raises(ValueError, match="give no test block"):
        split_by_blocks(one, 0.05, 60)
    with pytest.raises(ValueError, match=r"--test-fraction: must be in \(0, 1\)"):
        split_by_blocks(one, 1.0, 10)


def test_single_capture_blocks_and_gaps_end_to_end(export: Export, tmp_path: Path) -> None:
    # seq1's frames 5 and 6 were not registered: a gap that --max-gap 1 cuts at.
    names = [n for n in export.names if n not in ("seq1/000005.png", "seq1/000006.png")]
    model = _colmap(export, tmp_path / "sparse", "binary", names)
    options = ImportOptions(max_gap=1, split="blocks", block_size=7, test_fraction=0.25)
    result = import_colmap(model, export.images, tmp_path / "out", "blocks", options)
    # Blocks: seq1#1 (frames 0-4, block 0, too short for a clip: left out), seq1#2 (frames
    # 7-13, block 1), seq2 (blocks 2, 3), seq3 (blocks 4, 5); the fourth block goes to test.
    assert result.summary["left_out"] == {"unregistered": 2, "short_sequences": 5}
    seqs = result.summary["sequences"]
    assert [(v["split"], v["source"], v["frames"]) for v in seqs.values()] == [
        ("train", "seq1#2[0:7]", 7),
        ("train", "seq2[0:7]", 7),
        ("test", "seq2[7:14]", 7),
        ("train", "seq3[0:14]", 14),
    ]
    record = read_import_record(result.scene_dir)
    assert record is not None
    short = record["left_out"]["short_sequences"]
    assert short["sequences"][0]["source"] == "seq1#1[0:5]" and short["min_frames"] == 7
    assert record["left_out"]["unregistered"]["names"] == ["seq1/000005.png", "seq1/000006.png"]
    _check_poses(tmp_path / "out", "blocks", export)


def test_scale_and_scale_from_known_distances(export: Export, tmp_path: Path) -> None:
    model = _colmap(export, tmp_path / "sparse", "text")
    scaled = import_colmap(
        model, export.images, tmp_path / "out", "s", ImportOptions(test_seqs=("seq3",), scale=2.5)
    )
    assert scaled.summary["translation_unit"] == "m"
    got = _imported(tmp_path / "out", "s")
    want = dict(zip(export.names, _matrices(export.poses), strict=True))
    for name, m in got.items():
        np.testing.assert_allclose(m[:3, :3], want[name][:3, :3], atol=1e-9)
        np.testing.assert_allclose(m[:3, 3], 2.5 * want[name][:3, 3], atol=1e-9)
    a, b = export.poses[0, :3], export.poses[20, :3]
    known = tmp_path / "known.txt"
    known.write_text(
        f"# a tape between two camera positions\n{export.names[0]} {export.names[20]} {float(3 * np.linalg.norm(a - b))!r}\n"
    )
    result = import_colmap(
        model,
        export.images,
        tmp_path / "out",
        "k",
        ImportOptions(test_seqs=("seq3",), scale_from=known),
    )
    assert result.summary["scale_m_per_unit"] == pytest.approx(3.0, rel=1e-12)
    record = read_import_record(result.scene_dir)
    assert record is not None and record["scale"]["pairs"][0]["line"] == 2
    assert record["scale"]["max_relative_deviation"] == pytest.approx(0.0, abs=1e-12)
    for text, message in (
        ("seq1/000000.png nope.png 1.0\n", r"known\.txt: line 1: nope\.png is not a posed frame"),
        (f"{export.names[0]} {export.names[1]} -2\n", "line 1: distance -2 must be positive"),
        (f"{export.names[0]} {export.names[0]} 1\n", "are at the same place in the model"),
        ("# nothing\n", "no distances"),
    ):
        known.write_text(text)
        with pytest.raises(ValueError, match=message):
            import_colmap(
                model,
                export.images,
                tmp_path / "out",
                "bad",
                ImportOptions(test_seqs=("seq3",), scale_from=known),
            )
    assert not (tmp_path / "out" / "bad").exists()


def test_gravity_alignment_rotates_the_world(export: Export, tmp_path: Path) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    # An OpenGL-convention world (y up): the synthetic scene's y-down world turned about x.
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    T = flip @ _matrices(export.poses)
    rows = np.concatenate([T[:, :3, 3], Rotation.from_matrix(T[:, :3, :3]).as_quat()], axis=1)
    file = write_transforms(
        capture / "transforms.json", [f"images/{n}" for n in export.names], rows, export.size
    )
    for gravity in ("+y", "cameras"):
        rc = _transforms_cli(
            file, tmp_path / "out", gravity, "--test-seqs", "images/seq3", "--gravity", gravity
        )
        assert rc == 0
        record = read_import_record(tmp_path / "out" / gravity)
        assert record is not None
        G = np.eye(4)
        G[:3, :3] = record["conversion"]["world"]["rotation"]
        got = _imported(tmp_path / "out", gravity)
        for k, name in enumerate(export.names):
            np.testing.assert_allclose(got[f"images/{name}"], G @ T[k], atol=1e-9)
        if gravity == "+y":
            # Half a turn about x takes y up to y down: back to the synthetic scene's own poses.
            np.testing.assert_allclose(G, flip, atol=1e-15)
            np.testing.assert_allclose(
                got["images/" + export.names[3]], _matrices(export.poses)[3], atol=1e-9
            )
        else:
            up = np.array(record["conversion"]["world"]["up_in_source"])
            assert up[1] > 0.9  # the handheld cameras are about level in a y-up world


def _bad_images_txt(export: Export, folder: Path, edit) -> None:
    _colmap(export, folder, "text")
    lines = (folder / "images.txt").read_text().splitlines()
    edit(lines)
    (folder / "images.txt").write_text("\n".join(lines) + "\n")


def _line_of(folder: Path, file: str, text: str) -> int:
    return next(
        n for n, line in enumerate((folder / file).read_text().splitlines(), 1) if text in line
    )


@pytest.mark.parametrize(
    "case",
    [
        "missing image",
        "unsupported camera model",
        "duplicate image name",
        "non-unit quaternion",
        "malformed line",
        "malformed binary record",
        "image of another size",
        "no test sequences",
        "unknown test sequence",
    ],
)
def test_colmap_bad_input_is_a_clear_error(
    export: Export, tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "sparse"
    images = export.images
    extra: list[str] = ["--test-seqs", "seq3"]
    if case == "missing image":
        images = tmp_path / "images"
        shutil.copytree(export.images, images)
        (images / "seq2" / "000003.png").unlink()
        _colmap(export, model, "text")
        line = _line_of(model, "images.txt", " seq2/000003.png")
        want = f"images.txt: line {line}: image seq2/000003.png: no such file"
    elif case == "unsupported camera model":
        _colmap(export, model, "text")
        text = (model / "cameras.txt").read_text().replace("PINHOLE", "PANORAMA_X")
        (model / "cameras.txt").write_text(text)
        want = "cameras.txt: line 3: camera 1: unsupported camera model 'PANORAMA_X'"
    elif case == "duplicate image name":
        _bad_images_txt(
            export, model, lambda lines: lines.__setitem__(4, lines[4].replace("000001", "000000"))
        )
        want = "images.txt: line 5: duplicate image name 'seq1/000000.png' (also at line 3)"
    elif case == "non-unit quaternion":

        def scale_q(lines: list[str]) -> None:
            f = lines[6].split()
            f[1:5] = [str(2 * float(v)) for v in f[1:5]]
            lines[6] = " ".join(f)

        _bad_images_txt(export, model, scale_q)
        want = "images.txt: line 7: image 40: qvec"
    elif case == "malformed line":
        _bad_images_txt(
            export, model, lambda lines: lines.__setitem__(8, lines[8].rsplit(" ", 2)[0])
        )
        want = "images.txt: line 9: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got 8 fields"
    elif case == "malformed binary record":
        _colmap(export, model, "binary")
        data = (model / "images.bin").read_bytes()
        (model / "images.bin").write_bytes(data[:-30])
        record = len(images_bin(images_from_poses(export.names[:-1], export.poses[:-1]))) - 8 + 8
        want = f"images.bin: record 41 (byte {record}): truncated"
    elif case == "image of another size":
        write_colmap_text(
            model,
            [Camera(1, "PINHOLE", 640, 480, [585.0, 585.0, 320.5, 240.5])],
            images_from_poses(export.names, export.poses),
        )
        want = "images.txt: line 3: image seq1/000000.png: "
        want += f"{export.images / export.names[0]} is 64x48 but its camera says 640x480"
    elif case == "no test sequences":
        _colmap(export, model, "text")
        extra = []
        want = "name the test sequences with --test-seqs, or split a single capture with --split blocks"
    else:
        _colmap(export, model, "text")
        extra = ["--test-seqs", "seq7"]
        want = "--test-seqs: no sequence 'seq7'; the capture's sequences are: seq1, seq2, seq3"
    rc = _colmap_cli(model, images, tmp_path / "out", "x", *extra)
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("geoloc import: error: ") and want in err, err
    assert not (tmp_path / "out" / "x").exists()
    if (tmp_path / "out").exists():
        assert not list((tmp_path / "out").iterdir())  # nothing half-written


def test_transforms_bad_input_is_a_clear_error(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    file = write_transforms(
        capture / "transforms.json",
        [f"images/{n}" for n in export.names],
        export.poses,
        export.size,
    )
    data = json.loads(file.read_text())
    cases = []
    empty = {**data, "frames": []}
    cases.append((empty, "'frames' is empty"))
    sheared = json.loads(json.dumps(data))
    sheared["frames"][7]["transform_matrix"][0][1] += 0.2
    cases.append((sheared, "frames[7] (line"))
    missing = json.loads(json.dumps(data))
    missing["frames"][2]["file_path"] = "images/seq1/nope.png"
    cases.append((missing, "frames[2] (line"))
    for content, want in cases:
        file.write_text(json.dumps(content, indent=2))
        rc = _transforms_cli(file, tmp_path / "out", "x", "--test-seqs", "images/seq3")
        err = capsys.readouterr().err
        assert rc == 1 and f"{file}: " in err and want in err, err
        if content is sheared:
            assert "not a rigid transform" in err
        if content is missing:
            assert "image images/seq1/nope.png" in err and "image file is missing" in err
    assert not (tmp_path / "out" / "x").exists()


def test_existing_scene_needs_overwrite(export: Export, tmp_path: Path) -> None:
    model = _colmap(export, tmp_path / "sparse", "text")
    options = ImportOptions(test_seqs=("seq3",))
    import_colmap(model, export.images, tmp_path / "out", "s", options)
    with pytest.raises(ValueError, match="already exists"):
        import_colmap(model, export.images, tmp_path / "out", "s", options)
    options = ImportOptions(test_seqs=("seq2",), overwrite=True)
    import_colmap(model, export.images, tmp_path / "out", "s", options)
    assert (tmp_path / "out" / "s" / "TestSplit.txt").read_text() == "sequence2\n"


def test_binary_and_text_models_give_identical_scenes(export: Export, tmp_path: Path) -> None:
    for kind in ("text", "binary"):
        model = _colmap(export, tmp_path / kind, kind)
        import_colmap(
            model, export.images, tmp_path / "out", kind, ImportOptions(test_seqs=("seq3",))
        )
    for pose in (tmp_path / "out" / "text").glob("seq-*/*.pose.txt"):
        twin = tmp_path / "out" / "binary" / pose.relative_to(tmp_path / "out" / "text")
        assert pose.read_text() == twin.read_text()


def test_overwrite_replaces_only_a_scene_geoloc_import_wrote(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _colmap(export, tmp_path / "sparse", "text")
    thesis = tmp_path / "out" / "s" / "thesis.tex"
    thesis.parent.mkdir(parents=True)
    thesis.write_text("six years of work")
    rc = _colmap_cli(
        model, export.images, tmp_path / "out", "s", "--test-seqs", "seq3", "--overwrite"
    )
    err = capsys.readouterr().err
    assert rc == 1 and "not a scene geoloc import wrote" in err and "scene.json" in err, err
    assert thesis.read_text() == "six years of work"
    # A scene.json of another origin is not enough either.
    (thesis.parent / "scene.json").write_text(json.dumps({"generator": "someone else"}))
    assert (
        _colmap_cli(
            model, export.images, tmp_path / "out", "s", "--test-seqs", "seq3", "--overwrite"
        )
        == 1
    )
    assert thesis.is_file()


@pytest.mark.parametrize("where", ["holds the images", "inside the images", "holds the model"])
def test_a_scene_that_holds_or_lies_in_its_sources_is_refused(
    export: Export, tmp_path: Path, where: str, capsys: pytest.CaptureFixture[str]
) -> None:
    images = tmp_path / "images"
    shutil.copytree(export.images, images)
    model = _colmap(export, tmp_path / "sparse", "text")
    # An earlier import's scene.json planted where the sources are: --overwrite must still refuse.
    if where == "holds the images":
        out, name = images, "seq1"
    elif where == "inside the images":
        out, name = images / "seq2", "scene"
    else:
        out, name = tmp_path, "sparse"
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    rc = _colmap_cli(model, images, out, name, "--test-seqs", "seq3", "--overwrite")
    err = capsys.readouterr().err
    assert rc == 1 and "--out" in err and "source" in err, err
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == before


def test_overwrite_refuses_a_scene_holding_its_own_sources(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The images live inside a folder that an earlier import wrote (scene.json says so).
    model = _colmap(export, tmp_path / "sparse", "text")
    import_colmap(model, export.images, tmp_path / "out", "s", ImportOptions(test_seqs=("seq3",)))
    images = tmp_path / "out" / "s" / "raw"
    shutil.copytree(export.images, images)
    rc = _colmap_cli(model, images, tmp_path / "out", "s", "--test-seqs", "seq3", "--overwrite")
    assert rc == 1 and "source" in capsys.readouterr().err
    assert (images / export.names[0]).is_file()


@pytest.mark.parametrize("case", ["a file", "under a file", "read-only"])
def test_an_out_that_cannot_hold_the_scene_is_one_clear_error(
    export: Export,
    tmp_path: Path,
    case: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:

    model = _colmap(export, tmp_path / "sparse", "text")
    out = tmp_path / "out"
    if case == "a file":
        out.write_text("not a folder")
    elif case == "under a file":
        (tmp_path / "file").write_text("not a folder")
        out = tmp_path / "file" / "out"
    else:
        out.mkdir()
        deny_writes_in(monkeypatch, out)
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    rc = _colmap_cli(model, export.images, out, "s", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith(f"geoloc import: error: --out {out}: "), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == before


def test_the_staging_folder_of_a_killed_import_is_removed_next_time(
    export: Export, tmp_path: Path
) -> None:
    import os
    import socket
    import subprocess
    import sys

    from geoloc.data.importing.build import STAGING_OWNER

    model = _colmap(export, tmp_path / "sparse", "text")
    out = tmp_path / "out"
    out.mkdir()
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)
    stale = out / ".s.0123456789ab.tmp"
    (stale / "seq-01").mkdir(parents=True)
    (stale / "seq-01" / "frame-000000.color.png").write_bytes(b"half")
    host = socket.gethostname()
    (stale / STAGING_OWNER).write_text(json.dumps({"pid": pid, "host": host}))
    live = out / ".s.ba9876543210.tmp"  # another import, still running: kept
    live.mkdir()
    (live / STAGING_OWNER).write_text(json.dumps({"pid": os.getpid(), "host": host}))
    elsewhere = out / ".s.aaaaaaaaaaaa.tmp"  # another machine's: cannot be told, kept
    elsewhere.mkdir()
    (elsewhere / STAGING_OWNER).write_text(json.dumps({"pid": pid, "host": host + "-other"}))
    other = out / ".t.0123456789ab.tmp"  # another scene's: not this import's business
    other.mkdir()
    (other / STAGING_OWNER).write_text(json.dumps({"pid": pid, "host": host}))
    with pytest.warns(UserWarning, match=rf"removed the staging folder {stale} .*pid {pid}"):
        import_colmap(model, export.images, out, "s", ImportOptions(test_seqs=("seq3",)))
    assert not stale.exists() and live.is_dir() and elsewhere.is_dir() and other.is_dir()
    assert not (out / "s" / STAGING_OWNER).exists()


@pytest.mark.parametrize("bad", ["../outside.png", "seq1/../../outside.png", "ABSOLUTE"])
def test_colmap_image_names_outside_the_images_folder_are_refused(
    export: Export, tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    images = tmp_path / "capture" / "images"
    shutil.copytree(export.images, images)
    outside = tmp_path / "capture" / "outside.png"
    shutil.copyfile(export.images / export.names[0], outside)
    name = str(outside) if bad == "ABSOLUTE" else bad
    names = [name, *export.names[1:]]
    model = _colmap(export, tmp_path / "sparse", "text", export.names)
    text = (model / "images.txt").read_text().replace(f" {export.names[0]}\n", f" {name}\n")
    (model / "images.txt").write_text(text)
    assert names[0] in text
    rc = _colmap_cli(model, images, tmp_path / "out", "x", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    line = _line_of(model, "images.txt", f" {name}")
    assert rc == 1 and f"images.txt: line {line}: image {name}: " in err, err
    assert "outside --images" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("bad", ["../outside.png", "images/../../outside.png", "ABSOLUTE"])
def test_transforms_file_paths_outside_the_capture_folder_are_refused(
    export: Export, tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    outside = tmp_path / "outside.png"
    shutil.copyfile(export.images / export.names[0], outside)
    paths = [f"images/{n}" for n in export.names]
    paths[4] = str(outside) if bad == "ABSOLUTE" else bad
    file = write_transforms(capture / "transforms.json", paths, export.poses, export.size)
    rc = _transforms_cli(file, tmp_path / "out", "x", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    assert rc == 1 and f"{file}: frames[4] (line " in err and "outside the folder" in err, err
    assert not (tmp_path / "out").exists()


def test_transforms_sequences_take_their_short_names(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    paths = [f"images/{n}" for n in export.names]
    file = write_transforms(capture / "transforms.json", paths, export.poses, export.size)
    rc = _transforms_cli(file, tmp_path / "out", "a", "--test-seqs", "seq3", "--val-seqs", "seq2")
    out, err = capsys.readouterr()
    assert rc == 0, err
    summary = json.loads(out)
    assert [(v["split"], v["source"]) for v in summary["sequences"].values()] == [
        ("train", "images/seq1"),
        ("val", "images/seq2"),
        ("test", "images/seq3"),
    ]
    # The names are printed, so the next command can use them.
    assert "seq-03: images/seq3 (test, 14 frames)" in err, err
    # A short name that fits two sequences is refused, naming both.
    shutil.copytree(capture / "images" / "seq3", capture / "more" / "seq3")
    paths += [f"more/{n}" for n in export.names if n.startswith("seq3/")]
    poses = np.concatenate([export.poses, export.poses[-14:]])
    write_transforms(capture / "transforms.json", paths, poses, export.size)
    assert _transforms_cli(file, tmp_path / "out", "b", "--test-seqs", "seq3") == 1
    err = capsys.readouterr().err
    assert "--test-seqs: 'seq3' fits 2 sequences: images/seq3, more/seq3" in err, err


@pytest.mark.parametrize(
    ("model", "params", "distorted"),
    [
        ("OPENCV_FISHEYE", [58.5, 58.5, 32.5, 24.5, 0.0, 0.0, 0.0, 0.0], "fisheye"),
        ("OPENCV", [58.5, 58.5, 32.5, 24.5, -0.05, 0.01, 0.0, 0.0], "k1"),
        ("SIMPLE_RADIAL", [58.5, 32.5, 24.5, 0.0], None),
    ],
)
def test_colmap_distorted_cameras_are_refused_unless_allowed(
    export: Export,
    tmp_path: Path,
    model: str,
    params: list[float],
    distorted: str | None,
    capsys: pytest.CaptureFixture[str],
) -> None:
    cam = Camera(1, model, *export.size, params)
    sparse = write_colmap_text(
        tmp_path / "sparse", [cam], images_from_poses(export.names, export.poses)
    )
    rc = _colmap_cli(sparse, export.images, tmp_path / "out", "x", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    if distorted is None:  # a radial model with k = 0 is a pinhole camera
        assert rc == 0, err
        return
    assert rc == 1 and f"camera 1 ({model})" in err and distorted in err, err
    assert "lens distortion" in err and "colmap image_undistorter" in err
    assert "--allow-distortion" in err and not (tmp_path / "out").exists()
    rc = _colmap_cli(
        sparse, export.images, tmp_path / "out", "x", "--test-seqs", "seq3", "--allow-distortion"
    )
    assert rc == 0
    record = read_import_record(tmp_path / "out" / "x")
    assert record is not None and record["options"]["allow_distortion"] is True
    assert record["cameras"]["1"]["distortion"]["projection"] == (
        "fisheye" if model.endswith("FISHEYE") else "perspective"
    )


def test_transforms_distorted_or_bad_focal_cameras_are_refused(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = tmp_path / "capture"
    shutil.copytree(export.images, capture / "images")
    paths = [f"images/{n}" for n in export.names]
    file = capture / "transforms.json"
    for top, want in (
        ({"k1": 0.02}, "lens distortion"),
        ({"camera_model": "OPENCV_FISHEYE"}, "lens distortion"),
        ({"fl_x": -57.6}, "fl_x -57.6 is not a positive focal length"),
        ({"fl_y": float("nan")}, "fl_y nan is not finite"),
        ({"cx": float("inf")}, "cx inf is not finite"),
        ({"k2": float("nan")}, "k2 nan is not finite"),
        (
            {"aabb_scale": float("nan")},
            "nan is not a finite number, and scene.json (source.other_keys.aabb_scale)",
        ),
    ):
        write_transforms(file, paths, export.poses, export.size, **top)
        rc = _transforms_cli(
            file, tmp_path / "out", "x", "--test-seqs", "seq3", "--allow-distortion"
        )
        if "distortion" in want:
            assert rc == 0
            shutil.rmtree(tmp_path / "out")
            rc = _transforms_cli(file, tmp_path / "out", "x", "--test-seqs", "seq3")
        err = capsys.readouterr().err
        assert rc == 1 and f"{file}: " in err and want in err, err
        assert not (tmp_path / "out").exists()


def test_colmap_non_positive_focal_length_is_refused(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cam = Camera(1, "PINHOLE", *export.size, [-58.5, 58.5, 32.5, 24.5])
    sparse = write_colmap_text(
        tmp_path / "sparse", [cam], images_from_poses(export.names, export.poses)
    )
    rc = _colmap_cli(sparse, export.images, tmp_path / "out", "x", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    assert (
        rc == 1 and "cameras.txt: line 3: camera 1: focal length fx -58.5 is not positive" in err
    ), err


def test_a_shorter_side_above_the_images_is_refused(
    export: Export, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _colmap(export, tmp_path / "sparse", "text")
    rc = _colmap_cli(
        model,
        export.images,
        tmp_path / "out",
        "x",
        "--test-seqs",
        "seq3",
        "--shorter-side",
        "100000",
    )
    err = capsys.readouterr().err
    assert (
        rc == 1
        and "--shorter-side 100000: above the images' shorter side, 48 pixels (64x48)" in err
    ), err
    assert not (tmp_path / "out").exists()


def test_a_full_disk_is_one_clear_error_and_leaves_nothing(
    export: Export,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import errno

    import geoloc.data.importing.build as build

    model = _colmap(export, tmp_path / "sparse", "text")
    calls = []

    def full(src, dst):
        calls.append(dst)
        if len(calls) > 5:
            raise OSError(errno.ENOSPC, "No space left on device")
        return shutil.copyfile(src, dst)

    monkeypatch.setattr(build.shutil, "copyfile", full)
    rc = _colmap_cli(model, export.images, tmp_path / "out", "x", "--test-seqs", "seq3")
    err = capsys.readouterr().err
    assert rc == 1 and f"--out {tmp_path / 'out'}: " in err and "No space left on device" in err, (
        err
    )
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
