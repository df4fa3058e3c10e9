"""Training and evaluation under bad input and faults: each fails at once, naming what is wrong,
and leaves the run folder as it was (or absent), never half-written."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc.cli import main
from geoloc.evaluation import evaluator as evaluation
from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import ConfigError, load_config
from geoloc.training.loop import train
from geoloc.training.rundir import RunDirError
from tests.data.fixtures import write_tum
from tests.workflow import REPO, SCENE, deny_writes_in, eval_argv, train_argv, write_config

LOCK_NAME = ".lock"


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones too) and a hash of its bytes."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _train(config: Path, root: Path, out: Path, scene: str = SCENE, **kw):
    return train(config, dataset="7scenes", root=root, scene=scene, out=out, progress=False, **kw)


@pytest.fixture(scope="module")
def base(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A run stopped at step 4 of its epoch of 6 (mid-epoch) and its config."""
    tmp = tmp_path_factory.mktemp("integrity")
    cfg = write_config(tmp / "c.yaml", train={"checkpoint_every": 2})
    _train(cfg, scene_root, tmp / "run", max_steps=4)
    return tmp / "run", cfg


@pytest.fixture
def run_copy(base, tmp_path: Path) -> Path:
    shutil.copytree(base[0], tmp_path / "run")
    return tmp_path / "run"


def _scene_copy(scene_root: Path, tmp_path: Path, name: str = SCENE) -> Path:
    root = tmp_path / "data"
    shutil.copytree(scene_root / SCENE, root / name, ignore=shutil.ignore_patterns(".geoloc_cache"))
    return root


# -- case 4: duplicate keys in a config ----------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key", "lines"),
    [
        ("train:\n  batch_size: 2\noptim:\n  lr: 0.1\ntrain:\n  max_steps: 3\n", "train", (1, 5)),
        ("optim:\n  lr: 0.1\n  weight_decay: 0\n  lr: 0.2\n", "optim.lr", (2, 4)),
        ("data:\n  scene_options:\n    a: 1\n    a: 2\n", "data.scene_options.a", (3, 4)),
    ],
)
def test_duplicate_config_keys_name_file_key_and_lines(tmp_path: Path, text, key, lines) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == (
        f"{path}: duplicate key {key!r} (lines {lines[0]} and {lines[1]}); each setting may "
        "be given once"
    )


def test_duplicate_config_section_fails_geoloc_train(
    scene_root: Path, config_file: Path, tmp_path: Path, capsys
) -> None:
    config = tmp_path / "dup.yaml"
    config.write_text(config_file.read_text() + "train:\n  max_steps: 1\n")
    out = tmp_path / "run"
    assert main(train_argv(scene_root, config, out)) == 1
    assert "duplicate key 'train'" in capsys.readouterr().err
    assert not out.exists()


