"""``geoloc map build`` and ``geoloc refine``: the commands equal the library calls."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from geoloc.cli import main
from geoloc.data import open_scene
from geoloc.geometry import compose, logq_to_pose, pose_to_world_to_camera
from geoloc.io import read_tum, write_tum
from geoloc.mapping import Refiner, SceneMap, refine_frames
from tests.mapping.conftest import SCENE


@pytest.fixture(scope="module")
def cli_map(map_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "map"
    argv = ["map", "build", "--dataset", "7scenes", "--root", str(map_root), "--scene", SCENE]
    assert main([*argv, "--out", str(out), "--every", "1"]) == 0
    return out


def _priors(map_root: Path):
    seq = open_scene("7scenes", map_root, SCENE).raw_sequences("test")[0]
    offset = logq_to_pose(torch.tensor([0.08, -0.05, 0.03, 0.01, 0.02, 0.0], dtype=torch.float64))
    return seq, compose(seq.poses.double()[40:50], offset), seq.stamps[40:50]


def test_map_build_prints_the_size_per_frame(
    cli_map: Path, depth_map: SceneMap, capsys: pytest.CaptureFixture[str]
) -> None:
    m = SceneMap.load(cli_map, scene=SCENE)
    assert m.manifest()["checksum"] == depth_map.manifest()["checksum"]
    argv = ["map", "build", "--dataset", "7scenes", "--root", "x", "--scene", SCENE]
    assert main([*argv, "--out", str(cli_map)]) == 1
    assert "already exists" in capsys.readouterr().err


def test_map_build_summary(map_root: Path, tmp_path: Path, capsys) -> None:
    argv = ["map", "build", "--dataset", "7scenes", "--root", str(map_root), "--scene", SCENE]
    assert main([*argv, "--out", str(tmp_path / "m"), "--every", "6", "--features", "orb"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    m = SceneMap.load(tmp_path / "m")
    assert summary["bytes_per_frame"] == pytest.approx(m.bytes_per_frame(), abs=0.1)
    assert summary["map_frames"] == len(m) and summary["source"] == "depth"


def test_refine_a_tum_file_equals_the_library_call(
    cli_map: Path, map_root: Path, tmp_path: Path, capsys
) -> None:
    seq, priors, stamps = _priors(map_root)
    poses = write_tum(tmp_path / "priors.txt", stamps, priors, stamp_unit="frame")
    out = tmp_path / "out"
    argv = ["refine", "--map", str(cli_map), "--images", str(seq.image_paths[0].parent)]
    assert main([*argv, "--poses", str(poses), "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    got_stamps, got = read_tum(out / "trajectory.txt", stamp_unit="frame")
    want = refine_frames(Refiner(SceneMap.load(cli_map)), seq.image_paths[40:50], priors)
    assert torch.equal(got_stamps, stamps)
    expected = torch.stack([r.pose.tensor() for r in want])
    assert torch.allclose(got.tensor(), expected, atol=1e-9)
    lines = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
    assert [x["refined"] for x in lines] == [r.refined for r in want]
    assert [x["inliers"] for x in lines] == [r.inliers for r in want]
    assert [x["reason"] for x in lines] == [r.reason for r in want]
    assert printed["refined"] == sum(r.refined for r in want) > 0
    assert json.loads((out / "refinement.json").read_text())["frames"] == 10


def test_refine_an_hloc_pose_list(cli_map: Path, map_root: Path, tmp_path: Path) -> None:
    seq, priors, stamps = _priors(map_root)
    q, t = pose_to_world_to_camera(priors)
    names = [p.name for p in seq.image_paths[40:50]]
    rows = [
        f"{n} " + " ".join(repr(float(v)) for v in [*qi, *ti])
        for n, qi, ti in zip(names, q.tolist(), t.tolist(), strict=True)
    ]
    (tmp_path / "list.txt").write_text("\n".join(rows) + "\n")
    argv = ["refine", "--map", str(cli_map), "--images", str(seq.image_paths[0].parent)]
    out_list, out_tum = tmp_path / "a", tmp_path / "b"
    assert main([*argv, "--poses", str(tmp_path / "list.txt"), "--out", str(out_list)]) == 0
    write_tum(tmp_path / "p.txt", stamps, priors, stamp_unit="frame")
    assert main([*argv, "--poses", str(tmp_path / "p.txt"), "--out", str(out_tum)]) == 0
    a = read_tum(out_list / "trajectory.txt", stamp_unit="frame")
    b = read_tum(out_tum / "trajectory.txt", stamp_unit="frame")
    assert torch.equal(a[0], b[0]) and torch.allclose(a[1].tensor(), b[1].tensor(), atol=1e-6)


def test_refine_refuses_bad_inputs(cli_map: Path, map_root: Path, tmp_path: Path, capsys) -> None:
    seq, priors, stamps = _priors(map_root)
    images = seq.image_paths[0].parent
    poses = write_tum(tmp_path / "p.txt", stamps + 1000, priors, stamp_unit="frame")
    argv = ["refine", "--map", str(cli_map), "--images", str(images), "--poses"]
    assert main([*argv, str(poses), "--out", str(tmp_path / "o")]) == 1
    assert "p.txt: stamp 1040: no image in the folder has it" in capsys.readouterr().err
    good = write_tum(tmp_path / "g.txt", stamps, priors, stamp_unit="frame")
    assert main([*argv, str(good), "--out", str(images / "out")]) == 1
    assert "inside the image folder" in capsys.readouterr().err
    assert main([*argv, str(good), "--out", str(cli_map / "out")]) == 1
    assert "inside the map" in capsys.readouterr().err
    assert main([*argv, str(tmp_path / "none.txt"), "--out", str(tmp_path / "o")]) == 1
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (images / "out").exists()
    not_a_map = ["refine", "--map", str(tmp_path), "--images", str(images), "--poses"]
    assert main([*not_a_map, str(good), "--out", str(tmp_path / "o2")]) == 1
    assert "not a scene map" in capsys.readouterr().err


def test_map_build_defaults_are_the_librarys() -> None:
    import argparse
    import inspect

    from geoloc.cli import build_parser
    from geoloc.mapping.build import build_fields

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    build = next(
        a for a in sub.choices["map"]._actions if isinstance(a, argparse._SubParsersAction)
    ).choices["build"]
    defaults = {a.dest: a.default for a in build._actions}
    library = inspect.signature(build_fields).parameters
    for name in ("split", "every", "features", "source", "depth_dir"):
        assert defaults[name] == library[name].default, name
