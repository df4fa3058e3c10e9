"""``--out`` gets all three files or none: failed writes, unwritable folders, streams whose
every frame fails, SIGTERM, and what a killed run left behind."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import geoloc.localize.trajectory
from geoloc.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _localize(run: Path, frames: Path, out: Path, *extra: str) -> int:
    args = ["--checkpoint", str(run), "--images", str(frames), "--out", str(out)]
    return main(["localize", *args, *extra])


def _everything(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


@pytest.mark.parametrize("stream", [False, True])
def test_a_full_disk_leaves_no_file_behind(
    lsg_run, sequence_dir, tmp_path, monkeypatch, capsys, stream
) -> None:
    def full(*_, **__):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(geoloc.localize.trajectory, "write_tum", full)
    extra = ["--stream"] if stream else []
    fresh = tmp_path / "fresh"
    assert _localize(lsg_run, sequence_dir, fresh, *extra) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert not fresh.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    assert _localize(lsg_run, sequence_dir, kept, *extra) == 1
    assert _everything(kept) == ["notes.txt"]


def test_an_unwritable_out_is_one_clear_error(lsg_run, sequence_dir, tmp_path, capsys) -> None:
    # (the tests may run as root, for whom permission bits do not stop writes: a path under a
    # file is unwritable for everyone)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert _localize(lsg_run, sequence_dir, blocker / "out") == 1
    err = capsys.readouterr().err
    assert f"--out {blocker / 'out'}: " in err and "Traceback" not in err


def test_an_unwritable_out_before_any_work(
    lsg_run, sequence_dir, tmp_path, monkeypatch, capsys
) -> None:
    def read_only(*_, **__):
        raise PermissionError(errno.EROFS, "Read-only file system")

    out = tmp_path / "ro"
    out.mkdir()
    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    monkeypatch.setattr(tempfile, "mkdtemp", read_only)
    assert _localize(lsg_run, sequence_dir, out) == 1
    assert f"--out {out}: not writable (Read-only file system)" in capsys.readouterr().err
    assert _everything(out) == []


def test_a_stream_whose_every_frame_fails_writes_nothing(
    lsg_run, sequence_dir, tmp_path, capsys
) -> None:
    folder = tmp_path / "seq"
    folder.mkdir()
    for p in sorted(sequence_dir.glob("*.color.png"))[:4]:
        (folder / p.name).write_bytes(p.read_bytes()[:100])
    out = tmp_path / "out"
    assert _localize(lsg_run, folder, out, "--stream") == 1
    err = capsys.readouterr().err
    assert "no frame could be localized (4 frames, all failed" in err and "truncated PNG" in err
    assert not out.exists()


_SCRIPT = """
import os, signal, sys
import geoloc.localize.command as command
from geoloc.localize import localize_to_folder
command.PROGRESS_EVERY_S = 0.0
calls = []
def progress(line):
    calls.append(line)
    if len(calls) == 5:
        os.kill(os.getpid(), getattr(signal, sys.argv[4]))
print(localize_to_folder(checkpoint=sys.argv[1], images=sys.argv[2], out=sys.argv[3],
                         stream=True, progress=progress))
"""


def _child(run: Path, frames: Path, out: Path, sig: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(run), str(frames), str(out), sig],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )


def test_sigterm_ends_a_stream_like_ctrl_c(lsg_run, sequence_dir, tmp_path) -> None:
    out = tmp_path / "out"
    done = _child(lsg_run, sequence_dir, out, "SIGTERM")
    assert done.returncode == 0, done.stderr
    assert "'interrupted': 'SIGTERM'" in done.stdout
    assert _everything(out) == ["frames.jsonl", "trajectory.png", "trajectory.txt"]
    records = (out / "frames.jsonl").read_text().splitlines()
    poses = [x for x in (out / "trajectory.txt").read_text().splitlines() if x[0] != "#"]
    assert len(records) == len(poses) == 5


def test_what_a_killed_run_left_is_cleaned_up_next_time(lsg_run, sequence_dir, tmp_path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    killed = _child(lsg_run, sequence_dir, out, "SIGKILL")
    assert killed.returncode == -signal.SIGKILL
    left = _everything(out)
    assert left and all(Path(p).parts[0].startswith(".") for p in left), left
    fresh = tmp_path / "fresh"  # a run that created --out itself leaves its scraps beside it
    _child(lsg_run, sequence_dir, fresh, "SIGKILL")
    assert not fresh.exists()
    scraps = [p for p in tmp_path.iterdir() if p.name.startswith(".fresh")]
    assert scraps
    for folder in (out, fresh):
        with pytest.warns(UserWarning, match="removed what a killed geoloc localize left"):
            assert _localize(lsg_run, sequence_dir, folder, "--stream") == 0
        assert _everything(folder) == ["frames.jsonl", "trajectory.png", "trajectory.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fresh")]


def test_a_running_localize_keeps_its_files(lsg_run, sequence_dir, tmp_path) -> None:
    from geoloc.localize.staging import Staging

    out = tmp_path / "out"
    with Staging(out) as busy:
        (busy.path / "frames.jsonl").write_text("{}\n")
        # another run into the same folder must not delete what this one is writing
        assert _localize(lsg_run, sequence_dir, out) == 0
        assert (busy.path / "frames.jsonl").is_file()
    summary = json.loads((out / "frames.jsonl").read_text().splitlines()[0])
    assert summary["index"] == 0
