"""An imported scene trains and evaluates; geoloc score reproduces eval's metrics from eval's
own files, reads hloc-style pose lists, and counts frames without an estimate as failures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from geoloc.cli import main
from geoloc.data.importing import ImportOptions, import_colmap, source_names
from geoloc.evaluation.scoring import score
from geoloc.io import read_tum
from tests.io.captures import (
    Camera,
    Export,
    export_synth,
    images_from_poses,
    world_to_camera,
    write_colmap_text,
)
from tests.workflow import SCENE, write_config

SUMMARY = (
    "frames",
    "median_translation_m",
    "median_rotation_deg",
    "mean_translation_m",
    "mean_rotation_deg",
    "median_max_cm_deg",
    "mean_max_cm_deg",
)


@pytest.fixture(scope="module")
def imported(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Export]:
    """The engine's tiny synthetic scene exported to a COLMAP text model and imported back."""
    tmp = tmp_path_factory.mktemp("own")
    export = export_synth(scene_root, SCENE, tmp / "capture")
    w, h = export.size
    model = write_colmap_text(
        tmp / "sparse",
        [Camera(1, "PINHOLE", w, h, [58.5, 58.5, w / 2 + 0.5, h / 2 + 0.5])],
        images_from_poses(export.names, export.poses),
    )
    import_colmap(model, export.images, tmp / "scenes", "own", ImportOptions(test_seqs=("seq3",)))
    return tmp / "scenes", export


@pytest.fixture(scope="module")
def evaluated(imported: tuple[Path, Export], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """geoloc train (a few steps of configs/tiny.yaml) and geoloc eval on the imported scene."""
    root, _ = imported
    tmp = tmp_path_factory.mktemp("run")
    config = write_config(tmp / "c.yaml", train={"max_steps": 3, "validate_every": 3})
    common = ["--dataset", "7scenes", "--root", str(root), "--scene", "own"]
    assert (
        main(
            ["train", *common, "--model", "lsg", "--config", str(config), "--out", str(tmp / "run")]
        )
        == 0
    )
    assert main(["eval", "--run", str(tmp / "run"), *common, "--out", str(tmp / "eval")]) == 0
    return tmp / "eval"


def _same_summary(a: dict, b: dict) -> None:
    for key in SUMMARY:
        assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-12), key
    assert a["recall"] == pytest.approx(b["recall"], abs=1e-12)


