"""``geoloc localize``: the files it writes, eval's poses, videos, stamps, refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from evo.tools import file_interface

import geoloc.localize.command
from geoloc.cli import main
from geoloc.cli.localize import STREAM_MODES
from geoloc.data.images import read_image
from geoloc.evaluation.evaluator import evaluate
from geoloc.io import read_tum
from geoloc.localize import MODES, Relocalizer
from geoloc.localize.frames import list_images, video_frames
from tests.localize.conftest import TEST_SEQUENCE
from tests.localize.test_offline import assert_same_poses
from tests.workflow import SCENE

# FFV1 is lossless: the video's poses are the image folder's. MJPG (a JPEG per frame) changes
# these 64x48 frames by 4 grey levels on average (up to 113 at edges); with the tiny test model
# that moves the poses by 1.3e-3 m and 0.09 deg at most (measured). The bound below is about
# eight and five times that; the test also checks that the video's poses are exactly those of
# its decoded frames, so the codec's loss is the only difference.
MJPG_TOL_M, MJPG_TOL_DEG = 1e-2, 0.5


def _localize(*args: str) -> int:
    return main(["localize", *args])


def _run(checkpoint, frames, out, *extra: str, source: str = "--images") -> int:
    """``geoloc localize --checkpoint C --images F --out O EXTRA`` (or ``--video F``)."""
    return _localize(
        "--checkpoint", str(checkpoint), source, str(frames), "--out", str(out), *extra
    )


def _read(out: Path, unit: str = "frame"):
    return read_tum(out / "trajectory.txt", stamp_unit=unit)


@pytest.mark.parametrize("pgo", ["--pgo", "--no-pgo"])
def test_images_give_evals_predictions(lsg_run, scene_root, sequence_dir, tmp_path, pgo) -> None:
    evaluate(
        dataset="7scenes",
        root=scene_root,
        scene=SCENE,
        out=tmp_path / "eval",
        run=lsg_run,
        pgo=pgo == "--pgo",
        plots=False,
    )
    want_stamps, want = read_tum(
        tmp_path / "eval" / "predictions" / f"{TEST_SEQUENCE}.txt", stamp_unit="frame"
    )
    out = tmp_path / "loc"
    # the sequence folder as it is: pose and depth files beside the colour images
    assert _run(lsg_run, sequence_dir, out, pgo) == 0
    stamps, poses = _read(out)
    assert stamps.tolist() == want_stamps.tolist()
    assert_same_poses(poses, want)
    frames = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [f["stamp"] for f in frames] == stamps.tolist()
    assert frames[0]["source"].endswith("frame-000000.color.png") and frames[0]["error"] is None
    assert {f["pgo"] != "off" for f in frames} == {pgo == "--pgo"}
    assert (out / "trajectory.png").stat().st_size > 0
    evo = file_interface.read_tum_trajectory_file(str(out / "trajectory.txt"))
    assert np.allclose(evo.positions_xyz, poses.tensor()[:, :3].numpy())


def test_stream_writes_as_it_goes(lsg_run, sequence_dir, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(geoloc.localize.command, "PROGRESS_EVERY_S", 0.0)
    out = tmp_path / "s"
    assert _run(lsg_run, sequence_dir, out, "--stream", "--max-frames", "9") == 0
    io = capsys.readouterr()
    assert "geoloc localize: 9 frames, " in io.err and "last pose t = (" in io.err
    summary = json.loads(io.out)
    assert summary["mode"] == "stream (carried)" and summary["frames"] == 9
    assert summary["pgo"] is False and summary["failed"] == 0
    frames = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [f["partial"] for f in frames] == [True, True] + [False] * 7
    assert [f["window"] for f in frames] == [1, 2] + [3] * 7
    assert all(f["latency_ms"] > 0 for f in frames)
    assert len(_read(out)[0]) == 9
    assert STREAM_MODES == MODES


def test_a_failed_frame_in_a_stream(lsg_run, sequence_dir, tmp_path, capsys) -> None:
    folder = shutil.copytree(sequence_dir, tmp_path / "seq")
    broken = folder / "frame-000003.color.png"
    broken.write_bytes(broken.read_bytes()[:120])
    out = tmp_path / "s"
    assert _run(lsg_run, folder, out, "--stream") == 0
    assert json.loads(capsys.readouterr().out)["failed"] == 1
    frames = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert frames[3]["pose"] is None and "truncated PNG" in frames[3]["error"]
    assert 3 not in _read(out)[0].tolist() and len(_read(out)[0]) == 13
    # offline, the same folder is refused, naming the image, and nothing is written
    rc = _run(lsg_run, folder, tmp_path / "o")
    assert rc == 1 and "frame-000003.color.png: truncated PNG" in capsys.readouterr().err
    assert not any((tmp_path / "o").glob("*"))


def _write_video(path: Path, frames: list[np.ndarray], codec: str) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 10, (w, h))
    assert writer.isOpened(), codec
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


@pytest.mark.parametrize(
    ("codec", "tol"), [("FFV1", (1e-5, 1e-4)), ("MJPG", (MJPG_TOL_M, MJPG_TOL_DEG))]
)
@pytest.mark.parametrize("stream", [False, True])
def test_a_video_of_the_frames(lsg_run, sequence_dir, tmp_path, codec, tol, stream) -> None:
    from geoloc.geometry import pose_errors

    frames = [read_image(p) for p in list_images(sequence_dir)]
    video = _write_video(tmp_path / "seq.avi", frames, codec)
    extra = ["--stream"] if stream else []
    assert _run(lsg_run, sequence_dir, tmp_path / "i", *extra) == 0
    assert _run(lsg_run, video, tmp_path / "v", *extra, source="--video") == 0
    poses_i = _read(tmp_path / "i")[1]
    stamps_v, poses_v = _read(tmp_path / "v")
    assert stamps_v.tolist() == list(range(len(frames)))  # a video's frames are numbered
    t, r = pose_errors(poses_v, poses_i)
    assert float(t.max()) < tol[0] and float(r.max()) < tol[1], (float(t.max()), float(r.max()))
    frames_v = [json.loads(x) for x in (tmp_path / "v" / "frames.jsonl").read_text().splitlines()]
    assert [f["source"] for f in frames_v] == list(range(len(frames)))
    decoded = [image for _, image in video_frames(video)]
    reloc = Relocalizer.from_checkpoint(lsg_run)
    if stream:
        session = reloc.stream()
        want = torch.stack([session.push(f).pose.tensor() for f in decoded])
    else:
        want = reloc.localize(decoded).poses.tensor()
    # (the file holds 17 digits of a unit quaternion: float32 outputs are renormalized)
    torch.testing.assert_close(poses_v.tensor(), want, atol=1e-7, rtol=0)


def test_stamps_file(lsg_run, sequence_dir, tmp_path) -> None:
    names = [p.name for p in list_images(sequence_dir)]
    stamps = tmp_path / "rgb.txt"
    stamps.write_text(
        "# stamp file\n"
        + "".join(f"{1305031102.175304 + 0.1 * i:.6f} rgb/{n}\n" for i, n in enumerate(names))
    )
    out = tmp_path / "o"
    assert _run(lsg_run, sequence_dir, out, "--stamps", str(stamps)) == 0
    keys, _ = _read(out, "us")
    assert keys[0] == 1305031102175304 and keys[1] == 1305031102275304
    lines = (out / "trajectory.txt").read_text().splitlines()
    assert lines[1] == "# stamps: seconds as given, written to the microsecond"
    assert lines[2].startswith("1305031102.175304 ")


def test_refusals_name_the_problem(lsg_run, sequence_dir, tmp_path, capsys) -> None:
    out = tmp_path / "out"

    def refused(*args: str) -> str:
        assert _localize("--checkpoint", str(lsg_run), "--out", str(out), *args) == 1
        assert not out.exists() or not any(out.iterdir()), list(out.iterdir())
        return capsys.readouterr().err

    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("x")
    assert f"{empty}: no image files" in refused("--images", str(empty))
    assert "no such image folder" in refused("--images", str(tmp_path / "nope"))
    not_video = tmp_path / "clip.avi"
    not_video.write_text("not a video")
    assert f"{not_video}: cannot open the video" in refused("--video", str(not_video))
    assert "--video" in refused("--video", str(tmp_path / "missing.avi"))
    short = tmp_path / "short.txt"
    short.write_text("1.0 frame-000000.color.png\n2.0 frame-000001.color.png\n")
    assert f"{short}: 12 of the 14 frames have no stamp" in refused(
        "--images", str(sequence_dir), "--stamps", str(short)
    )
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("1.0 other.png\n")
    assert f"{wrong}: line 1: 'other.png' is not one of the 14 frames" in refused(
        "--images", str(sequence_dir), "--stamps", str(wrong)
    )
    video = _write_video(
        tmp_path / "v.avi", [read_image(p) for p in list_images(sequence_dir)], "FFV1"
    )
    assert "lists 2 frames, " in refused(
        "--video", str(video), "--stamps", str(_index_stamps(tmp_path, 2))
    )
    assert "lists 20 frames, " in refused(
        "--video", str(video), "--stamps", str(_index_stamps(tmp_path, 20))
    )
    assert "--camera: give --stream, or --max-frames" in refused("--camera", "0")
    assert "--camera 97: cannot open the camera" in refused("--camera", "97", "--stream")
    weights = tmp_path / "weights.pt"
    torch.save({"fc.weight": torch.zeros(1)}, weights)
    assert _run(weights, sequence_dir, out) == 1
    assert f"checkpoint {weights}: not a geoloc checkpoint" in capsys.readouterr().err
    file_out = tmp_path / "file"
    file_out.write_text("x")
    assert _run(lsg_run, sequence_dir, file_out) == 1
    assert "exists and is not a folder" in capsys.readouterr().err


def _index_stamps(tmp_path: Path, n: int) -> Path:
    path = tmp_path / f"stamps{n}.txt"
    path.write_text("".join(f"{10 * i} {i}\n" for i in range(n)))
    return path
