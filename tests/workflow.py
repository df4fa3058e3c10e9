"""Shared fixtures and helpers of the tests that train and evaluate: one tiny synthetic 7-Scenes
scene (the real generator), a test config, and the command lines of `geoloc train` and `geoloc eval`."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from geoloc.data.synth import SynthConfig, synthesize_scene

REPO = Path(__file__).resolve().parents[1]
SCENE = "tiny"


@pytest.fixture(scope="session")
def scene_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two training sequences (one becomes validation) and one test sequence, 14 frames each."""
    root = tmp_path_factory.mktemp("synth")
    synthesize_scene(
        root,
        SynthConfig(name=SCENE, size=(64, 48), train_seqs=2, test_seqs=1, val_seqs=0, frames=14),
    )
    return root


def write_config(path: Path, **sections: dict) -> Path:
    """configs/tiny.yaml at 64x48 (shorter side 48, cropped to 64x32), validating on a held-out
    training sequence, plus ``sections``."""
    cfg = yaml.safe_load((REPO / "configs" / "tiny.yaml").read_text())
    cfg["data"]["shorter_side"] = 48
    cfg["data"]["validation"] = "holdout"  # the tiny scene has no ValSplit: hold seq-02 out
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture
def config_file(tmp_path: Path) -> Path:
    return write_config(tmp_path / "test.yaml")


def _data_argv(dataset: str, root: Path, scene: str) -> list[str]:
    return ["--dataset", dataset, "--root", str(root), "--scene", scene]


def train_argv(
    root: Path,
    config: Path,
    out: Path,
    *,
    scene: str = SCENE,
    model: str = "lsg",
    dataset: str = "7scenes",
) -> list[str]:
    """``geoloc train`` arguments (after the program name) for a scene under ``root``."""
    return [
        "train",
        *_data_argv(dataset, root, scene),
        "--model",
        model,
        "--config",
        str(config),
        "--out",
        str(out),
    ]


def eval_argv(
    run: Path, root: Path, out: Path, *extra: str, scene: str = SCENE, dataset: str = "7scenes"
) -> list[str]:
    """``geoloc eval --run RUN`` arguments for a scene under ``root``, then ``extra``."""
    return ["eval", "--run", str(run), *_data_argv(dataset, root, scene), "--out", str(out), *extra]


def deny_writes_in(monkeypatch: pytest.MonkeyPatch, folder: Path) -> None:
    """Make ``folder`` unwritable as geoloc's write check sees it (it probes with a
    ``TemporaryFile`` there), without touching the file system's permissions."""
    import errno

    import geoloc.io.atomic as atomic

    real = atomic.tempfile.TemporaryFile

    def read_only(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == folder:
            raise PermissionError(errno.EACCES, "Permission denied")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(atomic.tempfile, "TemporaryFile", read_only)