def test_non_utf8_config_names_file_and_byte(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_bytes(b"train:\n  seed: 1  # caf\xe9\n")
    with pytest.raises(ConfigError, match=rf"^{path}: line 2: not UTF-8 text: .* byte offset 23"):
        load_config(path)


# -- case 5: resume validated before anything is touched -----------------------------------


def test_resume_with_another_scene_or_dataset_changes_nothing(
    base, run_copy: Path, scene_root: Path, tmp_path: Path, capsys
) -> None:
    _, cfg = base
    before = snapshot(run_copy)
    other = _scene_copy(scene_root, tmp_path, "other")
    with pytest.raises(RunDirError, match=r"trained on --dataset 7scenes --scene tiny"):
        _train(cfg, other, run_copy, scene="other", resume=True)
    argv = train_argv(scene_root, cfg, run_copy, dataset="tum")
    assert main([*argv, "--resume"]) == 1
    assert "trained on --dataset 7scenes --scene tiny" in capsys.readouterr().err
    assert snapshot(run_copy) == before


def test_resume_on_data_with_fewer_clips_fails_instead_of_spinning(
    base, run_copy: Path, scene_root: Path, tmp_path: Path
) -> None:
    _, cfg = base
    before = snapshot(run_copy)
    root = _scene_copy(scene_root, tmp_path)
    for frame in range(6, 14):  # seq-01, the training sequence, keeps 6 of its 14 frames
        for kind in ("color.png", "depth.png", "pose.txt"):
            (root / SCENE / "seq-01" / f"frame-{frame:06d}.{kind}").unlink(missing_ok=True)
    with pytest.raises(RunDirError, match=r"12 training clips.*now give 4"):
        _train(cfg, root, run_copy, resume=True, max_steps=6)
    assert snapshot(run_copy) == before
    # A checkpoint of an older geoloc, without the clip count: the sampler position decides.
    state = ck.load_checkpoint(run_copy / "last.pt")
    del state["train_clips"]
    ck.save_checkpoint(run_copy / "last.pt", {k: v for k, v in state.items() if k != "format"})
    before = snapshot(run_copy)
    with pytest.raises(RunDirError, match=r"batch 4 of epoch 0.*only 2 batches"):
        _train(cfg, root, run_copy, resume=True, max_steps=6)
    assert snapshot(run_copy) == before


@pytest.mark.parametrize("max_steps", [2, 4])
def test_resume_below_or_at_the_checkpoint_step_says_so(
    base, run_copy: Path, scene_root: Path, capsys, max_steps: int
) -> None:
    _, cfg = base
    before = snapshot(run_copy)
    argv = [*train_argv(scene_root, cfg, run_copy), "--resume", "--max-steps", str(max_steps)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"at step 4; --max-steps {max_steps}" in err and "nothing to train" in err
    assert "NaN" not in err
    assert snapshot(run_copy) == before


# -- case 6: one run per folder ------------------------------------------------------------


def _holder(path: Path) -> subprocess.Popen:
    code = (
        "import sys, time\n"
        "from geoloc.training.runlock import RunLock\n"
        "lock = RunLock.acquire(sys.argv[1])\n"
        "print('locked', flush=True)\n"
        "time.sleep(120)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(path)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def test_second_run_into_a_locked_folder_fails_at_once_naming_the_holder(
    base, run_copy: Path, scene_root: Path, tmp_path: Path, capsys
) -> None:
    from geoloc.training.runlock import RunLock, RunLockedError

    _, cfg = base
    before = snapshot(run_copy)
    holder = _holder(run_copy)
    try:
        start = time.monotonic()
        assert main([*train_argv(scene_root, cfg, run_copy), "--resume"]) == 1
        assert time.monotonic() - start < 30
        err = capsys.readouterr().err
        assert f"pid {holder.pid} on {os.uname().nodename}" in err and "in use" in err
        with pytest.raises(RunLockedError):
            RunLock.acquire(run_copy)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # Killed without releasing it: the lock file stays, and the next run names it as stale.
    assert (run_copy / LOCK_NAME).is_file()
    with pytest.warns(UserWarning, match=rf"stale lock of pid {holder.pid} .*no longer running"):
        lock = RunLock.acquire(run_copy)
    lock.release()
    assert snapshot(run_copy) == before


def test_two_geoloc_train_at_once(scene_root: Path, tmp_path: Path, capsys) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 40, "checkpoint_every": 20})
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "geoloc", *train_argv(scene_root, cfg, out)]
    first = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (out / LOCK_NAME).is_file() or not (out / LOCK_NAME).read_text():
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        assert main(train_argv(scene_root, cfg, out)) == 1
        assert f"pid {first.pid}" in capsys.readouterr().err
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, err
    # The folder is the first run's alone: its ids agree and the log has one header.
    run_id = json.loads((out / "run.json").read_text())["run_id"]
    assert ck.load_checkpoint(out / "last.pt")["run_id"] == run_id
    assert (out / "config.yaml").read_text().startswith(f"# geoloc run_id: {run_id}\n")
    log = (out / "train_log.csv").read_text().splitlines()
    assert log[0].startswith("step,") and sum(line.startswith("step,") for line in log) == 1
    assert not (out / LOCK_NAME).exists()


