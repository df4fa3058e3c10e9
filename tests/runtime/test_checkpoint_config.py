# ruff: noqa: NPY002  (the legacy global numpy generator is what checkpoints must restore)
"""Checkpoint files (atomic, weights-only, clear misfit errors) and config validation."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from geoloc.models import SeqRelocNet
from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import ConfigError, config_from_dict, load_config
from geoloc.runtime.network import model_from_config
from geoloc.runtime.variants import VARIANTS


def _state(model: nn.Module, step: int) -> dict:
    return {
        "step": step,
        "epoch": 0,
        "batch": step,
        "model": model.state_dict(),
        "loss": {},
        "optimizer": {},
        "rng": [ck.rng_state()],
        "config": {"model": {"name": "lsg"}},
        "best": None,
    }


def test_round_trip_and_rng_restore(tmp_path: Path) -> None:
    model = nn.Linear(3, 2)
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    path = ck.save_checkpoint(tmp_path / "last.pt", _state(model, 5))
    expected = (torch.rand(3), np.random.rand(3), random.random())
    ckpt = ck.load_checkpoint(path)
    assert ckpt["step"] == 5
    ck.set_rng_state(ckpt["rng"][0])
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(expected[0], got[0])
    assert np.array_equal(expected[1], got[1]) and expected[2] == got[2]
    other = nn.Linear(3, 2)
    ck.load_state(other, ckpt["model"], "model", path)
    assert torch.equal(other.weight, model.weight)


def test_misfit_model_is_named(tmp_path: Path) -> None:
    path = ck.save_checkpoint(tmp_path / "last.pt", _state(nn.Linear(3, 2), 1))
    ckpt = ck.load_checkpoint(path)
    with pytest.raises(ck.CheckpointError, match=r"does not fit.*another shape.*weight"):
        ck.load_state(nn.Linear(4, 2), ckpt["model"], "model", path)
    with pytest.raises(ck.CheckpointError, match="missing"):
        ck.load_state(nn.Sequential(nn.Linear(3, 2)), ckpt["model"], "model", path)


def test_checkpoint_cannot_run_code(tmp_path: Path) -> None:
    class Evil:
        def __reduce__(self):
            return (Path.touch, (tmp_path / "pwned",))

    bad = tmp_path / "evil.pt"
    torch.save({"format": ck.FORMAT, "version": 1, "payload": Evil()}, bad)
    with pytest.raises(ck.CheckpointError, match="cannot be read safely"):
        ck.load_checkpoint(bad)
    assert not (tmp_path / "pwned").exists()


def test_truncated_and_foreign_files(tmp_path: Path) -> None:
    good = ck.save_checkpoint(tmp_path / "a.pt", _state(nn.Linear(3, 2), 1))
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:100])
    with pytest.raises(ck.CheckpointError, match=r"cut\.pt"):
        ck.load_checkpoint(cut)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(ck.CheckpointError, match="not a geoloc checkpoint"):
        ck.load_checkpoint(foreign)
    with pytest.raises(FileNotFoundError, match=r"nope\.pt"):
        ck.load_checkpoint(tmp_path / "nope.pt")


def test_failed_write_keeps_previous_checkpoint(tmp_path: Path, monkeypatch) -> None:
    model = nn.Linear(3, 2)
    path = ck.save_checkpoint(tmp_path / "last.pt", _state(model, 1))

    def half_write(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ck.torch, "save", half_write)
    with pytest.raises(ck.CheckpointError, match=r"last.pt: No space left on device"):
        ck.save_checkpoint(path, _state(model, 2))
    monkeypatch.undo()
    assert ck.load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_unwritable_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ck.CheckpointError, match="cannot write checkpoint"):
        ck.save_checkpoint(blocker / "last.pt", _state(nn.Linear(1, 1), 0))


def test_config_defaults_are_the_papers() -> None:
    cfg = load_config()
    assert (cfg.optim.lr, cfg.optim.weight_decay) == (1e-4, 5e-4)
    assert (cfg.train.batch_size, cfg.data.steps, cfg.train.epochs) == (16, 7, 200)
    assert (cfg.data.shorter_side, cfg.loss.beta, cfg.loss.gamma) == (256, -3.0, 0.0)


def test_unknown_key_names_file_and_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("train:\n  bach_size: 4\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: unknown key 'train.bach_size'"):
        load_config(f)
    f.write_text("trian:\n  batch_size: 4\n")
    with pytest.raises(ConfigError, match=r"unknown key 'trian'"):
        load_config(f)


def test_wrong_types_and_ranges(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    for text, pattern in (
        ("optim:\n  lr: fast\n", r"'optim.lr' must be float"),
        ("optim:\n  lr: -1\n", r"'optim.lr' must be > 0"),
        ("model:\n  name: vidloc\n", r"'model.name' must be one of"),
        ("data:\n  crop: [100, 64]\n", r"'data.crop'"),
        ("train:\n  batch_size: true\n", r"'train.batch_size' must be int"),
        ("- a\n- b\n", r"mapping"),
    ):
        f.write_text(text)
        with pytest.raises(ConfigError, match=pattern):
            load_config(f)
    f.write_text("loss:\n  beta: 0\n")
    assert load_config(f).loss.beta == 0.0 and isinstance(load_config(f).loss.beta, float)


def test_overrides_apply_over_the_file(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("train:\n  batch_size: 4\n  seed: 3\n")
    cfg = load_config(f, {"train": {"batch_size": 2}})
    assert (cfg.train.batch_size, cfg.train.seed) == (2, 3)
    with pytest.raises(ConfigError, match="command-line overrides"):
        load_config(f, {"train": {"batch_size": 0}})


@pytest.mark.parametrize("path", sorted(Path(__file__).parents[2].glob("configs/*.yaml")))
def test_shipped_configs_are_valid(path: Path) -> None:
    load_config(path)


@pytest.mark.parametrize("path", sorted(Path(__file__).parents[2].glob("configs/*.yaml")))
def test_shipped_configs_state_their_validation_protocol(path: Path) -> None:
    lines = [x for x in path.read_text().splitlines() if x.strip().startswith("validation:")]
    assert len(lines) == 1 and "#" in lines[0], f"{path.name}: say what data.validation does"


def test_config_saved_with_a_variant_name_still_loads() -> None:
    # The model section as checkpoints and config.yaml files hold it: the variant by name.
    saved = load_config().to_dict()
    saved["model"] = {
        "name": "lsg",
        "variant": "basic",
        "backbone": "resnet18",
        "width": 0.125,
        "weights": "random",
        "freeze_bn": False,
        "options": {},
    }
    cfg = config_from_dict(saved, "checkpoint")
    resolved = cfg.to_dict()
    assert resolved["model"].pop("uncertainty") is False  # a key added since: its default
    assert resolved == saved
    assert cfg.model.switches == VARIANTS["basic"]
    old = SeqRelocNet(
        content_augmentation=False, backbone="resnet18", width=0.125, weights="random"
    )
    net = model_from_config(cfg.model, "random")
    assert net.attention is None
    net.load_state_dict(old.state_dict())