def test_imported_scene_trains_and_evaluates_in_model_units(
    evaluated: Path, imported: tuple[Path, Export], capsys: pytest.CaptureFixture[str]
) -> None:
    root, _ = imported
    capsys.readouterr()
    assert main(["inspect", "--dataset", "7scenes", "--root", str(root), "--scene", "own"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == {"train": 28, "test": 14}
    m = json.loads((evaluated / "metrics.json").read_text())
    assert m["frames"] == 14 and m["translation_unit"] == "model units"
    assert {"5cm_5deg", "10cm_10deg"} <= set(m["recall"]) and "median_max_cm_deg" in m
    report = (evaluated / "report.md").read_text()
    assert "translations in model units" in report and "median t (model units)" in report


def test_score_reproduces_eval_from_its_prediction_files(
    evaluated: Path,
    imported: tuple[Path, Export],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    ev = json.loads((evaluated / "metrics.json").read_text())
    root, _ = imported
    argv = ["score", "--estimates", str(evaluated / "predictions"), "--out"]
    assert (
        main([*argv, str(tmp_path / "files"), "--ground-truth", str(evaluated / "ground_truth")])
        == 0
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed["frames"] == 14 and printed["missing"] == 0
    scene = ["--dataset", "7scenes", "--root", str(root), "--scene", "own"]
    assert main([*argv, str(tmp_path / "scene"), *scene]) == 0
    for out in ("files", "scene"):
        m = json.loads((tmp_path / out / "metrics.json").read_text())
        _same_summary(m, ev)
        _same_summary(m["sequences"]["seq-03"], ev["sequences"]["seq-03"])
        assert m["missing"] == 0 and m["unmatched_estimates"] == 0
        for name in (
            "report.md",
            "plots/cdf.png",
            "plots/trajectory_seq-03.png",
            "plots/errors_seq-03.png",
        ):
            assert (tmp_path / out / name).stat().st_size > 0, name
    # Units are known from a scene only.
    assert (
        json.loads((tmp_path / "scene" / "metrics.json").read_text())["translation_unit"]
        == "model units"
    )


def _hloc_list(path: Path, names: list[str], poses: np.ndarray) -> Path:
    """An hloc results file: world-to-camera, w first, plus an extra column."""
    lines = []
    for name, row in zip(names, poses, strict=True):
        q, t = world_to_camera(row)
        lines.append(" ".join([name, *(repr(v) for v in [*q, *t]), "123"]))
    path.write_text("\n".join(lines) + "\n")
    return path


def _tum_rows(file: Path) -> np.ndarray:
    _, poses = read_tum(file, stamp_unit="frame")
    return poses.tensor().numpy()


def test_score_reads_hloc_pose_lists_by_scene_or_source_name(
    evaluated: Path, imported: tuple[Path, Export], tmp_path: Path
) -> None:
    ev = json.loads((evaluated / "metrics.json").read_text())
    root, _ = imported
    predicted = _tum_rows(evaluated / "predictions" / "seq-03.txt")
    by_source = {v: k for k, v in source_names(root / "own").items()}
    scene_names = [f"seq-03/frame-{i:06d}.color.png" for i in range(14)]
    for kind, names in (("scene", scene_names), ("source", [by_source[n] for n in scene_names])):
        estimates = _hloc_list(tmp_path / f"{kind}.txt", names, predicted)
        s = score(
            estimates=estimates, out=tmp_path / kind, dataset="7scenes", root=root, scene="own"
        )
        for key in SUMMARY:  # through world-to-camera and back: equal to rounding
            assert s.metrics[key] == pytest.approx(ev[key], rel=1e-9, abs=1e-9), (kind, key)
        assert s.metrics["recall"] == ev["recall"]
    assert names[0] == "seq3/000000.png"
    # A pose list is ground truth too (names matched; sequences by first folder).
    truth = _hloc_list(
        tmp_path / "truth.txt", scene_names, _tum_rows(evaluated / "ground_truth" / "seq-03.txt")
    )
    s = score(estimates=tmp_path / "scene.txt", ground_truth=truth, out=tmp_path / "list")
    assert s.metrics["median_translation_m"] == pytest.approx(ev["median_translation_m"], rel=1e-9)
    assert list(s.metrics["sequences"]) == ["seq-03"]


def test_frames_without_an_estimate_are_failures(
    imported: tuple[Path, Export], tmp_path: Path
) -> None:
    root, export = imported
    test = [i for i, n in enumerate(export.names) if n.startswith("seq3/")]
    names = [export.names[i] for i in test]
    truth = export.poses[test]
    # Perfect estimates for 10 of the 14 test frames, plus one training frame.
    keep = [*range(10)]
    estimates = _hloc_list(
        tmp_path / "some.txt",
        [names[i] for i in keep] + [export.names[0]],
        np.concatenate([truth[keep], export.poses[:1]]),
    )
    s = score(estimates=estimates, out=tmp_path / "some", dataset="7scenes", root=root, scene="own")
    m = s.metrics
    assert m["frames"] == 14 and m["missing"] == 4 and m["estimated"] == 10
    assert m["unmatched_estimates"] == 1 and m["unmatched_examples"] == [export.names[0]]
    assert m["recall"]["5cm_5deg"] == pytest.approx(10 / 14)
    assert m["median_translation_m"] < 1e-9 and m["mean_translation_m"] == math.inf
    assert m["sequences"]["seq-03"]["missing"] == 4
    t, _ = s.errors["seq-03"]
    assert bool(np.isinf(t.numpy()[10:]).all())
    on_disk = json.loads((tmp_path / "some" / "metrics.json").read_text())
    assert on_disk["mean_translation_m"] is None and on_disk["median_translation_m"] < 1e-9
    report = (tmp_path / "some" / "report.md").read_text()
    assert "4 of 14 frames have no estimate" in report
    # Most frames missing: the median is a failure too.
    few = _hloc_list(tmp_path / "few.txt", names[:3], truth[:3])
    m = score(
        estimates=few, out=tmp_path / "few", dataset="7scenes", root=root, scene="own"
    ).metrics
    assert m["median_translation_m"] == math.inf and m["recall"]["10cm_10deg"] == pytest.approx(
        3 / 14
    )


def test_source_frame_estimates_follow_the_import(
    imported: tuple[Path, Export], tmp_path: Path
) -> None:
    root, export = imported
    model = Path(str(root).replace("scenes", "sparse"))
    options = ImportOptions(test_seqs=("seq3",), gravity="cameras", scale=2.0)
    import_colmap(model, export.images, root, "turned", options)
    # Another method's estimates in the COLMAP model's own frame: here the model's poses.
    test = [i for i, n in enumerate(export.names) if n.startswith("seq3/")]
    estimates = _hloc_list(
        tmp_path / "hloc.txt", [export.names[i] for i in test], export.poses[test]
    )
    common = {"estimates": estimates, "dataset": "7scenes", "root": root, "scene": "turned"}
    m = score(out=tmp_path / "src", source_frame=True, **common).metrics
    assert m["translation_unit"] == "m" and m["recall"]["5cm_5deg"] == 1.0
    assert m["median_translation_m"] < 1e-9 and m["median_rotation_deg"] < 1e-6
    raw = score(out=tmp_path / "raw", **common).metrics
    assert raw["median_translation_m"] > 0.5  # the scene's world is turned and scaled


def test_score_errors(evaluated: Path, imported: tuple[Path, Export], tmp_path: Path) -> None:
    root, export = imported
    scene = {"dataset": "7scenes", "root": root, "scene": "own"}
    wrong = _hloc_list(tmp_path / "wrong.txt", ["elsewhere/0001.png"], export.poses[:1])
    with pytest.raises(
        ValueError,
        match=r"no estimate matches a ground-truth frame \(estimates name frames like 'elsewhere/0001.png', the ground truth like \['seq-03/frame-000000.color.png', 'seq3/000000.png'\]\)",
    ):
        score(estimates=wrong, out=tmp_path / "o", **scene)
    with pytest.raises(ValueError, match="give the ground truth as --ground-truth FILE or as"):
        score(estimates=wrong, out=tmp_path / "o", ground_truth=wrong, **scene)
    with pytest.raises(ValueError, match="keyed by timestamps"):
        score(estimates=wrong, out=tmp_path / "o", ground_truth=evaluated / "ground_truth")
    with pytest.raises(FileNotFoundError, match="no such file or folder"):
        score(estimates=tmp_path / "none.txt", out=tmp_path / "o", **scene)
    with pytest.raises(ValueError, match="--source-frame: the ground truth must be a scene"):
        score(
            estimates=evaluated / "predictions",
            ground_truth=evaluated / "ground_truth",
            out=tmp_path / "o",
            source_frame=True,
        )
    bad = tmp_path / "bad.txt"
    bad.write_text("seq3/000000.png 1 0 0 0 0 0\n")
    rc = main(
        [
            "score",
            "--estimates",
            str(bad),
            "--out",
            str(tmp_path / "o"),
            "--dataset",
            "7scenes",
            "--root",
            str(root),
            "--scene",
            "own",
        ]
    )
    assert rc == 1
    assert not (tmp_path / "o" / "metrics.json").exists()


def _tum_text(path: Path, stamps: list[str], poses: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [
        " ".join([s, *(repr(float(v)) for v in row)]) for s, row in zip(stamps, poses, strict=True)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def _poses(n: int) -> np.ndarray:
    rows = np.zeros((n, 7))
    rows[:, 0] = np.arange(n) * 0.1
    rows[:, 6] = 1.0
    return rows


def test_stamps_in_seconds_against_frame_numbers_are_refused(
    imported: tuple[Path, Export], tmp_path: Path
) -> None:
    poses = _poses(14)
    frames = [str(i) for i in range(14)]
    seconds = [f"{i / 30:.6f}" for i in range(14)]  # 0.000000 matched frame 0 by coincidence
    truth = _tum_text(tmp_path / "gt" / "seq.txt", frames, poses)
    est = _tum_text(tmp_path / "est" / "seq.txt", seconds, poses)
    with pytest.raises(
        ValueError,
        match=r"line 2: stamp 0\.033333 is not a whole number, but the ground truth's stamps .* are frame numbers: the units cannot match",
    ):
        score(estimates=est, ground_truth=truth, out=tmp_path / "o1")
    # The other way: frame numbers against a ground truth in seconds.
    truth = _tum_text(
        tmp_path / "gt2" / "seq.txt", [f"{1305031102 + i / 30:.6f}" for i in range(14)], poses
    )
    est = _tum_text(tmp_path / "est2" / "seq.txt", frames, poses)
    with pytest.raises(
        ValueError,
        match=r"every stamp is a whole number .* but the ground truth's .* are seconds with fractions .*: the units cannot match",
    ):
        score(estimates=est, ground_truth=truth, out=tmp_path / "o2")
    # A scene keyed by frame numbers (an imported scene) and estimates in seconds.
    root, _ = imported
    est = _tum_text(tmp_path / "est3" / "seq-03.txt", seconds, poses)
    with pytest.raises(ValueError, match=r"the units cannot match"):
        score(estimates=est, out=tmp_path / "o3", dataset="7scenes", root=root, scene="own")
    assert not any((tmp_path / o).exists() for o in ("o1", "o2", "o3"))


def test_no_match_says_the_stamps_differ_when_the_files_fit(tmp_path: Path) -> None:
    poses = _poses(14)
    truth = _tum_text(tmp_path / "gt" / "seq.txt", [str(i) for i in range(14)], poses)
    est = _tum_text(tmp_path / "est" / "seq.txt", [str(100 + i) for i in range(14)], poses)
    with pytest.raises(ValueError) as info:
        score(estimates=est, ground_truth=truth, out=tmp_path / "o")
    message = str(info.value)
    assert (
        "none of the 14 stamps of seq.txt (100 to 113) is a stamp of ground-truth sequence seq (0 to 13)"
        in message
    ), message
    assert "estimate files" not in message


def test_score_prints_valid_json_with_null_for_infinite_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = _poses(14)
    truth = _tum_text(tmp_path / "gt" / "seq.txt", [str(i) for i in range(14)], poses)
    est = _tum_text(tmp_path / "est" / "seq.txt", [str(i) for i in range(3)], poses[:3])
    argv = ["score", "--estimates", str(est), "--ground-truth", str(truth), "--no-plots"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()

    def no_constants(name: str) -> None:
        raise AssertionError(f"{name} is not JSON")

    printed = json.loads(out, parse_constant=no_constants)
    assert printed["median_translation_m"] is None and printed["missing"] == 11
    assert printed["infinite"] == ["median_translation_m", "median_rotation_deg"]
    assert "null: infinite" in err and "11 of 14 frames have no estimate" in err, err