@pytest.mark.parametrize("which", ["run.json", "config.yaml"])
def test_files_of_another_run_are_refused(
    base, run_copy: Path, scene_root: Path, tmp_path: Path, capsys, which: str
) -> None:
    _, cfg = base
    if which == "run.json":
        info = json.loads((run_copy / "run.json").read_text())
        info["run_id"] = "0" * 32
        (run_copy / "run.json").write_text(json.dumps(info))
    else:
        text = (run_copy / "config.yaml").read_text().split("\n", 1)[1]
        (run_copy / "config.yaml").write_text(f"# geoloc run_id: {'0' * 32}\n{text}")
    before = snapshot(run_copy)
    assert main([*train_argv(scene_root, cfg, run_copy), "--resume", "--max-steps", "6"]) == 1
    err = capsys.readouterr().err
    assert f"{which} belongs to run {'0' * 32}" in err and "last.pt" in err
    assert main(eval_argv(run_copy, scene_root, tmp_path / "e")) == 1
    assert f"{which} belongs to run {'0' * 32}" in capsys.readouterr().err
    assert snapshot(run_copy) == before and not (tmp_path / "e").exists()


# -- case 7: a full disk -------------------------------------------------------------------


class _FullDisk:
    """A file whose writes fail with ENOSPC once ``room`` bytes are written."""

    def __init__(self, f, room: int) -> None:
        self._f, self._room = f, room

    def write(self, data) -> int:
        if len(data) > self._room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_full_disk_during_a_checkpoint(
    scene_root: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"checkpoint_every": 2, "validate_every": None})
    real = ck.atomic_open
    calls = {"n": 0}

    @contextmanager
    def filling(path, mode="w", **kw):
        with real(path, mode, **kw) as f:
            calls["n"] += 1
            yield _FullDisk(f, 4096) if calls["n"] >= 2 else f

    monkeypatch.setattr(ck, "atomic_open", filling)
    out = tmp_path / "run"
    assert main(train_argv(scene_root, cfg, out)) == 1
    err = capsys.readouterr().err
    assert f"cannot write checkpoint {out / 'last.pt'}: No space left on device" in err
    assert "Traceback" not in err
    monkeypatch.undo()
    assert ck.load_checkpoint(out / "last.pt")["step"] == 2  # the previous one survived
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    assert not (out / LOCK_NAME).exists()


def test_resume_on_a_full_disk_reports_the_disk(
    base, run_copy: Path, scene_root: Path, monkeypatch, capsys
) -> None:
    from geoloc.training import rundir

    _, cfg = base
    before = snapshot(run_copy)
    usage = shutil.disk_usage(run_copy)
    monkeypatch.setattr(rundir.shutil, "disk_usage", lambda p: usage._replace(free=1000))
    assert main([*train_argv(scene_root, cfg, run_copy), "--resume", "--max-steps", "6"]) == 1
    err = capsys.readouterr().err
    assert "1000 bytes free" in err and "last.pt" in err and "Traceback" not in err
    assert snapshot(run_copy) == before
    # What fills the disk is the temporary file of a run killed while writing a checkpoint:
    # the resume counts it as room, and removes it.
    stale = run_copy / ".last.pt.0123456789ab.tmp"
    stale.write_bytes(b"\0" * (run_copy / "last.pt").stat().st_size)
    assert main([*train_argv(scene_root, cfg, run_copy), "--resume", "--max-steps", "6"]) == 0
    assert not stale.exists() and ck.load_checkpoint(run_copy / "last.pt")["step"] == 6


# -- case 8: unreadable files, unwritable outputs, images of another size ------------------


@pytest.mark.parametrize("content", [b"", b"epoch,loss\n1,0.5\n"])
def test_empty_or_text_checkpoint_is_a_checkpoint_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "last.pt"
    path.write_bytes(content)
    with pytest.raises(ck.CheckpointError, match=rf"checkpoint {path}: "):
        ck.load_checkpoint(path)


def test_unwritable_eval_out_fails_before_the_work(
    base, scene_root: Path, tmp_path: Path, monkeypatch, capsys
) -> None:

    out = tmp_path / "out"
    deny_writes_in(monkeypatch, out)

    def no_work(*args, **kwargs):
        raise AssertionError("the evaluation ran before --out was checked")

    monkeypatch.setattr(evaluation, "predict_clips", no_work)
    assert main(eval_argv(base[0], scene_root, out)) == 1
    assert f"--out {out}: not writable (Permission denied)" in capsys.readouterr().err


def test_image_of_another_size_fails_when_the_data_is_opened(
    scene_root: Path, config_file: Path, tmp_path: Path, capsys
) -> None:
    root = _scene_copy(scene_root, tmp_path)
    odd = root / SCENE / "seq-01" / "frame-000009.color.png"
    cv2.imwrite(str(odd), np.zeros((24, 32, 3), np.uint8))
    out = tmp_path / "run"
    assert main(train_argv(root, config_file, out)) == 1
    err = capsys.readouterr().err
    assert f"{odd}: image is 32x24 but" in err and "64x48" in err
    assert not out.exists()


def test_sequence_in_train_and_test_fails_geoloc_train(
    scene_root: Path, config_file: Path, tmp_path: Path, capsys
) -> None:
    root = _scene_copy(scene_root, tmp_path)
    (root / SCENE / "TestSplit.txt").write_text("sequence3\nsequence1\n")
    out = tmp_path / "run"
    assert main(train_argv(root, config_file, out)) == 1
    err = capsys.readouterr().err
    assert "sequence 'seq-01' is listed in both" in err and "TrainSplit.txt" in err
    assert not out.exists()


# -- case 3: eval writes inside --out, predictions and ground truth apart -------------------


@pytest.mark.parametrize("name", ["../outside", "ABSOLUTE"])
def test_eval_of_a_split_name_that_is_a_path_writes_nothing(
    base, tmp_path: Path, capsys, name: str
) -> None:
    root = tmp_path / "data"
    write_tum(root, "office", {"a": 8, "b": 8}, train=["a"], test=["b"], size=(64, 48))
    shutil.copytree(root / "office" / "b", root / "outside")
    line = str(root / "outside") if name == "ABSOLUTE" else name
    (root / "office" / "test.txt").write_text(f"b\n{line}\n")
    out = tmp_path / "eval"
    assert main(eval_argv(base[0], root, out, scene="office", dataset="tum")) == 1
    assert "test.txt: line 2: sequence name" in capsys.readouterr().err
    assert not list(tmp_path.rglob("outside.txt")) and not out.exists()


# -- case 9: provenance --------------------------------------------------------------------


def test_metrics_and_report_say_what_the_model_was_trained_on(
    base, scene_root: Path, tmp_path: Path
) -> None:
    run, _ = base
    ev = evaluation.evaluate(
        run=run, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "same", plots=False
    )
    trained = ev.metrics["run"]["trained_on"]
    assert trained["dataset"] == "7scenes" and trained["scene"] == SCENE
    assert trained["train_sequences"] == ["seq-01"]
    assert trained["image_statistics"] == {"sequences": ["seq-01"], "frames": 14}
    assert "warnings" not in ev.metrics
    report = (tmp_path / "same" / "report.md").read_text()
    assert "- trained on: `7scenes` scene `tiny` (seq-01)" in report

    other = _scene_copy(scene_root, tmp_path, "other")
    with pytest.warns(
        UserWarning, match=r"trained on 7scenes scene 'tiny'.*evaluated on 7scenes scene 'other'"
    ):
        ev = evaluation.evaluate(
            run=run, dataset="7scenes", root=other, scene="other", out=tmp_path / "o", plots=False
        )
    assert any("trained on 7scenes scene 'tiny'" in w for w in ev.metrics["warnings"])
    assert "trained on 7scenes scene 'tiny'" in (tmp_path / "o" / "report.md").read_text()


# -- case 10: PGO that does not converge ---------------------------------------------------


def test_unconverged_pgo_windows_are_printed_reported_and_warned(
    base, scene_root: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "e"
    with pytest.warns(UserWarning, match=r"PGO converged in 0 of 5 windows"):
        rc = main(eval_argv(base[0], scene_root, out, "--pgo", "--pgo-alpha", "1e6"))
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (printed["pgo_converged_windows"], printed["pgo_windows"]) == (0, 5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert (metrics["pgo"]["converged_windows"], metrics["pgo"]["windows"]) == (0, 5)
    assert any("PGO converged in 0 of 5 windows" in w for w in metrics["warnings"])
    report = (out / "report.md").read_text()
    assert "converged in 0 of 5 windows" in report and "Warning" in report


def test_converged_pgo_is_printed_without_a_warning(
    base, scene_root: Path, tmp_path: Path, capsys, recwarn
) -> None:
    rc = main(eval_argv(base[0], scene_root, tmp_path / "e", "--pgo", "--pgo-alpha", "0"))
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["pgo_converged_windows"] == printed["pgo_windows"] == 5
    assert not [w for w in recwarn if "PGO converged" in str(w.message)]
